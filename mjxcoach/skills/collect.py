"""Roll a policy out over many serves in one batched call; keep (s0, s_h) of successful repels.

``policy(state, aux) -> action`` is any function of the env state and a per-episode ``aux``
pytree (``None`` for a plain policy): the trained expert (through its ATACOM wrapper) or, until
one exists, the scripted striker of ``mjxcoach.sim.scripted`` with a per-episode aim. Each
episode runs until its first ``done`` (goal, puck past the learner or stalled, second touch, time
limit); after that its state is frozen, so one fixed-length ``lax.scan`` serves every episode.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.sim import serves as serves_lib


class Repels(NamedTuple):
    s0: jax.Array  # (N, 4) serve: puck (x, y, vx, vy) as served
    s_h: jax.Array  # (N, 4) hitting state: puck right after the learner-side hit (0 if none)
    success: jax.Array  # (N,) bool: repelled into the goal
    hit: jax.Array  # (N,) bool
    time: jax.Array  # (N,) s at the end of the episode


def make_collect(env, policy, n_steps: int | None = None):
    """``collect(serves (N, 2), key, aux=None) -> Repels``, jitted and vmapped over serves (and
    over ``aux``'s leading axis)."""
    n_steps = n_steps or int(np.ceil(env.config.physics.max_time_s / env.dt)) + 1

    def one(serve, key, aux):
        state = env.reset_with_serve(key, serve)

        def body(carry, _):
            state, done = carry
            nxt = env.step(state, policy(state, aux))
            state = jax.tree.map(lambda old, new: jnp.where(done, old, new), state, nxt)
            return (state, done | (nxt.done > 0)), None

        (state, _), _ = jax.lax.scan(body, (state, jnp.zeros((), bool)), None, length=n_steps)
        info = state.info
        return Repels(info["serve"], info["hitting_state"], info["goal"].astype(bool),
                      info["hit"].astype(bool), info["time"])

    def collect(serves, key, aux=None):
        keys = jax.random.split(key, serves.shape[0])
        return jax.vmap(one, in_axes=(0, 0, None if aux is None else 0))(serves, keys, aux)

    return jax.jit(collect)


class ScriptedAim(NamedTuple):
    bank: jax.Array  # (N,) int in {-1, 0, 1}: banked off the -y rim, direct, off the +y rim
    speed: jax.Array  # (N,) m/s after the hit


def scripted_expert(env):
    """The scripted arm striker as a stand-in expert: ``policy(state, ScriptedAim)``."""
    from mjxcoach.sim import scripted

    params = scripted.default_striker(env.config)

    def policy(state, aim: ScriptedAim):
        puck = env.puck_state(state.pipeline_state)
        _, at_line = scripted.predict_crossing(puck, params.hit_x, env.config)
        dirs = jnp.stack([scripted.aim_at_goal(at_line[:2], env.config, b) for b in (-1, 0, 1)])
        target = aim.speed * dirs[aim.bank + 1]
        return scripted.arm_strike_action(env, state, target, params)

    return policy


def random_aims(key, n: int, speed=(1.0, 1.6)) -> ScriptedAim:
    k_bank, k_speed = jax.random.split(key)
    return ScriptedAim(jax.random.randint(k_bank, (n,), -1, 2),
                       jax.random.uniform(k_speed, (n,), minval=speed[0], maxval=speed[1]))


def make_serves(config, key) -> jax.Array:
    """The serves to roll out: random from the serve distribution, or a grid (``collect.grid``)."""
    n = int(config.skills.collect.n_serves)
    if config.skills.collect.grid:
        side = int(np.ceil(np.sqrt(n)))
        return serves_lib.serve_grid(side, side, config.sim)[:n]
    return serves_lib.sample_serves(key, n, config.sim)


def success_by_region(repels: Repels, sim_config) -> list[dict]:
    """The expert's success rate in each of the 16 serve-velocity bins (the Partition bins)."""
    serve = np.asarray(repels.s0)[:, 2:4]
    bins = np.asarray(serves_lib.bin_of_serve(jnp.asarray(serve), sim_config))
    bounds = np.asarray(serves_lib.partition_bins(sim_config))
    success = np.asarray(repels.success)
    rows = []
    for b in range(bounds.shape[0]):
        mask = bins == b
        rows.append(dict(bin=b, speed_x=bounds[b, 0].tolist(), vy=bounds[b, 1].tolist(),
                         n=int(mask.sum()),
                         success_rate=float(success[mask].mean()) if mask.any() else None))
    return rows
