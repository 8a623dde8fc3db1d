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
walls only the coach end's matters: the struck puck reflects off it, and a goal that reaches it
(flush) can still be entered on the way back, while one clear of it cannot (as ``AirHockeyEnv``
counts goals); a struck puck that meets the coach's mallet (``sim.coach``) before the goal does
not score (``mjxcoach.sim.rules``; its rebound is not followed). :func:`trace` follows the
struck puck event by event and intersects each straight piece with the goal rectangle; it also
gives the path's family (direct, or banked off a side rim first) and its bounce points (the
skill library's ``path``).

**Physics model**: the learner's hand mallet in ``mjxcoach.sim.AirHockeyEnv`` strikes the puck
(``mjxcoach.teach.mjx_rounds``); the analytic model is checked against it for agreement on the
outcome. It lives in ``sim``, the layer below both of its users: the skill library
(``skills.library``: a skill's path, the synthetic library, how a learner reads a skill's
picture) and the teaching study.

**One table, read once** (:class:`RoundModel`): a study and its learners ask the same table
about every round (where a serve meets the hitting line, the families' and a picture's strike
angles from a contact point, whether a strike scores). ``RoundModel.from_config`` reads the
table from the ``sim`` section once, as :class:`~mjxcoach.sim.AirHockeyEnv` does; its methods
take a round's data only, so the caller never hands the table back.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjxcoach.sim import mjcf, scripted
from mjxcoach.sim.config import FAMILIES  # noqa: F401  (re-exported: the family names)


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
    coach_xy: tuple = (0.0, 0.0)  # centre of the coach's mallet
    coach_reach: float = 0.0  # puck + mallet radius: the puck centre's closest approach (0: none)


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
        coach_xy=mjcf.coach_mallet_xy(sim_config),
        coach_reach=(t.puck_radius + t.mallet_radius) if sim_config.coach.enabled else 0.0,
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


class Path(NamedTuple):
    """The struck puck's path, event by event (side rims and the coach end wall), up to its
    first entry into the goal; ``E = max_bounces`` events at most (static)."""

    entry_sigma: jax.Array  # () damped time from the strike to the goal entry (inf: none)
    entry: jax.Array  # (2,) where the puck centre enters the goal (nan where it does not)
    events: jax.Array  # (E, 2) event points in order (nan after the last one before entry)
    sides: jax.Array  # (E,) int32: +1 / -1 side rim, 2 end wall, 0 no event
    family: jax.Array  # () int32 index in FAMILIES of the path into the goal (-1: no goal)



def _slab(p, v, lo, hi):
    """Damped-time interval during which ``p + v s`` lies in ``[lo, hi]`` along one axis."""
    safe = jnp.where(v == 0, 1.0, v)
    t1, t2 = (lo - p) / safe, (hi - p) / safe
    inside = (p >= lo) & (p <= hi)
    enter = jnp.where(v == 0, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(t1, t2))
    leave = jnp.where(v == 0, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(t1, t2))
    return enter, leave


def family_of_side(side) -> jax.Array:
    """Family index (FAMILIES) of a path whose first side-rim touch is ``side`` (-1, 0, +1:
    none is direct, +1 banks off the +y rim, -1 off the -y rim)."""
    side = jnp.asarray(side)
    return jnp.where(side == 0, 0, jnp.where(side > 0, 1, 2)).astype(jnp.int32)


def trace(spec: TableSpec, position, velocity) -> Path:
    """Follow a struck puck (``position``, initial ``velocity``) from event to event.

    Between events the puck moves straight in damped time; a side rim flips and scales ``vy``
    by the restitution, the coach end wall ``vx``. Each straight piece is intersected with the
    goal rectangle (slab test); the first intersection is the entry. A goal that does not reach
    the end wall counts only before the puck has touched that wall (as ``AirHockeyEnv``), and
    none counts once the puck has met the coach's mallet (the piece's first damped time within
    ``coach_reach`` of its centre); events are recorded up to that meeting.
    """
    position = jnp.asarray(position, jnp.float32)
    velocity = jnp.asarray(velocity, jnp.float32)
    x_hi_goal = jnp.minimum(spec.goal_hi[0], spec.end_x)
    flush = spec.goal_hi[0] >= spec.end_x
    n = spec.max_bounces
    inf = jnp.asarray(jnp.inf, jnp.float32)

    def event(i, carry):
        p, v, elapsed, wall_touched, blocked, entry_sigma, entry, events, sides = carry
        safe_vy = jnp.where(v[1] == 0, 1.0, v[1])
        to_rim = jnp.where(v[1] == 0, inf, (jnp.where(v[1] > 0, spec.wall_y, -spec.wall_y)
                                             - p[1]) / safe_vy)
        to_end = jnp.where(v[0] > 0, (spec.end_x - p[0]) / jnp.where(v[0] > 0, v[0], 1.0), inf)
        to_rim, to_end = jnp.maximum(to_rim, 0.0), jnp.maximum(to_end, 0.0)
        step = jnp.minimum(to_rim, to_end)
        ex, lx = _slab(p[0], v[0], spec.goal_lo[0], x_hi_goal)
        ey, ly = _slab(p[1], v[1], spec.goal_lo[1], spec.goal_hi[1])
        enter = jnp.maximum(jnp.maximum(ex, ey), 0.0)
        # the coach's mallet: |p + v s - c| <= reach for s in [s1, s2] (a quadratic in s);
        # the piece meets it when that interval reaches into [0, step]
        d = p - jnp.asarray(spec.coach_xy, jnp.float32)
        vv, b = v @ v, d @ v
        disc = b * b - vv * (d @ d - spec.coach_reach**2)
        root = jnp.sqrt(jnp.maximum(disc, 0.0))
        safe_vv = jnp.where(vv > 0, vv, 1.0)
        s1, s2 = (-b - root) / safe_vv, (-b + root) / safe_vv
        meets = (spec.coach_reach > 0) & (vv > 0) & (disc >= 0) & (s2 >= 0) & (s1 <= step)
        s_meet = jnp.where(meets, jnp.maximum(s1, 0.0), inf)
        hits_goal = ((enter <= jnp.minimum(jnp.minimum(lx, ly), step)) & (flush | ~wall_touched)
                     & ~blocked & (enter <= s_meet))
        first = hits_goal & ~jnp.isfinite(entry_sigma)
        entry_sigma = jnp.where(first, elapsed + enter, entry_sigma)
        entry = jnp.where(first, p + v * enter, entry)
        before = ~jnp.isfinite(entry_sigma) & jnp.isfinite(step) & ~blocked & ~meets
        q = p + v * jnp.where(jnp.isfinite(step), step, 0.0)
        rim = to_rim <= to_end
        side = jnp.where(rim, jnp.where(v[1] > 0, 1, -1), 2).astype(jnp.int32)
        events = events.at[i].set(jnp.where(before, q, jnp.nan))
        sides = sides.at[i].set(jnp.where(before, side, 0))
        v = jnp.where(rim, v * jnp.array([1.0, -spec.restitution]),
                      v * jnp.array([-spec.restitution, 1.0]))
        return (q, v, elapsed + step, wall_touched | (~rim & jnp.isfinite(step)),
                blocked | meets, entry_sigma, entry, events, sides)

    no = jnp.zeros((), bool)
    init = (position, velocity, jnp.zeros((), jnp.float32), no, no, inf,
            jnp.full(2, jnp.nan, jnp.float32), jnp.full((n, 2), jnp.nan, jnp.float32),
            jnp.zeros(n, jnp.int32))
    _, _, _, _, _, entry_sigma, entry, events, sides = jax.lax.fori_loop(0, n, event, init)
    first_rim = jnp.argmax((sides == 1) | (sides == -1))
    rim_side = jnp.where(jnp.any((sides == 1) | (sides == -1)), sides[first_rim], 0)
    family = jnp.where(jnp.isfinite(entry_sigma), family_of_side(rim_side), -1).astype(jnp.int32)
    return Path(entry_sigma, entry, events, sides, family)


def strike_outcome(spec: TableSpec, hit: Hit, strike_velocity):
    """True when the puck struck at ``hit`` with ``strike_velocity`` enters the goal in time
    (:func:`trace`, then the damped-time entry converted to seconds from the serve)."""
    strike_velocity = jnp.asarray(strike_velocity, jnp.float32)
    path = trace(spec, hit.position, strike_velocity)
    t_enter = hit.time + sigma_to_time(path.entry_sigma, spec.damping)
    return (strike_velocity[0] > 0) & jnp.isfinite(t_enter) & (t_enter <= spec.time_limit)


def round_outcome(spec: TableSpec, serve_velocity, strike_velocity):
    """The analytic round: serve -> hit on the hitting line -> strike -> goal? (bool)."""
    hit = serve_to_hit(spec, serve_velocity)
    return strike_outcome(spec, hit, strike_velocity) & jnp.isfinite(hit.time)


def goal_centre(spec: TableSpec) -> tuple[float, float]:
    """Centre of the part of the goal rectangle the puck centre can reach."""
    return (0.5 * (spec.goal_lo[0] + min(spec.goal_hi[0], spec.end_x)),
            0.5 * (spec.goal_lo[1] + spec.goal_hi[1]))


def direct_angle(spec: TableSpec, position, target=None):
    """Strike angle (from +x) that sends a puck at ``position`` straight at ``target`` (x, y),
    by default the goal centre."""
    gx, gy = goal_centre(spec) if target is None else (target[..., 0], target[..., 1])
    position = jnp.asarray(position)
    return jnp.arctan2(gy - position[..., 1], gx - position[..., 0])


def bank_angle(spec: TableSpec, position, side=None, target=None):
    """Strike angle that reaches ``target`` (default: the goal centre) after one reflection off
    a side rim.

    ``side`` = +1 (the +y rim) or -1; default: the rim on the puck's side of the table. With
    restitution e the puck leaves the rim at a flatter angle, so the x run is split as
    ``dx = cot(theta) * ((w - side y) + (w - side y_g) / e)``.
    """
    position = jnp.asarray(position)
    x, y = position[..., 0], position[..., 1]
    gx, gy = goal_centre(spec) if target is None else (target[..., 0], target[..., 1])
    side = jnp.where(y >= 0, 1.0, -1.0) if side is None else jnp.asarray(side, jnp.float32)
    w = spec.wall_y
    run_y = (w - side * y) + (w - side * gy) / spec.restitution
    return side * jnp.arctan2(run_y, gx - x)


def family_angles(spec: TableSpec, position, target=None) -> jax.Array:
    """(..., 3) strike angles of the :data:`FAMILIES` from ``position`` to ``target``."""
    return jnp.stack([direct_angle(spec, position, target),
                      bank_angle(spec, position, 1.0, target),
                      bank_angle(spec, position, -1.0, target)], -1)


def family_strike(spec: TableSpec, position, family, speed, target=None) -> jax.Array:
    """Strike velocity (..., 2) of ``speed`` from ``position`` along ``family`` (index) to
    ``target``: how a player who hits from ``position`` executes a skill of that family."""
    angles = family_angles(spec, position, target)
    angle = jnp.take_along_axis(angles, jnp.asarray(family)[..., None], -1)[..., 0]
    return jnp.asarray(speed)[..., None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)


def picture_angle(spec: TableSpec, position, arrow_velocity, family, copying=0.0):
    """Strike angle a player who meets the puck at ``position`` reads off an instruction
    picture (the expert's hitting state ``s_h`` drawn as an arrow, its path drawn to the goal).

    Two readings, mixed by ``copying`` in [0, 1]:

    * *infer the family* (``copying`` 0): play the drawn shot's family (direct, or off the rim
      the path touches) from one's own contact point, aiming at the goal centre directly or at
      its mirror image in that rim. That is the geometry the picture shows; the rim's
      restitution is not shown, so the mirror is an elastic one (:func:`bank_angle` with
      ``e = 1``), a few degrees off the ideal bank of :func:`family_angles`.
    * *copy the arrow* (``copying`` 1): strike along the drawn arrow's direction, which was
      right from the expert's contact point and need not be from one's own.
    """
    elastic = spec._replace(restitution=1.0)
    angles = family_angles(elastic, position)
    family = jnp.asarray(family, jnp.int32)
    inferred = jnp.take_along_axis(angles, family[..., None], -1)[..., 0]
    v = jnp.asarray(arrow_velocity)
    arrow = jnp.arctan2(v[..., 1], v[..., 0])
    return inferred + jnp.asarray(copying) * (arrow - inferred)


class RoundModel:
    """The analytic round model of one table, asked with a round's data only (module
    docstring). ``spec`` is the table, for the functions that take one."""

    def __init__(self, spec: TableSpec):
        self.spec = spec

    @classmethod
    def from_config(cls, sim_config, max_bounces: int = 4) -> RoundModel:
        """The round model of the ``sim`` section's table (:func:`table_spec`)."""
        return cls(table_spec(sim_config, max_bounces))

    def __repr__(self) -> str:
        return f"RoundModel({self.spec!r})"

    # equal (and hashed) by table: a static argument of a compiled function is then compiled
    # once per table, not once per RoundModel built for it
    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other.spec == self.spec

    def __hash__(self) -> int:
        return hash((type(self), self.spec))

    def hit(self, serve_velocity) -> Hit:
        """Where and when the served puck crosses the hitting line (:func:`serve_to_hit`)."""
        return serve_to_hit(self.spec, serve_velocity)

    def outcome(self, serve_velocity, strike_velocity):
        """Whether the round scores (:func:`round_outcome`); a ``study.RoundFn``."""
        return round_outcome(self.spec, serve_velocity, strike_velocity)

    def family_angles(self, position, target=None, *, elastic: bool = False) -> jax.Array:
        """(..., 3) strike angles of the families from ``position`` (:func:`family_angles`);
        ``elastic``: as a player aims who takes the rims for elastic (restitution 1)."""
        spec = self.spec._replace(restitution=1.0) if elastic else self.spec
        return family_angles(spec, position, target)

    def picture_angle(self, position, arrow_velocity, family, copying=0.0):
        """The strike angle read off an instruction picture (:func:`picture_angle`)."""
        return picture_angle(self.spec, position, arrow_velocity, family, copying)
