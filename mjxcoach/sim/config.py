"""Air-hockey simulator config: table spec, players, serves, physics, reward, tracking.

Coordinates: origin at the table centre, x along the length toward the **coach**
end, y across. The learner (expert arm or simulated hand) defends the ``-x`` end; the coach
serves from ``serve.x`` toward ``-x``; the goal region is a rectangle the learner must repel
the puck into.

The table is the real one's: the hand mallet (a person) keeps to the learner's half
(``hand.max_x``, the centre line), and the coach's mallet (``coach``) stands on the table where
the robot waits after its serve, a body the puck bounces off, clear of the goal, of the serve
spot and of the served puck's line (the validation says which field breaks which).
"""

from __future__ import annotations

import importlib.util

import ml_collections

from mjxcoach.config import require, require_positive, require_range
from mjxcoach.sim.mjcf import coach_mallet_xy, peak_overlap_per_speed

# The Air Hockey Challenge (AHC) planar robot, at the AHC table scale (1.948 m long).
AHC_TABLE_LENGTH = 1.948
AHC_LINK_LENGTHS = (0.55, 0.44, 0.44)
AHC_BASE_X = -1.51  # robot base, table frame
AHC_JOINT_LIMITS = ((-2.967, 2.967), (-1.8, 1.8), (-2.094, 2.094))
AHC_JOINT_VEL_LIMITS = (1.5708, 1.5708, 2.0944)
AHC_INIT_QPOS = (-1.1564, 1.3004, 1.4432)


def default_config() -> ml_collections.ConfigDict:
    """The ``sim`` section: table, serves, players, physics, reward, tracking (SI units; every
    key's comment says what it means)."""
    c = ml_collections.ConfigDict()

    c.table = ml_collections.ConfigDict()
    c.table.length = 1.6  # m, along x
    c.table.width = 0.72  # m, along y
    c.table.puck_radius = 0.03165  # m
    c.table.mallet_radius = 0.04815  # m
    c.table.puck_mass = 0.01651  # kg (AHC puck)
    c.table.rim_restitution = 0.8  # normal restitution of puck-rim impacts, in (0, 1]
    c.table.mallet_restitution = 0.7  # puck-mallet impacts, in (0, 1]
    c.table.air_damping = 0.1  # 1/s: puck speed decays as exp(-air_damping * t) (air cushion)

    # Goal region: an axis-aligned rectangle (centre, size) on the table. The default is the
    # paper's Fig. 1 reading, "located in the middle of two ends of the table": mid-table on the
    # coach's half, clear of both end walls (README, "Goal geometry"); `--set sim.goal=coach_end`
    # puts it flush with the coach end wall instead.
    c.goal = ml_collections.ConfigDict()
    c.goal.center = (0.4, 0.0)  # m
    c.goal.size = (0.2, 0.3)  # m (depth along x, width along y)

    # Serve s0: the coach strikes the puck from a fixed spot toward the learner.
    c.serve = ml_collections.ConfigDict()
    c.serve.distance_from_coach_end = 0.7  # m; puck starts at x = length/2 - this, y = 0
    c.serve.speed_x = (0.5, 0.85)  # |v_x| range toward the learner, m/s
    c.serve.vy = (-0.2, 0.2)  # m/s
    c.serve.num_bins = 16  # the paper's Partition variant: 16 bins of the (v_x, v_y) range
    # how env.reset(rng) (a random round, as training uses) places the puck: "fixed": the serve
    # above from its fixed spot; "opposite_half": the paper's Fig. 5 ("the puck is spawned
    # randomly at the opposite side of the table"), anywhere on the coach's half
    # (x in spawn_x, |y| up to the rims), moving at a speed in serve.speed_x toward a random
    # point of the learner's hitting zone. reset_with_serve (evaluation, skills, studies) always
    # serves from the fixed spot.
    c.serve.spawn = "fixed"
    c.serve.spawn_x = (0.05, 0.6)  # m, table frame

    # Players on the learner side; each can be switched off.
    c.expert = ml_collections.ConfigDict()
    c.expert.enabled = True  # the expert's 3-DoF arm on the learner side
    # m, the arm's three links (the air-hockey challenge's, scaled to 1.6 m)
    c.expert.link_lengths = tuple(round(x * 1.6 / AHC_TABLE_LENGTH, 5) for x in AHC_LINK_LENGTHS)
    # m, the arm's base behind the learner end
    c.expert.base_x = round(AHC_BASE_X * 1.6 / AHC_TABLE_LENGTH, 5)
    c.expert.joint_limits = AHC_JOINT_LIMITS  # rad, (low, high) of each joint
    c.expert.joint_vel_limits = AHC_JOINT_VEL_LIMITS  # rad/s, speed limit of each joint
    c.expert.init_qpos = AHC_INIT_QPOS  # rad, joint angles at reset
    c.expert.velocity_gain = 50.0  # actuator gain tracking joint-velocity commands
    c.expert.link_masses = (1.0, 0.6, 0.4)  # kg
    c.expert.armature = 0.1  # kg m^2 reflected rotor inertia per joint (keeps Euler stable)
    c.expert.mallet_mass = 0.1  # kg

    c.hand = ml_collections.ConfigDict()
    c.hand.enabled = False  # a scripted human hand (a free mallet) instead of the arm
    c.hand.max_speed = 3.0  # m/s, human range
    c.hand.init_x_from_learner_end = 0.15  # m
    c.hand.velocity_gain = 50.0  # actuator gain tracking the hand's velocity commands
    c.hand.mass = 0.5  # kg: mallet + the part of the arm behind it
    # m, table frame: the farthest toward the coach the hand mallet's centre goes (its joint
    # range). 0.0 is the centre line: a person at their end of the table keeps to their half.
    c.hand.max_x = 0.0

    # The coach's (robot's) mallet, where the robot waits after its serve: a static body the
    # puck bounces off (restitution table.mallet_restitution), at the coach's end, behind the
    # serve spot and clear of the goal and of the straight line from it to the coach end wall
    # (the robot's arm). A struck puck that touches it can no longer score (sim.rules).
    c.coach = ml_collections.ConfigDict()
    c.coach.enabled = True  # the robot's mallet on the table, a fixed body the puck bounces off
    # m: its centre's distance from the coach end wall (the paper gives none: a mallet's width
    # off the wall, behind the serve spot and the mid-table goal)
    c.coach.mallet_from_coach_end = 0.1
    c.coach.mallet_y = 0.0  # m: its centre's y (0: on the table's long axis)

    # Physics and episode.
    c.physics = ml_collections.ConfigDict()
    c.physics.dt = 0.002  # s, MuJoCo timestep
    c.physics.control_dt = 0.02  # s, one env step (50 Hz)
    c.physics.solver_iterations = 1  # Newton converges in one step on these few rows
    c.physics.ls_iterations = 3  # line-search iterations of the solver
    c.physics.tolerance = 1e-8  # solver early exit (MuJoCo's opt.tolerance)
    # MJX implementation: "jax" (pure JAX, differentiable, any device) or "warp" (MuJoCo Warp's
    # CUDA kernels called from JAX; the `warp` extra). Same MJCF, same outcomes.
    c.physics.impl = "jax"
    # Warp only: the most worlds (envs) one batched call steps at once. Warp keeps one contact
    # buffer for all of them: contacts per world (from the MJCF) x this many.
    c.physics.warp_worlds = 65536
    # Warp only: who captures the CUDA graph of each Warp call (warp.JaxCallableGraphMode):
    # "auto" (MJX's choice: "warp" on a GPU), "warp", "warp_staged" (through staging buffers,
    # with the copies inside the graph), "warp_staged_ex" (copies outside it), "jax" (JAX's
    # capture) or "none" (no graph: every kernel launched on its own).
    c.physics.warp_graph_mode = "auto"
    c.physics.max_time_s = 5.0  # episode time limit
    c.physics.stall_speed = 0.02  # m/s: a puck slower than this for stall_time_s has stalled
    c.physics.stall_time_s = 0.5  # s a puck slower than stall_speed takes to count as stalled
    c.physics.contact_time_s = 0.014  # impact duration (7 steps): sets the contact stiffness
    c.physics.condim = 1  # 1: frictionless impacts (air hockey); 3: with friction
    c.physics.friction = 0.1  # puck-rim / puck-mallet friction when condim = 3
    c.physics.miss_line = 0.04  # m from the learner end: a puck centre past it is a miss
    c.physics.touch_hysteresis = 0.001  # m: a touch ends once the gap exceeds this

    # Repel reward: sum of named terms x scales; raw terms land in metrics.
    c.reward = ml_collections.ConfigDict()
    c.reward.goal = 10.0  # paid once when the struck puck enters the goal
    c.reward.hit = 1.0  # paid once at the first mallet-puck touch
    # after the hit: the hitting state's velocity component along the aimed shot (the strike
    # direction that reaches the goal centre by the aimed family's path, sim.env.FAMILIES)
    c.reward.puck_velocity_to_goal = 1.0
    c.reward.approach = 0.5  # before the hit: mallet-puck distance shaping
    # the shot family the goal term pays for: "any" (any path into the goal; shaping along the
    # family whose direction the strike is closest to) or one of sim.env.FAMILIES ("direct",
    # "bank_left" off the +y rim, "bank_right" off the -y rim). An env state carries it in
    # info["aim"], so an expert population vmaps over it (rl.population).
    c.reward.aim = "any"

    # Optional overhead puck tracker (the paper's 240 Hz camera).
    c.tracking = ml_collections.ConfigDict()
    c.tracking.enabled = False  # observe the puck through the tracker (noise, rate, latency)
    c.tracking.rate_hz = 240.0  # tracker frames per second
    c.tracking.noise_std = 0.002  # m
    c.tracking.latency_s = 0.01  # s, delay of a tracked position

    c.num_envs = 16  # batch for the sim stage and benchmark
    return c


def _scaled_arm(length: float) -> dict:
    s = length / AHC_TABLE_LENGTH
    return {
        "expert.link_lengths": tuple(round(x * s, 5) for x in AHC_LINK_LENGTHS),
        "expert.base_x": round(AHC_BASE_X * s, 5),
    }


# Named alternatives for whole sub-sections: `--set sim.table=ahc`, `--set sim.goal=mid_table`
# (mjxcoach.config.set_value expands them into these dotted overrides).
NAMED = {
    "table": {
        # each table with its mid-table goal (the default geometry)
        "paper": {"table.length": 1.6, "table.width": 0.72, "goal.center": (0.4, 0.0),
                  "goal.size": (0.2, 0.3), "coach.mallet_y": 0.0, **_scaled_arm(1.6)},
        # the AHC arm's mallet reaches 4.6 m/s, a strike up to 8.4 m/s: a 10 ms impact (not
        # 14 ms) keeps such a puck on the table (rim_speed_limit)
        "ahc": {"table.length": 1.948, "table.width": 1.038, "goal.center": (0.487, 0.0),
                "goal.size": (0.2, 0.3), "coach.mallet_y": 0.0, "physics.contact_time_s": 0.01,
                **_scaled_arm(1.948)},
    },
    "goal": {  # on the paper's table; the coach's mallet beside a goal at its end wall
        "mid_table": {"goal.center": (0.4, 0.0), "goal.size": (0.2, 0.3), "coach.mallet_y": 0.0},
        "coach_end": {"goal.center": (0.75, 0.0), "goal.size": (0.1, 0.25),
                      "coach.mallet_y": 0.25},
    },
}

SPAWNS = ("fixed", "opposite_half")
IMPLS = ("jax", "warp")  # sim.physics.impl
WARP_GRAPH_MODES = ("auto", "warp", "warp_staged", "warp_staged_ex", "jax", "none")
FAMILIES = ("direct", "bank_left", "bank_right")  # bank_left: off the +y rim, the learner's left
AIMS = ("any",) + FAMILIES

PRESETS = {
    "quick": {"num_envs": 16},
    "paper": {"num_envs": 1024},
    "full": {"num_envs": 8192},
}


# The rim is a spring-damper: a puck reaching it at normal speed v overlaps it by at most v
# times mjcf.peak_overlap_per_speed (MuJoCo's Euler step at this dt). The puck stays on the
# table (its centre inside the rims) while the overlap stays below its radius; RIM_SAFETY
# leaves room for what that bound leaves out (the air cushion's damping only slows the puck).
RIM_SAFETY = 0.98


def rim_speed_limit(c: ml_collections.ConfigDict) -> float:
    """Fastest puck (m/s, normal to a rim) that the rim of the ``sim`` section ``c`` turns back
    with the puck's centre on the table."""
    per_speed = peak_overlap_per_speed(c.table.rim_restitution, c.physics.contact_time_s,
                                       c.physics.dt)
    return RIM_SAFETY * c.table.puck_radius / per_speed


def mallet_speed_limit(c: ml_collections.ConfigDict) -> float:
    """Fastest the learner's mallet can move (m/s): the hand's ``max_speed``, or for the arm
    the tip speed with every joint at its velocity limit and the arm straight (joint i moves
    the mallet at its speed times the length of the links beyond it)."""
    if c.hand.enabled:
        return float(c.hand.max_speed)
    lengths, limits = c.expert.link_lengths, c.expert.joint_vel_limits
    return float(sum(w * sum(lengths[i:]) for i, w in enumerate(limits)))


def fastest_puck(c: ml_collections.ConfigDict) -> tuple[float, float]:
    """(fastest serve, fastest strike) in m/s. An episode ends at the mallet's second touch
    (sim.env), so the puck is struck at most once: a mallet at speed ``V`` that keeps its speed
    through the impact (the actuators hold it) sends a puck arriving at ``v`` away at
    ``V + e (V + v)``, ``e`` the mallet restitution."""
    serve = (max(c.serve.speed_x) ** 2 + max(abs(v) for v in c.serve.vy) ** 2) ** 0.5
    if not (c.hand.enabled or c.expert.enabled):
        return serve, 0.0
    e, mallet = c.table.mallet_restitution, mallet_speed_limit(c)
    return serve, mallet + e * (mallet + serve)


def _require_rim_holds(c: ml_collections.ConfigDict) -> None:
    limit, (serve, strike) = rim_speed_limit(c), fastest_puck(c)
    hold = (f"the rim turns a puck back with its centre on the table up to {limit:.3g} m/s "
            f"at sim.physics.contact_time_s={c.physics.contact_time_s:g} and "
            f"sim.table.rim_restitution={c.table.rim_restitution:g} (a shorter contact time, "
            "with a smaller sim.physics.dt, holds faster pucks)")
    require(serve <= limit, "sim.serve.speed_x", tuple(c.serve.speed_x),
            f"a serve of up to {serve:.3g} m/s (with sim.serve.vy) would leave the table: {hold}")
    field, value = (("sim.hand.max_speed", c.hand.max_speed) if c.hand.enabled else
                    ("sim.expert.joint_vel_limits", tuple(c.expert.joint_vel_limits)))
    require(strike <= limit, field, value,
            f"the mallet reaches {mallet_speed_limit(c):.3g} m/s, so a strike sends the puck at "
            f"up to {strike:.3g} m/s and it would leave the table: {hold}")


def _require_coach_mallet_clear(c: ml_collections.ConfigDict) -> None:
    """The coach's mallet on the table, behind the serve spot, clear of the goal (with the arm
    from it to the end wall) and out of the learner's players' reach."""
    t, half_w = c.table, c.table.width / 2
    r_m, touch = t.mallet_radius, t.mallet_radius + t.puck_radius
    d, my = c.coach.mallet_from_coach_end, c.coach.mallet_y
    mx, _ = coach_mallet_xy(c)
    field = "sim.coach.mallet_from_coach_end"
    require(r_m <= d <= t.length - r_m, field, d,
            f"must be in [{r_m:g}, {t.length - r_m:g}] (the mallet on the table)")
    require(abs(my) <= half_w - r_m, "sim.coach.mallet_y", my,
            f"must be in [{-(half_w - r_m):g}, {half_w - r_m:g}] (the mallet on the table)")
    serve_d = c.serve.distance_from_coach_end
    require(d < serve_d - touch, field, d,
            f"must be < {serve_d - touch:g}: the mallet stands behind the serve spot "
            f"(sim.serve.distance_from_coach_end={serve_d:g}), clear of the puck there and of "
            "the served puck's line, by the puck and mallet radii")
    (gx, gy), (sx, sy) = c.goal.center, c.goal.size
    beside = abs(my - gy) >= sy / 2 + r_m  # the mallet's band to the end wall misses the goal
    behind = mx - r_m >= gx + sx / 2
    require(beside or behind, field if abs(my - gy) < sy / 2 else "sim.coach.mallet_y",
            d if abs(my - gy) < sy / 2 else my,
            f"puts the coach's mallet at ({mx:g}, {my:g}): it and the robot's arm (from it to "
            f"the coach end wall) must stay clear of the goal (x {gx - sx / 2:g}..{gx + sx / 2:g}"
            f", y {gy - sy / 2:g}..{gy + sy / 2:g}): behind it (sim.coach.mallet_from_coach_end"
            f" <= {c.table.length / 2 - gx - sx / 2 - r_m:g}) or beside it "
            f"(|sim.coach.mallet_y - {gy:g}| >= {sy / 2 + r_m:g})")
    # nothing of the learner's side collides with it: they must not meet
    if c.hand.enabled:
        require(c.hand.max_x + 2 * r_m <= mx, "sim.hand.max_x", c.hand.max_x,
                f"must be <= {mx - 2 * r_m:g}: the hand mallet must not reach the coach's "
                f"mallet at x = {mx:g}")
    if c.expert.enabled:
        reach = c.expert.base_x + sum(c.expert.link_lengths) + r_m
        require(reach + r_m <= mx, field, d,
                f"puts the coach's mallet within reach of the expert's arm (its mallet reaches "
                f"x = {reach:g})")
    if c.serve.spawn == "opposite_half":
        require(max(c.serve.spawn_x) < mx - touch, "sim.serve.spawn_x", tuple(c.serve.spawn_x),
                f"must stay below {mx - touch:g}: a spawned puck must not overlap the coach's "
                f"mallet at x = {mx:g}")


def validate(c: ml_collections.ConfigDict) -> None:
    p = "sim"
    require_positive(
        c, p, "table.length", "table.width", "table.puck_radius", "table.mallet_radius",
        "table.puck_mass", "physics.dt", "physics.control_dt", "physics.max_time_s",
        "physics.solver_iterations", "num_envs", "hand.max_speed", "serve.num_bins",
    )
    require_range(c, p, "table.rim_restitution", 1e-3, 1.0)
    require_range(c, p, "table.mallet_restitution", 1e-3, 1.0)
    require_range(c, p, "table.air_damping", 0.0, None)
    half_l, half_w = c.table.length / 2, c.table.width / 2
    require(c.table.puck_radius < half_w, "sim.table.puck_radius", c.table.puck_radius,
            f"must be < half the table width ({half_w})")
    steps = c.physics.control_dt / c.physics.dt
    require(abs(steps - round(steps)) < 1e-6 and round(steps) >= 1, "sim.physics.control_dt",
            c.physics.control_dt, f"must be a positive multiple of sim.physics.dt={c.physics.dt}")
    (gx, gy), (sx, sy) = c.goal.center, c.goal.size
    require(sx > 0 and sy > 0, "sim.goal.size", c.goal.size, "both sides must be > 0")
    inside = (abs(gx) + sx / 2 <= half_l + 1e-9) and (abs(gy) + sy / 2 <= half_w + 1e-9)
    require(inside, "sim.goal.center", c.goal.center,
            f"the goal rectangle must lie on the table (|x| <= {half_l}, |y| <= {half_w})")
    x0 = half_l - c.serve.distance_from_coach_end
    require(-half_l < x0 < half_l, "sim.serve.distance_from_coach_end",
            c.serve.distance_from_coach_end, f"must be in (0, {c.table.length})")
    lo, hi = c.serve.speed_x
    require(0 < lo <= hi, "sim.serve.speed_x", c.serve.speed_x,
            "must be (lo, hi) with 0 < lo <= hi")
    lo, hi = c.serve.vy
    require(lo <= hi, "sim.serve.vy", c.serve.vy, "must be (lo, hi) with lo <= hi")
    require(c.serve.spawn in SPAWNS, "sim.serve.spawn", c.serve.spawn,
            f"must be one of {', '.join(SPAWNS)}")
    slo, shi = c.serve.spawn_x
    end = half_l - c.table.puck_radius
    require(0.0 <= slo <= shi <= end, "sim.serve.spawn_x", c.serve.spawn_x,
            f"must be (lo, hi) with 0 <= lo <= hi <= {end:g} (the coach's half)")
    require(c.reward.aim in AIMS, "sim.reward.aim", c.reward.aim,
            f"must be one of {', '.join(AIMS)}")
    require_positive(c, p, "physics.contact_time_s", "hand.mass", "expert.mallet_mass",
                     "physics.ls_iterations", "physics.stall_time_s")
    require(c.physics.condim in (1, 3), "sim.physics.condim", c.physics.condim, "must be 1 or 3")
    require(c.physics.contact_time_s >= 2 * c.physics.dt, "sim.physics.contact_time_s",
            c.physics.contact_time_s, f"must be >= 2 * sim.physics.dt = {2 * c.physics.dt}")
    require_range(c, p, "physics.miss_line", 0.0, c.table.length / 2)
    require_range(c, p, "physics.tolerance", 0.0, 1.0)
    require(c.physics.impl in IMPLS, "sim.physics.impl", c.physics.impl,
            f"must be one of {', '.join(IMPLS)}")
    if c.physics.impl == "warp":
        require(importlib.util.find_spec("warp") is not None, "sim.physics.impl", "warp",
                "needs warp-lang: pip install 'mjxcoach[warp]'")
    require_positive(c, p, "physics.warp_worlds")
    require(c.physics.warp_graph_mode in WARP_GRAPH_MODES, "sim.physics.warp_graph_mode",
            c.physics.warp_graph_mode, f"must be one of {', '.join(WARP_GRAPH_MODES)}")
    require_positive(c, p, "expert.velocity_gain", "hand.velocity_gain", "expert.armature")
    require(len(c.expert.joint_vel_limits) == 3 and min(c.expert.joint_vel_limits) > 0,
            "sim.expert.joint_vel_limits", c.expert.joint_vel_limits, "must be 3 values > 0")
    limits = c.expert.joint_limits
    require(len(limits) == 3 and all(lo < hi for lo, hi in limits), "sim.expert.joint_limits",
            limits, "must be 3 (lo, hi) pairs with lo < hi")
    require(len(c.expert.init_qpos) == 3
            and all(lo <= q <= hi for q, (lo, hi) in zip(c.expert.init_qpos, limits)),
            "sim.expert.init_qpos", c.expert.init_qpos, f"must lie within joint_limits {limits}")
    r_m = c.table.mallet_radius
    require(-half_l + r_m < c.hand.max_x <= half_l - r_m, "sim.hand.max_x", c.hand.max_x,
            f"must be in ({-half_l + r_m:g}, {half_l - r_m:g}] (the mallet on the table; "
            "0.0 is the centre line)")
    hand_x = -half_l + c.hand.init_x_from_learner_end
    require(-half_l + r_m <= hand_x <= c.hand.max_x, "sim.hand.init_x_from_learner_end",
            c.hand.init_x_from_learner_end,
            f"must be in [{r_m}, {c.hand.max_x + half_l:g}] (the hand's range, up to "
            f"sim.hand.max_x={c.hand.max_x:g})")
    if c.coach.enabled:
        _require_coach_mallet_clear(c)
    if c.tracking.enabled:
        require_positive(c, p, "tracking.rate_hz")
        require_range(c, p, "tracking.noise_std", 0.0, None)
        frame = c.tracking.latency_s + 1.0 / c.tracking.rate_hz
        require(0 <= c.tracking.latency_s and frame < c.physics.control_dt,
                "sim.tracking.latency_s", c.tracking.latency_s,
                "latency + 1/rate_hz must be in [0, sim.physics.control_dt="
                f"{c.physics.control_dt})")
    require(len(c.expert.link_masses) == 3 and min(c.expert.link_masses) > 0,
            "sim.expert.link_masses", c.expert.link_masses, "must be 3 positive masses")
    require(len(c.expert.link_lengths) == 3 and min(c.expert.link_lengths) > 0,
            "sim.expert.link_lengths", c.expert.link_lengths, "must be 3 positive lengths")
    _require_rim_holds(c)
