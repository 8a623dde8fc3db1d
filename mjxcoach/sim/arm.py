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


def pinv(jac: jax.Array, rtol: float = 1e-3) -> jax.Array:
    """Moore-Penrose pseudo-inverse of a (2, n) Jacobian in closed form, shape (n, 2).

    Same cut as ``jnp.linalg.pinv(jac, rtol=rtol)`` (singular values at or below ``rtol`` times
    the largest count as zero), computed from the eigen-decomposition of the 2x2 Gram matrix
    ``jac @ jac.T`` (a rotation by half of ``atan2(2b, a - c)``; the small eigenvalue from the
    determinant) instead of an SVD: under ``vmap`` on the CPU, jaxlib 0.10's batched LAPACK
    kernels deadlock XLA's thread pool at a thousand or more rows (see ``mjxcoach.rl.atacom``);
    this lowers to plain element-wise ops.
    """
    g = jac @ jac.T
    a, b, c = g[0, 0], g[0, 1], g[1, 1]
    theta = 0.5 * jnp.arctan2(2.0 * b, a - c)  # u1 = (cos, sin) belongs to the larger eigenvalue
    cos, sin = jnp.cos(theta), jnp.sin(theta)
    u = jnp.stack([jnp.stack([cos, -sin]), jnp.stack([sin, cos])])  # columns u1, u2
    big = 0.5 * (a + c) + jnp.sqrt((0.5 * (a - c)) ** 2 + b**2)
    # the small one as det / big, the determinant as the sum of squared 2x2 minors (Cauchy-Binet):
    # no cancellation of squares, so nearly rank-one Jacobians stay accurate in float32
    minors = jac[0, :, None] * jac[1, None, :] - jac[0, None, :] * jac[1, :, None]
    det = 0.5 * jnp.sum(minors**2)
    lam = jnp.stack([big, det / jnp.where(big > 0, big, 1.0)])  # sigma**2, descending
    keep = lam > (rtol**2) * lam[0]
    inv = jnp.where(keep, 1.0 / jnp.where(keep, lam, 1.0), 0.0)
    return jac.T @ (u * inv) @ u.T

