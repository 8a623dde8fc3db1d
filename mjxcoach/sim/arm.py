"""Kinematics of the expert's 3-DoF planar arm (the Air Hockey Challenge planar robot, scaled).

The base sits at ``(base_x, 0)`` behind the learner end of the table; joint angles are relative
(joint i rotates link i about the end of link i-1), and ``q = 0`` points every link along +x
(toward the coach). The mallet centre is the end of the last link. Pure JAX, so ``jax.jacfwd``
gives the Jacobian used by the constraints and ATACOM.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def link_angles(q: jax.Array) -> jax.Array:
    """Absolute angle of each link, shape (..., 3)."""
    return jnp.cumsum(q, axis=-1)


def joint_positions(q: jax.Array, link_lengths, base_x: float) -> jax.Array:
    """Positions of the base, the two elbows and the mallet centre, shape (..., 4, 2)."""
    lengths = jnp.asarray(link_lengths, q.dtype)
    phi = link_angles(q)
    steps = jnp.stack([lengths * jnp.cos(phi), lengths * jnp.sin(phi)], axis=-1)  # (..., 3, 2)
    base = jnp.broadcast_to(jnp.array([base_x, 0.0], q.dtype), steps[..., :1, :].shape)
    return jnp.concatenate([base, base + jnp.cumsum(steps, axis=-2)], axis=-2)


def forward_kinematics(q: jax.Array, link_lengths, base_x: float) -> jax.Array:
    """Mallet centre (x, y) in the table frame, shape (..., 2)."""
    return joint_positions(q, link_lengths, base_x)[..., -1, :]


def jacobian(q: jax.Array, link_lengths, base_x: float) -> jax.Array:
    """d(mallet xy)/dq, shape (2, 3) for a single q of shape (3,)."""
    return jax.jacfwd(forward_kinematics)(q, link_lengths, base_x)


def mallet_velocity(q: jax.Array, qd: jax.Array, link_lengths, base_x: float) -> jax.Array:
    """Mallet centre velocity (vx, vy) for joint velocities ``qd``; single q of shape (3,)."""
    return jacobian(q, link_lengths, base_x) @ qd
