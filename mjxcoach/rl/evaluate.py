"""Evaluation of an expert on held-out serves: success, constraint violations, time to goal,
hitting states; figures (learning curve, hitting-state scatter, constraint margins) and a
rollout GIF.

``eval.json`` holds exactly the public keys (``success_rate``, ``max_violation``,
``mean_time_to_goal_s``, ``n_serves``); ``eval_details.json`` adds hit rate, violation rate and
the constraint-wise worst values.

**A rollout that is not finite fails.** An episode whose observation, reward or constraint values
stop being finite (a diverged policy: NaN weights give NaN actions) counts as a miss and as an
infinite violation, never as 0 (a max over NaN can drop it): ``EvalResult.finite`` says which,
``summary`` reports ``max_violation`` as null and counts them (``non_finite_serves``), and the
expert stage stops with :class:`NonFiniteError` once it has written what it measured.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from brax.envs.base import Env

from mjxcoach.rl import constraints as cons
from mjxcoach.sharding import padded_map
from mjxcoach.sim import serves as serves_lib
from mjxcoach.sim.env import FAMILIES, family_of_bank, scan_until, with_aim


class NonFiniteError(RuntimeError):
    """An evaluated policy's rollouts are not finite (training diverged); the message says on
    how many serves and where to look. The command line prints it as one line."""


class EvalResult(NamedTuple):
    """One entry per serve."""

    serve: jax.Array  # (n, 2)
    success: jax.Array  # (n,) puck in the goal after the single hit, by the aimed family
    goal: jax.Array  # (n,) puck in the goal after the single hit, by any path
    family: jax.Array  # (n,) int32 family (sim.env.FAMILIES) of the goal; -1 where none
    hit: jax.Array  # (n,)
    time_to_goal: jax.Array  # (n,) s, NaN where no goal
    max_violation: jax.Array  # (n,) over the episode
    worst_constraint: jax.Array  # (n, 14) max of each c_i over the episode
    hitting_state: jax.Array  # (n, 4) puck right after the hit
    episode_return: jax.Array  # (n,)
    episode_length: jax.Array  # (n,) env steps until done
    finite: jax.Array  # (n,) every observation, reward and constraint of the episode finite


class Trajectory(NamedTuple):
    """One rollout, per env step (T, ...)."""

    puck: jax.Array  # (T, 4)
    q: jax.Array  # (T, 3)
    qd: jax.Array  # (T, 3)
    constraints: jax.Array  # (T, 14)
    alive: jax.Array  # (T,) before or at the done step


def held_out_serves(config: ml_collections.ConfigDict, n: int | None = None,
                    seed: int | None = None) -> jax.Array:
    """Serves from the paper's distribution drawn with ``seed`` (default ``rl.eval.seed``, the
    final evaluation's; ``rl.eval.curve_seed`` for the curve's validation serves), never used
    to train."""
    n = int(config.rl.eval.num_serves) if n is None else n
    seed = int(config.rl.eval.seed) if seed is None else int(seed)
    return serves_lib.sample_serves(jax.random.PRNGKey(seed), n, config.sim)


def num_eval_steps(sim) -> int:
    """Steps of an evaluation episode: ``sim.physics.max_time_s / control_dt`` rounded up, + 1."""
    return int(math.ceil(sim.physics.max_time_s / sim.physics.control_dt)) + 1


class _Tally(NamedTuple):
    """What an evaluation keeps of an episode, accumulated step by step until its first done
    (not the trajectory: MJX data is large)."""

    goal_steps: jax.Array  # steps with the reward's goal term (a goal of the aimed family)
    goal_time: jax.Array  # sum of their times
    worst: jax.Array  # (14,) max of each constraint
    goal_any: jax.Array  # info["goal"] at the done step: in the goal by any path
    bank: jax.Array
    hit: jax.Array
    hitting_state: jax.Array
    episode_return: jax.Array
    length: jax.Array  # env steps until the first done
    finite: jax.Array  # every observation, reward and constraint so far finite


def _start(env, serve, key, aim):
    state = env.reset_with_serve(key, serve)
    return state if aim is None else with_aim(state, aim)


def _episode_tally(env, policy, limits, serve, key, num_steps, aim=None, record=False):
    """The evaluation of one episode: a while loop that stops at its first done -> (_Tally,
    its Trajectory where ``record``, else None). The trajectory is :func:`_episode`'s (the same
    steps, rows after the first done zeros)."""
    state = _start(env, serve, key, aim)
    base = env.unwrapped
    c0 = cons.constraints(base.arm_q(state.pipeline_state), base.arm_qd(state.pipeline_state),
                          limits)
    zero = jnp.zeros(())
    tally = _Tally(zero, zero, jnp.full(c0.shape, -jnp.inf), jnp.zeros((), bool),
                   state.info["bank"], state.info["hit"], state.info["hitting_state"], zero,
                   jnp.zeros((), jnp.int32), jnp.all(jnp.isfinite(state.obs)))

    def body(carry, _):
        state, alive, t = carry
        nstate = env.step(state, policy(state.obs))
        ps = nstate.pipeline_state
        c = cons.constraints(base.arm_q(ps), base.arm_qd(ps), limits)
        goal = nstate.metrics["goal"]
        finite = (t.finite & jnp.all(jnp.isfinite(nstate.obs)) & jnp.isfinite(nstate.reward)
                  & jnp.all(jnp.isfinite(c)))
        t = _Tally(t.goal_steps + goal, t.goal_time + goal * nstate.info["time"],
                   jnp.maximum(t.worst, c), nstate.info["goal"], nstate.info["bank"],
                   nstate.info["hit"], nstate.info["hitting_state"], t.episode_return
                   + nstate.reward, t.length + 1, finite)
        out = (c, alive, base.puck_state(ps), base.arm_q(ps), base.arm_qd(ps)) if record else None
        # a non-finite state ends the episode (its done flag may be NaN, which is not done)
        return (nstate, (nstate.done < 0.5) & finite, t), out

    (_, _, tally), out = scan_until(body, (state, jnp.ones((), bool), tally), num_steps,
                                    lambda carry: ~carry[1], outputs=record)
    if not record:
        return tally, None
    c, alive, puck, q, qd = out
    return tally, Trajectory(puck, q, qd, c, alive)


def _episode(env, policy, limits, serve, key, num_steps, aim=None) -> Trajectory:
    state = _start(env, serve, key, aim)
    base = env.unwrapped

    def body(carry, _):
        state, alive = carry
        nstate = env.step(state, policy(state.obs))
        ps = nstate.pipeline_state
        c = cons.constraints(base.arm_q(ps), base.arm_qd(ps), limits)
        out = (c, alive, base.puck_state(ps), base.arm_q(ps), base.arm_qd(ps))
        return (nstate, alive & (nstate.done < 0.5)), out

    # the steps after the episode's first done are masked by `alive` (zeros: never run)
    (_, _), (c, alive, puck, q, qd) = scan_until(
        body, (state, jnp.ones((), bool)), num_steps, lambda carry: ~carry[1])
    return Trajectory(puck, q, qd, c, alive)


def make_evaluate(config: ml_collections.ConfigDict, env: Env, policy: Callable,
                  num_steps: int | None = None, batch_size: int = 4096,
                  first_trajectory: bool = False):
    """``evaluate(serves (n, 2), key) -> EvalResult`` for a deterministic ``policy(obs) -> u``.

    ``env`` is the expert's env (ATACOM-wrapped :class:`AirHockeyEnv`, no auto-reset) with
    ``reset_with_serve``; episodes run for at most ``num_steps`` and count until their first
    done. ``success`` counts goals of the aimed family (the reward's goal term), ``goal`` any
    goal. Serves run in vmapped batches of at most ``batch_size``, all of one size
    (:func:`even_batches`): one compiled episode loop, where a remainder batch would compile a
    second. A batch's loop runs until its longest episode ends, one batch after another, so
    fewer batches take fewer steps; an episode's state is a few kB, so the default bounds the
    memory only of evaluations far larger than the presets'. ``first_trajectory``:
    ``evaluate`` returns ``(EvalResult, Trajectory)``, the trajectory of the first serve's
    episode (the one :func:`make_rollout` gives for its key), recorded by the same loop (for
    the figures).
    """
    num_steps = num_eval_steps(config.sim) if num_steps is None else num_steps
    limits = cons.from_config(config.sim, config.rl)

    def one(serve, key, aim):
        t, traj = _episode_tally(env, policy, limits, serve, key, num_steps, aim,
                                 record=first_trajectory)
        ok = t.finite  # a non-finite episode is a miss and an infinite violation
        goal = (t.goal_steps > 0.5) & ok
        goal_any = t.goal_any & ok
        family = jnp.where(goal_any, family_of_bank(t.bank), -1)
        worst = jnp.where(ok, t.worst, jnp.inf)
        return EvalResult(
            serve=serve, success=goal, goal=goal_any, family=family, hit=t.hit & ok,
            time_to_goal=jnp.where(goal, t.goal_time / jnp.maximum(t.goal_steps, 1), jnp.nan),
            max_violation=jnp.maximum(jnp.max(worst), 0.0), worst_constraint=worst,
            hitting_state=t.hitting_state, episode_return=t.episode_return,
            episode_length=t.length, finite=ok), traj

    def evaluate(serves: jax.Array, key: jax.Array, aim=None):
        """``aim`` (int, may be traced): the env's ``info["aim"]`` (default: the config's)."""
        n = serves.shape[0]
        keys = jax.random.split(key, n)
        size, _ = even_batches(n, batch_size)
        # padding repeats the first serve; its rows are dropped (episodes are independent)
        result, traj = padded_map(lambda xs: one(*xs, aim), (serves, keys), size)
        if not first_trajectory:
            return result
        return result, jax.tree.map(lambda x: x[0], traj)

    return evaluate


def even_batches(n: int, batch_size: int) -> tuple[int, int]:
    """(batch size, padded count) of ``n`` items in the fewest batches of at most
    ``batch_size``, all of one size: 1000 in batches of at most 256 -> 4 batches of 250 (no
    padding), 1001 -> 4 of 251 (1004: 3 padded)."""
    batches = -(-n // max(1, min(batch_size, n)))
    size = -(-n // batches)
    return size, size * batches


def make_rollout(config: ml_collections.ConfigDict, env: Env, policy: Callable,
                 num_steps: int | None = None):
    """``rollout(serve (2,), key, aim=None) -> Trajectory`` of one episode (for figures and the
    GIF)."""
    num_steps = num_eval_steps(config.sim) if num_steps is None else num_steps
    limits = cons.from_config(config.sim, config.rl)
    return lambda serve, key, aim=None: _episode(env, policy, limits, serve, key, num_steps,
                                                 aim)


def summary(result: EvalResult, tolerance: float) -> tuple[dict, dict]:
    """-> (eval.json dict with the public keys, details dict)."""
    r = jax.tree.map(np.asarray, result)
    t = r.time_to_goal[r.success]
    finite = r.finite.all()
    main = {
        "success_rate": float(r.success.mean()),
        # None (null) where a rollout is not finite: undefined, never a safe-looking 0
        "max_violation": float(r.max_violation.max()) if finite else None,
        "mean_time_to_goal_s": float(t.mean()) if t.size else None,
        "n_serves": int(r.success.shape[0]),
    }
    details = {
        "goal_rate": float(r.goal.mean()),  # by any path
        "family_share": {name: float((r.family == i).mean()) for i, name in enumerate(FAMILIES)},
        "hit_rate": float(r.hit.mean()),
        "violation_rate": float((r.max_violation > tolerance).mean()),
        "tolerance": tolerance,
        "mean_return": float(r.episode_return.mean()),
        "mean_episode_steps": float(r.episode_length.mean()),
        "worst_constraint": {n: float(v) for n, v in zip(cons.NAMES, r.worst_constraint.max(0))},
        "non_finite_serves": int((~r.finite).sum()),
    }
    return main, details


def check_finite(result: EvalResult, what: str) -> None:
    """Raise :class:`NonFiniteError` where any rollout of ``result`` is not finite."""
    bad = int((~np.asarray(result.finite)).sum())
    if bad:
        n = int(np.asarray(result.finite).size)
        raise NonFiniteError(
            f"{what}: the policy's rollouts are not finite on {bad} of {n} held-out serves "
            "(training diverged: see metrics.jsonl for the update where the loss or the "
            "parameters stopped being finite); eval.json counts them as misses and reports "
            "max_violation as null")


# --- figures ----------------------------------------------------------------------------------
def _table(ax, sim_config):
    import matplotlib.patches as patches

    t, g = sim_config.table, sim_config.goal
    ax.add_patch(patches.Rectangle((-t.length / 2, -t.width / 2), t.length, t.width,
                                   fill=False, lw=2, color="k"))
    ax.add_patch(patches.Rectangle((g.center[0] - g.size[0] / 2, g.center[1] - g.size[1] / 2),
                                   g.size[0], g.size[1], color="tab:green", alpha=0.3))
    ax.axvline(0.0, color="0.7", lw=1, ls="--")
    ax.set_aspect("equal")
    ax.set_xlim(-t.length / 2 - 0.5, t.length / 2 + 0.05)
    ax.set_ylim(-t.width / 2 - 0.05, t.width / 2 + 0.05)


def plot_learning_curve(records: list[dict], names: dict | None = None):
    """Return, success and violation per update, one line per ``seed`` field (a seed or a
    population member; ``names`` maps it to a legend label)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    seeds = sorted({r.get("seed", 0) for r in records})
    names = names or {}
    for s in seeds:
        rs = [r for r in records if r.get("seed", 0) == s]
        x = [r["env_steps"] for r in rs]
        label = names.get(s, f"seed {s}") if len(seeds) > 1 else None
        for ax, key in zip(axes, ("episode_return", "success_rate", "max_violation")):
            ax.plot(x, [r[key] for r in rs], label=label)
    for ax, title in zip(axes, ("episode return", "success rate (training episodes)",
                                "max constraint violation")):
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    if len(seeds) > 1:
        axes[0].legend()
    fig.tight_layout()
    return fig


def plot_heldout_curve(rows: list[dict], bar: float = 0.95):
    """Held-out success against env steps per member (``rl.population.read_curve``'s lines),
    one colour per family, one line style per seed, the quality bar dashed."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    families = list(dict.fromkeys(r["family"] for r in rows))
    for member in sorted({r["member"] for r in rows}):
        rs = [r for r in rows if r["member"] == member]
        ax.plot([r["env_steps"] for r in rs], [r["success_rate"] for r in rs], marker="o",
                ms=3, color=f"C{families.index(rs[0]['family'])}",
                ls=("-", "--", ":", "-.")[rs[0]["seed"] % 4],
                label=f"{rs[0]['family']}, seed {rs[0]['seed']}")
    ax.axhline(bar, color="k", lw=0.8, ls=":", label=f"{bar:.0%}")
    ax.set(xlabel="env steps per member", ylabel="validation success", ylim=(0, 1.02),
           title=f"success during training ({rows[0]['n_serves']} validation serves)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def plot_hitting_states(result: EvalResult, sim_config, title: str | None = None):
    import matplotlib.pyplot as plt

    r = jax.tree.map(np.asarray, result)
    fig, ax = plt.subplots(figsize=(8, 4))
    _table(ax, sim_config)
    for ok, color, label in ((True, "tab:red", "goal"), (False, "tab:gray", "no goal")):
        m = r.hit & (r.success == ok)
        if m.any():
            hs = r.hitting_state[m]
            ax.quiver(hs[:, 0], hs[:, 1], hs[:, 2], hs[:, 3], color=color, angles="xy",
                      scale_units="xy", scale=4.0, width=0.003, label=f"{label} ({m.sum()})")
    ax.set_title(f"{title + ': ' if title else ''}hitting states s_h on {r.success.shape[0]} "
                 f"held-out serves (success {r.success.mean():.0%})")
    ax.legend(loc="lower right", fontsize=8)
    return fig


def plot_margins(traj: Trajectory, control_dt: float):
    import matplotlib.pyplot as plt

    alive = np.asarray(traj.alive)
    c = np.asarray(traj.constraints)[alive]
    time = np.arange(c.shape[0]) * control_dt
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), sharex=True)
    for i, name in enumerate(cons.NAMES):
        ax = axes[0] if i < cons.NUM_POSITION else axes[1]
        ax.plot(time, -c[:, i], label=name)
    titles = ("position margins -c(q) (rad, m)", "velocity margins (rad/s, m/s)")
    for ax, title in zip(axes, titles):
        ax.axhline(0.0, color="k", lw=1)
        ax.set_title(title)
        ax.set_xlabel("time (s)")
        ax.legend(fontsize=6, ncol=2)
        ax.set_yscale("symlog", linthresh=0.05)
    fig.tight_layout()
    return fig


def write_rollout_gif(path, traj: Trajectory, sim, frames: int = 60):
    """A top-down GIF of one rollout until its done step (``mjxcoach.sim.render``); ``sim`` is
    the sim section."""
    from mjxcoach.sim import render

    n = max(int(np.asarray(traj.alive).sum()), 1)
    every = max(1, math.ceil(n / frames))
    return render.render_rollout_gif(
        sim, {"puck": np.asarray(traj.puck)[:n], "arm_q": np.asarray(traj.q)[:n]},
        path, every=every)
