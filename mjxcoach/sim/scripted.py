"""A scripted striker: makes the hand (or the arm's mallet) hit the puck to a target velocity.

Impact model (frictionless, mallet much heavier than the puck, restitution ``e``): with contact
normal ``n`` (mallet centre -> puck centre) and mallet velocity ``s n`` at impact,

    v_puck' = v_puck + (1 + e) (s - v_puck . n) n.

So a target post-hit velocity ``T`` is reached exactly with ``n = (T - v) / |T - v|`` and
``s = |T - v| / (1 + e) + v . n``. The striker predicts where and when the puck crosses the
hitting line ``x = hit_x`` (straight line with the air-cushion decay and at most one side-rim
bounce), waits at a launch point behind the contact point, then runs along ``n`` at speed ``s``
so that it meets the puck there, with position feedback on that run-up path. After the hit it
stops (one hit per round). The arm version maps the same mallet velocity through the arm
Jacobian's pseudo-inverse.

Everything is pure JAX over one env state, so ``jax.vmap`` batches it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjxcoach.sim import arm


class StrikerParams(NamedTuple):
    hit_x: float  # the hitting line (table frame x)
    run_time_s: float = 0.12  # run-up duration at the strike speed
    gain: float = 12.0  # 1/s: position feedback onto the planned mallet path
    lead_s: float = 0.01  # s: the velocity actuator's lag, compensated by looking ahead


def default_striker(sim) -> StrikerParams:
    return StrikerParams(hit_x=-sim.table.length / 2 + 0.25)


def aim_at_goal(puck_xy: jax.Array, sim, bank: int = 0) -> jax.Array:
    """Unit direction from ``puck_xy`` to the goal centre: direct (``bank=0``) or banked off the
    +y (``bank=+1``) or -y (``bank=-1``) side rim. A bank leaves the rim flatter by the rim
    restitution e, so its x run splits as ``dx = cot(theta) ((w - side y) + (w - side g_y) / e)``
    (w: the rim line the puck centre bounces on; as ``analytic.bank_angle``)."""
    gx, gy = sim.goal.center
    x, y = puck_xy[..., 0], puck_xy[..., 1]
    if bank:
        w = sim.table.width / 2 - sim.table.puck_radius
        run_y = (w - bank * y) + (w - bank * gy) / sim.table.rim_restitution
        angle = bank * jnp.arctan2(run_y, gx - x)
    else:
        angle = jnp.arctan2(gy - y, gx - x)
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)


def predict_crossing(puck: jax.Array, hit_x: float, sim):
    """When and where the puck (x, y, vx, vy) crosses ``x = hit_x``; its velocity there.

    Returns ``(t, state)`` with ``t = inf`` when it will not (moving away or stopping first).
    Straight motion with speed decaying as ``exp(-air_damping t)``, one side-rim bounce.
    """
    a = sim.table.air_damping
    x, y, vx, vy = puck
    dist = hit_x - x
    # x(t) = x + vx (1 - exp(-a t)) / a; solve x(t) = hit_x
    frac = jnp.where(a > 0, a * dist / jnp.where(vx == 0, 1e-9, vx), 0.0)
    reachable = (dist * vx > 0) & (frac < 1.0)
    if a > 0:
        t = -jnp.log1p(-jnp.clip(frac, -1e9, 1 - 1e-6)) / a
    else:
        t = dist / jnp.where(vx == 0, 1e-9, vx)
    t = jnp.where(dist * vx <= 0, jnp.where(jnp.abs(dist) < 1e-4, 0.0, jnp.inf), t)
    t = jnp.where(reachable | (jnp.abs(dist) < 1e-4), t, jnp.inf)
    t_fin = jnp.where(jnp.isfinite(t), t, 0.0)
    tau = (1 - jnp.exp(-a * t_fin)) / a if a > 0 else t_fin  # distance / speed travelled
    decay = jnp.exp(-a * t_fin)
    y_free = y + vy * tau
    wall = sim.table.width / 2 - sim.table.puck_radius
    over = jnp.abs(y_free) - wall
    e = sim.table.rim_restitution
    y_hit = jnp.where(over > 0, jnp.sign(y_free) * (wall - e * over), y_free)
    vy_hit = jnp.where(over > 0, -e * vy, vy) * decay
    state = jnp.stack([jnp.asarray(hit_x, jnp.float32), y_hit, vx * decay, vy_hit])
    return t, state


def plan_strike(puck: jax.Array, mallet_xy: jax.Array, target: jax.Array, sim,
                params: StrikerParams) -> jax.Array:
    """Mallet velocity command (2,) for one control step of the strike plan."""
    t_c, p = predict_crossing(puck, params.hit_x, sim)
    e = sim.table.mallet_restitution
    v = p[2:]
    delta = target - v
    lam = jnp.linalg.norm(delta) + 1e-9
    n = delta / lam
    s = lam / (1 + e) + jnp.dot(v, n)
    d = sim.table.puck_radius + sim.table.mallet_radius
    contact = p[:2] - n * d  # mallet centre at impact
    # run-up length: s * run_time, shortened so the launch point stays on the table
    half = jnp.array([sim.table.length / 2, sim.table.width / 2]) - sim.table.mallet_radius
    # moving from `contact` along -n, axis i meets the boundary after (half_i + sign(n_i) c_i)/|n_i|
    room = jnp.min(jnp.where(jnp.abs(n) > 1e-6,
                             (half + jnp.sign(n) * contact) / jnp.maximum(jnp.abs(n), 1e-6),
                             jnp.inf))
    run = jnp.clip(jnp.minimum(s * params.run_time_s, room - 0.005), 0.0, None)
    t_run = run / jnp.maximum(s, 1e-3)
    # planned mallet position `lead_s` ahead: launch point until the run-up starts, then the path
    ahead = jnp.where(jnp.isfinite(t_c), t_c - params.lead_s, 1e3)
    on_path = contact - n * s * jnp.clip(ahead, 0.0, t_run)
    goal_pos = jnp.where(jnp.isfinite(t_c), on_path, mallet_xy)
    feedforward = jnp.where(jnp.isfinite(t_c) & (ahead <= t_run), s * n, 0.0)
    return feedforward + params.gain * (goal_pos - mallet_xy)


def hand_strike_action(env, state, target: jax.Array, params: StrikerParams | None = None):
    """Action (env.action_size,) that makes the hand strike the puck to velocity ``target``;
    the arm (if on) holds still. After the first hit the hand stops."""
    params = params or default_striker(env.config)
    data = state.pipeline_state
    hand = env.hand_state(data)
    v = plan_strike(env.puck_state(data), hand[:2], target, env.config, params)
    v = jnp.where(state.info["hit"], 0.0, v)
    a = v / env.config.hand.max_speed
    return jnp.concatenate([jnp.zeros(3 * env.expert_enabled), a])


def arm_strike_action(env, state, target: jax.Array, params: StrikerParams | None = None):
    """Action (env.action_size,) that makes the arm's mallet strike the puck to ``target``
    (mallet velocity through the Jacobian pseudo-inverse); the hand (if on) holds still."""
    params = params or default_striker(env.config)
    data = state.pipeline_state
    e = env.config.expert
    q = env.arm_q(data)
    mallet = arm.forward_kinematics(q, e.link_lengths, e.base_x)
    v = plan_strike(env.puck_state(data), mallet, target, env.config, params)
    v = jnp.where(state.info["hit"], 0.0, v)
    jac = arm.jacobian(q, e.link_lengths, e.base_x)
    qd = arm.pinv(jac, rtol=1e-3) @ v  # closed form: no LAPACK call under vmap
    limits = jnp.asarray(e.joint_vel_limits, jnp.float32)
    a = qd / limits
    a = a / jnp.maximum(1.0, jnp.max(jnp.abs(a)))  # keep the direction when saturating
    return jnp.concatenate([a, jnp.zeros(2 * env.hand_enabled)])


def _goal_policy(env, strike_action, speed: float, bank: int, params: StrikerParams | None):
    params = params or default_striker(env.config)

    def policy(state):
        _, p = predict_crossing(env.puck_state(state.pipeline_state), params.hit_x, env.config)
        target = speed * aim_at_goal(p[:2], env.config, bank)
        return strike_action(env, state, target, params)

    return policy


def make_hand_policy(env, speed: float = 1.5, bank: int = 0, params: StrikerParams | None = None):
    """``policy(state) -> action``: the hand strikes every puck toward the goal at ``speed``."""
    return _goal_policy(env, hand_strike_action, speed, bank, params)


def make_arm_policy(env, speed: float = 1.2, bank: int = 0, params: StrikerParams | None = None):
    """``policy(state) -> action``: the arm strikes every puck toward the goal at ``speed``."""
    return _goal_policy(env, arm_strike_action, speed, bank, params)

