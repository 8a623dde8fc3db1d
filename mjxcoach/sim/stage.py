"""``python train.py sim``: serve a batch of pucks, repel them with the scripted striker.

Writes ``sim.json`` (n_serves, success_rate, hit_rate, mean_time_to_goal_s, physics and env
steps/s measured after compilation), ``figures/table.png`` (serves in blue, hitting states in
red, as in the paper's Fig. 2) and ``figures/rollout.gif``.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from mjxcoach.config import ConfigError
from mjxcoach.io import figures
from mjxcoach.io.figures import save_figure
from mjxcoach.sim import env as env_lib
from mjxcoach.sim import render, report, scripted, serves
from mjxcoach.sim.env import AirHockeyEnv

STRIKE_SPEED = {"arm": 1.2, "hand": 1.5}  # m/s after the hit: within each striker's reach
CHUNK = 25  # env steps per compiled chunk (one progress-bar tick)


class Outcome(NamedTuple):
    """Per serve, frozen at the round's first done."""
    finished: jax.Array  # (B,) bool
    goal: jax.Array
    hit: jax.Array
    time: jax.Array
    hitting_state: jax.Array  # (B, 4)


def make_repel(env: AirHockeyEnv, striker: str):
    policy = (scripted.make_arm_policy if striker == "arm" else scripted.make_hand_policy)(
        env, speed=STRIKE_SPEED[striker])
    step, act = jax.vmap(env.step), jax.vmap(policy)

    def body(carry, _):
        state, out = carry
        state = step(state, act(state))
        new = (state.done > 0) & ~out.finished
        keep = lambda a, b: jnp.where(new.reshape(new.shape + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
        out = Outcome(out.finished | new, keep(state.info["goal"], out.goal),
                      keep(state.info["hit"], out.hit), keep(state.info["time"], out.time),
                      keep(state.info["hitting_state"], out.hitting_state))
        data0 = env_lib.world(state.pipeline_state, 0)
        frame = {"puck": env.puck_state(data0)}
        if env.expert_enabled:
            frame["arm_q"] = env.arm_q(data0)
        if env.hand_enabled:
            frame["hand"] = env.hand_state(data0)
        return (state, out), frame

    @jax.jit
    def chunk(state, out):
        return jax.lax.scan(body, (state, out), None, length=CHUNK)

    return chunk


def run(config, run, options) -> str:
    del options
    c = config.sim
    if c.expert.enabled:
        striker = "arm"
    elif c.hand.enabled:
        striker = "hand"
    else:
        raise ConfigError("sim.expert.enabled=False and sim.hand.enabled=False is invalid: the "
                          "sim stage needs a player to repel the serves (enable one)")
    env = AirHockeyEnv(c)
    n = int(c.num_envs)
    k_serve, k_reset = jax.random.split(jax.random.PRNGKey(int(config.seed)))
    one = jax.eval_shape(env.reset_with_serve, k_reset, jnp.zeros(2))  # traced, not allocated
    env_lib.check_batch(one, n, "sim.num_envs", c)
    serve_v = serves.sample_serves(k_serve, n, c)
    state0 = jax.jit(jax.vmap(env.reset_with_serve))(jax.random.split(k_reset, n), serve_v)
    out, frames, env_sps = _repel_all(c, env, striker, state0, run)

    goal, hit = np.asarray(out.goal), np.asarray(out.hit)
    t_end = np.asarray(out.time)
    result = {
        "n_serves": n,
        "striker": striker,
        "success_rate": float(goal.mean()),
        "hit_rate": float(hit.mean()),
        "mean_time_to_goal_s": float(t_end[goal].mean()) if goal.any() else None,
        "env_steps_per_s": env_sps,
        "physics_steps_per_s": None if env_sps is None else env_sps * env.n_substeps,
        "device": str(jax.devices()[0].platform),
    }
    frames = {k: np.concatenate([f[k] for f in frames]) for k in frames[0]}
    end = int(np.ceil(float(t_end[0]) / c.physics.control_dt)) + 5 if out.finished[0] else None
    frames = {k: v[:end] for k, v in frames.items()}

    run.write_json("sim.json", result)
    with figures.beside(lambda: render.render_rollout_gif(c, frames, run.figures / "rollout.gif",
                                                          every=2)):
        _table_figure(c, env, state0, serve_v, np.asarray(out.hitting_state), hit, run)

    return report.section(c, result)


def _repel_all(c, env, striker, state, run):
    """Step every serve in compiled chunks until all are done (or ``sim.physics.max_time_s``),
    logging each chunk -> (Outcome, the first serve's frames per chunk, env steps/s).

    The steps/s leave out chunk 0 (it includes the compilation): None when only it ran.
    """
    n = int(c.num_envs)
    z = jnp.zeros(n, bool)
    out = Outcome(z, z, z, jnp.zeros(n, jnp.float32), jnp.zeros((n, 4), jnp.float32))
    chunk = make_repel(env, striker)
    n_chunks = int(np.ceil(c.physics.max_time_s / c.physics.control_dt / CHUNK))

    frames, timed_s, timed_steps = [], 0.0, 0
    bar = tqdm(range(n_chunks), desc=f"sim: {n} serves, scripted {striker}", unit="chunk")
    for i in bar:
        t0 = time.perf_counter()
        (state, out), frame = jax.block_until_ready(chunk(state, out))
        if i > 0:  # chunk 0 includes the compilation
            timed_s += time.perf_counter() - t0
            timed_steps += n * CHUNK
        frames.append(jax.tree.map(np.asarray, frame))
        bar.set_postfix(done=int(out.finished.sum()), goals=int(out.goal.sum()))
        run.log(chunk=i, time_s=(i + 1) * CHUNK * c.physics.control_dt,
                finished=int(out.finished.sum()), goals=int(out.goal.sum()))
        if bool(out.finished.all()) and i > 0:
            break
    return out, frames, (timed_steps / timed_s if timed_s > 0 else None)


def _table_figure(c, env, state, serve_v, hitting_states, hit, run):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    # one compiled slice of every leaf (indexed one by one, each leaf's shape compiles its own)
    data0 = jax.device_get(jax.jit(env_lib.world, static_argnums=1)(state.pipeline_state, 0))
    start = np.array([serves.serve_start_x(c), 0.0])
    render.render_state(c, start, arm_q=env.arm_q(data0) if env.expert_enabled else None,
                        hand_xy=env.hand_state(data0)[:2] if env.hand_enabled else None, ax=ax)
    for v in np.asarray(serve_v)[:16]:
        render.draw_arrow(ax, start, v, "tab:blue")
    for s_h in hitting_states[hit][:16]:
        render.draw_arrow(ax, s_h[:2], s_h[2:], "tab:red")
    ax.set_title("serves (blue) and hitting states (red)", fontsize=9)
    save_figure(fig, run.figures / "table.png")
