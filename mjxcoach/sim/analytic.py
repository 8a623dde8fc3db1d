"""Analytic round model: does a strike repel the served puck into the goal? (no MJX)

A round: the coach serves the puck from ``(serve_x, 0)`` with velocity ``(vx, vy)`` (vx < 0,
toward the learner); the puck glides with air damping and reflects off the side rims; the
learner strikes it where it crosses the hitting line ``x = hit_x``, giving it the strike
velocity; the struck puck glides and reflects again; the round succeeds when the puck's centre
enters the goal rectangle within ``time_limit`` seconds of the serve.

**Analytic model** (:func:`round_outcome`, pure JAX, vmappable). Air damping makes the velocity
decay as ``v(t) = v_0 exp(-k t)`` and side-rim impacts flip ``vy`` and scale it by the
restitution ``e``. Both are multiplicative, so in the "damped time"
``sigma(t) = (1 - exp(-k t)) / k`` the puck moves in straight lines at its initial velocity
between impacts: a flight is a few exact event steps (``max_bounces`` reflections, static), no
time stepping. The puck centre is confined to ``|y| <= width/2 - puck_radius``; of the end
walls only the coach end's matters: the goal strip is clipped at it, and a puck reflected by it
can still enter a goal flush with it on the way back. Inside the goal's x strip the path is
taken as straight (a side-rim impact there happens outside any goal that does not touch a side
rim).

**Physics model**: the learner's hand mallet in ``mjxcoach.sim.AirHockeyEnv`` strikes the puck
(``mjxcoach.teach.mjx_rounds``); the analytic model is checked against it for agreement on the
outcome. It lives in ``sim`` (not ``teach``) because it is puck physics that both the skill
library (``skills.library.synthetic_library``) and the teaching study use.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjxcoach.sim import scripted


class TableSpec(NamedTuple):
    """Geometry and physics of a round (floats; they may be traced)."""

    wall_y: float  # |y| bound of the puck centre: width/2 - puck_radius
    end_x: float  # x bound of the puck centre at the coach end: length/2 - puck_radius
    restitution: float  # rim restitution e
    damping: float  # k, 1/s
    goal_lo: tuple  # (x, y) lower corner of the goal rectangle
    goal_hi: tuple  # (x, y) upper corner
    serve_x: float  # serve spot x (y = 0)
    hit_x: float  # the learner's hitting line
    time_limit: float  # s, from the serve
    max_bounces: int = 4  # static


class Hit(NamedTuple):
    position: jax.Array  # (2,) where the puck crosses the hitting line
    velocity: jax.Array  # (2,) its incoming velocity there
    time: jax.Array  # () seconds after the serve (inf if it never arrives)


def table_spec(sim_config, max_bounces: int = 4) -> TableSpec:
    """TableSpec from the ``sim`` config section (``mjxcoach.sim.config``)."""
    t = sim_config.table
    (gx, gy), (sx, sy) = sim_config.goal.center, sim_config.goal.size
    half_l = t.length / 2
    return TableSpec(
        wall_y=t.width / 2 - t.puck_radius,
        end_x=half_l - t.puck_radius,
        restitution=t.rim_restitution,
        damping=t.air_damping,
        goal_lo=(gx - sx / 2, gy - sy / 2),
        goal_hi=(gx + sx / 2, gy + sy / 2),
        serve_x=half_l - sim_config.serve.distance_from_coach_end,
        hit_x=scripted.default_striker(sim_config).hit_x,  # where the MJX striker hits too
        time_limit=sim_config.physics.max_time_s,
        max_bounces=max_bounces,
    )


def time_to_sigma(t, damping):
    """Damped time sigma(t) = (1 - exp(-k t)) / k (sigma = t when k = 0)."""
    k = jnp.asarray(damping)
    safe = jnp.where(k > 0, k, 1.0)
    return jnp.where(k > 0, -jnp.expm1(-safe * t) / safe, t)


def sigma_to_time(sigma, damping):
    """Inverse of :func:`time_to_sigma`; inf where the puck stops first (k sigma >= 1)."""
    k = jnp.asarray(damping)
    safe = jnp.where(k > 0, k, 1.0)
    arg = 1.0 - safe * sigma
    t = jnp.where(arg > 0, -jnp.log(jnp.where(arg > 0, arg, 1.0)) / safe, jnp.inf)
    return jnp.where(k > 0, t, sigma)


def fly(spec: TableSpec, position, velocity, sigma):
    """Position and (sigma-)velocity after damped time ``sigma`` with side-rim reflections.

    ``velocity`` is the velocity at the start of the flight; the returned velocity is the
    direction-and-restitution-adjusted one (multiply by exp(-k t) for the physical velocity).
    """
    def reflect(_, carry):
        x, y, vy, remaining = carry
        wall = jnp.where(vy >= 0, spec.wall_y, -spec.wall_y)
        safe_vy = jnp.where(vy == 0, 1.0, vy)
        to_wall = jnp.where(vy == 0, jnp.inf, (wall - y) / safe_vy)
        to_wall = jnp.maximum(to_wall, 0.0)
        bounce = to_wall < remaining
        step = jnp.where(bounce, to_wall, remaining)
        return (x + vx * step, jnp.where(bounce, wall, y + vy * step),
                jnp.where(bounce, -spec.restitution * vy, vy), remaining - step)

    vx = velocity[0]
    init = (position[0], position[1], velocity[1], jnp.asarray(sigma, position.dtype))
    x, y, vy, _ = jax.lax.fori_loop(0, spec.max_bounces, reflect, init)
    y = jnp.clip(y, -spec.wall_y, spec.wall_y)  # more reflections than followed: stay on table
    return jnp.stack([x, y]), jnp.stack([vx, vy])


def serve_to_hit(spec: TableSpec, serve_velocity) -> Hit:
    """Where and when the served puck (from ``(serve_x, 0)``, vx < 0) crosses the hitting line."""
    start = jnp.array([spec.serve_x, 0.0])
    serve_velocity = jnp.asarray(serve_velocity, jnp.float32)
    vx = serve_velocity[0]
    safe = jnp.where(vx < 0, vx, -1.0)
    sigma = jnp.where(vx < 0, (spec.hit_x - spec.serve_x) / safe, jnp.inf)
    position, v = fly(spec, start, serve_velocity, jnp.where(jnp.isfinite(sigma), sigma, 0.0))
    t = sigma_to_time(sigma, spec.damping)
    decay = jnp.exp(-spec.damping * jnp.where(jnp.isfinite(t), t, 0.0))
    return Hit(position, v * decay, t)


def _entry(y, vy, ylo, yhi):
    """Damped time until a straight path at height ``y`` moving ``vy`` is in [ylo, yhi]."""
    inside = (y >= ylo) & (y <= yhi)
    border = jnp.where(y > yhi, yhi, ylo)
    safe_vy = jnp.where(vy == 0, 1.0, vy)
    to_border = jnp.where(vy == 0, jnp.inf, (border - y) / safe_vy)
    return jnp.where(inside, 0.0, jnp.where(to_border >= 0, to_border, jnp.inf))


def strike_outcome(spec: TableSpec, hit: Hit, strike_velocity):
    """True when the puck struck at ``hit`` with ``strike_velocity`` enters the goal in time.

    Two straight pieces inside the goal's x strip are checked: on the way in (from ``x_lo`` to
    the coach-end wall or ``x_hi``), and, for a goal flush with the end wall, on the way back
    after the end-wall reflection (restitution e) - a puck that hits the wall just beside the
    goal can bounce back into it.
    """
    strike_velocity = jnp.asarray(strike_velocity, jnp.float32)
    vx = strike_velocity[0]
    x_lo = spec.goal_lo[0]
    x_hi = jnp.minimum(spec.goal_hi[0], spec.end_x)
    flush = spec.goal_hi[0] >= spec.end_x
    y_lo, y_hi = spec.goal_lo[1], spec.goal_hi[1]
    forward = vx > 0
    safe_vx = jnp.where(forward, vx, 1.0)
    sigma_in = jnp.maximum((x_lo - hit.position[0]) / safe_vx, 0.0)
    length_in = (x_hi - jnp.maximum(hit.position[0], x_lo)) / safe_vx
    p_in, v_in = fly(spec, hit.position, strike_velocity, sigma_in)
    y1, vy1 = p_in[1], v_in[1]
    enter_in = _entry(y1, vy1, y_lo, y_hi)
    # back from the end wall: starts at the wall height, x speed scaled by e
    y_wall = y1 + vy1 * length_in
    length_back = (x_hi - x_lo) / (spec.restitution * safe_vx)
    enter_back = _entry(y_wall, vy1, y_lo, y_hi)
    sigma_enter = jnp.where(
        enter_in <= length_in, sigma_in + enter_in,
        jnp.where(flush & (enter_back <= length_back) & (jnp.abs(y_wall) <= spec.wall_y),
                  sigma_in + length_in + enter_back, jnp.inf))
    t_enter = hit.time + sigma_to_time(sigma_enter, spec.damping)
    return forward & jnp.isfinite(t_enter) & (t_enter <= spec.time_limit)


def round_outcome(spec: TableSpec, serve_velocity, strike_velocity):
    """The analytic round: serve -> hit on the hitting line -> strike -> goal? (bool)."""
    hit = serve_to_hit(spec, serve_velocity)
    return strike_outcome(spec, hit, strike_velocity) & jnp.isfinite(hit.time)


def direct_angle(spec: TableSpec, position):
    """Strike angle (from +x) that sends a puck at ``position`` straight at the goal centre."""
    gx = 0.5 * (spec.goal_lo[0] + min(spec.goal_hi[0], spec.end_x))
    gy = 0.5 * (spec.goal_lo[1] + spec.goal_hi[1])
    position = jnp.asarray(position)
    return jnp.arctan2(gy - position[..., 1], gx - position[..., 0])


def bank_angle(spec: TableSpec, position, side=None):
    """Strike angle that reaches the goal centre after one reflection off a side rim.

    ``side`` = +1 (the +y rim) or -1; default: the rim on the puck's side of the table. With
    restitution e the puck leaves the rim at a flatter angle, so the x run is split as
    ``dx = cot(theta) * ((w - |y|) + (w - |y_g|) / e)``.
    """
    position = jnp.asarray(position)
    x, y = position[..., 0], position[..., 1]
    side = jnp.where(y >= 0, 1.0, -1.0) if side is None else jnp.asarray(side, jnp.float32)
    gx = 0.5 * (spec.goal_lo[0] + min(spec.goal_hi[0], spec.end_x))
    gy = 0.5 * (spec.goal_lo[1] + spec.goal_hi[1])
    w = spec.wall_y
    run_y = (w - side * y) + (w - side * gy) / spec.restitution
    return side * jnp.arctan2(run_y, gx - x)
