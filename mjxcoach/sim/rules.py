"""The rules of a round, written once for both simulators: MJX (``AirHockeyEnv``, traced JAX) and
C MuJoCo (``mjxcoach.sim.live``, NumPy). ``xp`` is the array module (``jax.numpy`` or
``numpy``); the same operations run in the same order on either.

Per physics step (:func:`substep`): the learner-side touches (a touch starts when the nearest
learner mallet overlaps the puck and ends once the gap exceeds ``physics.touch_hysteresis``),
the hitting state ``s_h`` (the puck when the first touch ends), the shot's family (the first
side rim the struck puck touches before the goal), whether the struck puck has touched the
coach end wall or the coach's mallet, and the goal (the struck puck's centre in the goal
rectangle; once it has touched the end wall it can no longer score unless the goal reaches that
wall, and once it has touched the coach's mallet it can no longer score: a rebound off the robot
is not the learner's repel). Per control step (:func:`done`): the round ends on a goal, a miss,
a stall, the time limit or a second touch.

With the default mid-table goal the coach's mallet changes no outcome: it stands behind the
goal, a struck puck reaches it only moving away from the goal, and it can come back only off
the end wall or the mallet, after which it cannot score either way.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from mjxcoach.sim import mjcf

RIM_TOLERANCE = 0.001  # m: a puck centre this close to its rim line is touching the rim


class Books(NamedTuple):
    """What a round has seen so far (arrays of either module)."""

    touching: Any  # () bool: a learner mallet is on the puck now
    n_touches: Any  # () int32: touches started
    hitting_state: Any  # (4,) the puck when the first touch ended (zeros before)
    hitting_state_set: Any  # () bool
    goal: Any  # () bool
    bank: Any  # () int32: +1 the +y rim, -1 the -y rim, 0 none (first rim after the hit)
    end_wall: Any  # () bool: the struck puck has touched the coach end wall
    coach_mallet: Any  # () bool: the struck puck has touched the coach's mallet


class Geometry(NamedTuple):
    """The table numbers the rules read (floats)."""

    touch_dist: float  # puck radius + mallet radius
    hysteresis: float
    wall_y: float  # |y| of the puck centre on a side rim
    end_x: float  # x of the puck centre on the coach end wall
    goal_flush: bool  # the goal reaches the coach end wall
    goal_center: tuple
    goal_size: tuple
    half_length: float
    miss_line: float
    stall_speed: float
    stall_time_s: float
    max_time_s: float
    coach_xy: tuple | None  # centre of the coach's mallet (None: not on the table)


def geometry(sim) -> Geometry:
    """The :class:`Geometry` of the sim section ``sim``."""
    t = sim.table
    half_l = t.length / 2
    end_x = half_l - t.puck_radius
    (gx, _), (sx, _) = sim.goal.center, sim.goal.size
    ph = sim.physics
    coach = mjcf.coach_mallet_xy(sim) if sim.coach.enabled else None
    return Geometry(t.puck_radius + t.mallet_radius, ph.touch_hysteresis,
                    t.width / 2 - t.puck_radius, end_x, gx + sx / 2 >= end_x,
                    tuple(sim.goal.center), tuple(sim.goal.size), half_l, ph.miss_line,
                    ph.stall_speed, ph.stall_time_s, ph.max_time_s, coach)


def fresh_books(xp) -> Books:
    zero_b = xp.zeros((), bool)
    zero_i = xp.zeros((), xp.int32)
    return Books(zero_b, zero_i, xp.zeros(4, xp.float32), zero_b, zero_b, zero_i, zero_b, zero_b)


def in_goal(xy, goal_center, goal_size, xp):
    """Whether the puck centre ``xy`` (..., 2) lies in the goal rectangle."""
    (gx, gy), (sx, sy) = goal_center, goal_size
    return (xp.abs(xy[..., 0] - gx) <= sx / 2) & (xp.abs(xy[..., 1] - gy) <= sy / 2)


def substep(books: Books, puck, gap, g: Geometry, xp) -> Books:
    """The books after one physics step: ``puck`` (x, y, vx, vy) after it, ``gap`` the distance
    from the nearest learner mallet's centre to the puck's minus ``touch_dist`` (None when the
    learner side has no mallet)."""
    touching, n_touches, hs, hs_set = (books.touching, books.n_touches, books.hitting_state,
                                       books.hitting_state_set)
    if gap is not None:
        onset = (gap < 0) & ~touching
        released = touching & (gap > g.hysteresis)
        touching = (touching | onset) & ~released
        n_touches = n_touches + onset.astype(xp.int32)
        record = released & ~hs_set & (n_touches == 1)
        hs = xp.where(record, puck, hs)
        hs_set = hs_set | record
    struck = n_touches > 0
    goal, bank, end_wall = books.goal, books.bank, books.end_wall
    side = xp.where(puck[1] >= g.wall_y - RIM_TOLERANCE, 1,
                    xp.where(puck[1] <= -g.wall_y + RIM_TOLERANCE, -1, 0))
    bank = xp.where(struck & ~goal & (bank == 0), side, bank).astype(xp.int32)
    end_wall = end_wall | (struck & (puck[0] >= g.end_x - RIM_TOLERANCE))
    coach = books.coach_mallet
    if g.coach_xy is not None:
        dx, dy = puck[0] - g.coach_xy[0], puck[1] - g.coach_xy[1]
        on = xp.sqrt(dx * dx + dy * dy) <= g.touch_dist + RIM_TOLERANCE
        coach = coach | (struck & on)
    goal = goal | (struck & in_goal(puck[:2], g.goal_center, g.goal_size, xp)
                   & (g.goal_flush | ~end_wall) & ~coach)
    return Books(touching, n_touches, hs, hs_set, goal, bank, end_wall, coach)


def stall_time(previous, puck, control_dt: float, g: Geometry, xp):
    """Seconds the puck has been slower than ``physics.stall_speed``, after a control step."""
    speed = xp.linalg.norm(puck[2:])
    return xp.where(speed < g.stall_speed, previous + control_dt, 0.0)


def done(books: Books, puck, stalled_s, time, g: Geometry):
    """Whether the round is over after a control step (a goal, a miss, a stall, the time limit,
    a second touch)."""
    missed = puck[0] < -g.half_length + g.miss_line
    return (books.goal | missed | (stalled_s >= g.stall_time_s - 1e-6)
            | (time >= g.max_time_s - 1e-6) | (books.n_touches >= 2))
