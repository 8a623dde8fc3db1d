"""Constraints c(q, qd) <= 0 on the expert's 3-DoF planar arm (paper eq. 1).

Position-type constraints depend on q only (ATACOM keeps them on its manifold):

* 6 joint position limits, ``q_lo + margin <= q <= q_hi - margin``;
* 4 mallet-in-table bounds on the mallet centre (x, y): beyond the learner rim
  ``x >= -length/2 + r + margin``, not past the max-x line ``x <= max_x - r - margin`` and
  inside both side rims ``|y| <= width/2 - r - margin`` (r = mallet radius).

Velocity-type constraints depend on (q, qd) (ATACOM scales its command to meet them and they are
reported as violations): 3 joint velocity limits ``|qd_i| <= qd_max_i`` and the human-like mallet
speed ``|J(q) qd| <= max_mallet_speed``.

Units are mixed (rad, m, m/s); a violation is the largest positive part over all 14 constraints.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjxcoach.sim import arm

POSITION_NAMES = (
    "q1_min", "q2_min", "q3_min", "q1_max", "q2_max", "q3_max",
    "x_min", "x_max", "y_min", "y_max",
)
VELOCITY_NAMES = ("qd1_max", "qd2_max", "qd3_max", "mallet_speed")
NAMES = POSITION_NAMES + VELOCITY_NAMES
NUM_POSITION = len(POSITION_NAMES)


class ArmConstraints(NamedTuple):
    """Everything the constraints need, as arrays (so a sweep can vmap over margins)."""

    link_lengths: jax.Array  # (3,) m
    base_x: jax.Array  # () m
    q_lo: jax.Array  # (3,) rad, margins included
    q_hi: jax.Array  # (3,)
    qd_max: jax.Array  # (3,) rad/s
    x_lo: jax.Array  # () m, bounds of the mallet centre, margins included
    x_hi: jax.Array
    y_hi: jax.Array  # symmetric: |y| <= y_hi
    max_mallet_speed: jax.Array  # () m/s
    command_fraction: jax.Array  # () commands are scaled into this fraction of the limits


def from_config(sim_config, rl_config) -> ArmConstraints:
    """Constraint parameters from the `sim` section (table, arm) and the `rl` section."""
    c = rl_config.constraints
    t, e = sim_config.table, sim_config.expert
    limits = jnp.asarray(e.joint_limits, jnp.float32)
    r = t.mallet_radius + c.table_margin
    f = lambda x: jnp.asarray(x, jnp.float32)
    return ArmConstraints(
        link_lengths=f(e.link_lengths),
        base_x=f(e.base_x),
        q_lo=limits[:, 0] + c.joint_margin,
        q_hi=limits[:, 1] - c.joint_margin,
        qd_max=f(e.joint_vel_limits),
        x_lo=f(-t.length / 2 + r),
        x_hi=f(c.max_x - r),
        y_hi=f(t.width / 2 - r),
        max_mallet_speed=f(c.max_mallet_speed),
        command_fraction=f(1.0 - c.velocity_margin),
    )


def mallet_position(q: jax.Array, p: ArmConstraints) -> jax.Array:
    return arm.forward_kinematics(q, p.link_lengths, p.base_x)


def position_constraints(q: jax.Array, p: ArmConstraints) -> jax.Array:
    """c_pos(q), shape (10,), order of :data:`POSITION_NAMES`; <= 0 is feasible."""
    x, y = mallet_position(q, p)
    return jnp.concatenate([
        p.q_lo - q,
        q - p.q_hi,
        jnp.stack([p.x_lo - x, x - p.x_hi, -p.y_hi - y, y - p.y_hi]),
    ])


def position_jacobian(q: jax.Array, p: ArmConstraints) -> jax.Array:
    """d c_pos / dq, shape (10, 3)."""
    return jax.jacfwd(position_constraints)(q, p)


def mallet_speed(q: jax.Array, qd: jax.Array, p: ArmConstraints) -> jax.Array:
    v = jax.jacfwd(mallet_position)(q, p) @ qd
    return jnp.sqrt(jnp.sum(v**2) + 1e-12)  # smooth at v = 0


def velocity_constraints(q: jax.Array, qd: jax.Array, p: ArmConstraints) -> jax.Array:
    """c_vel(q, qd), shape (4,), order of :data:`VELOCITY_NAMES`."""
    return jnp.concatenate([
        jnp.abs(qd) - p.qd_max,
        (mallet_speed(q, qd, p) - p.max_mallet_speed)[None],
    ])


def constraints(q: jax.Array, qd: jax.Array, p: ArmConstraints) -> jax.Array:
    """All 14 constraint values c(q, qd), order of :data:`NAMES`."""
    return jnp.concatenate([position_constraints(q, p), velocity_constraints(q, qd, p)])


def violation(q: jax.Array, qd: jax.Array, p: ArmConstraints) -> jax.Array:
    """max(0, max_i c_i(q, qd)): the metric logged in training and evaluation."""
    return jnp.maximum(jnp.max(constraints(q, qd, p)), 0.0)


def violations(q: jax.Array, qd: jax.Array, p: ArmConstraints) -> dict:
    """Max positive part of all, of the position and of the velocity constraints."""
    pos = jnp.maximum(jnp.max(position_constraints(q, p)), 0.0)
    vel = jnp.maximum(jnp.max(velocity_constraints(q, qd, p)), 0.0)
    return {"violation": jnp.maximum(pos, vel), "violation_position": pos,
            "violation_velocity": vel}


def velocity_scale(q: jax.Array, qd: jax.Array, p: ArmConstraints) -> jax.Array:
    """The largest s in (0, 1] with s * qd inside ``command_fraction`` of the joint velocity and
    mallet speed limits (the rest absorbs the velocity servo's overshoot)."""
    joint = jnp.max(jnp.abs(qd) / p.qd_max)
    speed = mallet_speed(q, qd, p) / p.max_mallet_speed
    return p.command_fraction / jnp.maximum(p.command_fraction, jnp.maximum(joint, speed))
