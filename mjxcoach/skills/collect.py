"""Roll a policy out over many serves in one batched call; keep (s0, s_h) of successful repels.

``policy(state, aux) -> action`` is any function of the env state and a per-episode ``aux``
pytree (``None`` for a plain policy): the expert population (through its ATACOM wrapper; ``aux``
= which expert, :func:`population_policy`) or, until one exists, the scripted striker of
``mjxcoach.sim.scripted`` with a per-episode aim. Every repel records its family (the path's
first side rim before the goal, ``mjxcoach.sim.env``). Each
episode runs until its first ``done`` (goal, puck past the learner or stalled, second touch, time
limit); after that its state is frozen, so one loop serves every episode, and it stops once
every episode of the batch is done (``sim.env.scan_until``).
"""

from __future__ import annotations

import json
import logging
import os
import pathlib
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from brax.envs.base import Env

from mjxcoach import artifacts
from mjxcoach.rl import population as population_lib
from mjxcoach.sim import serves as serves_lib
from mjxcoach.sim.env import aim_index, family_of_bank, scan_until, where_tree, with_aim

if TYPE_CHECKING:  # for annotations only
    from mjxcoach.rl.networks import ActorCritic
    from mjxcoach.rl.population import Member

log = logging.getLogger(__name__)


class Repels(NamedTuple):
    """One row per served puck of a collection (positions in m, velocities in m/s, table
    frame)."""

    s0: jax.Array  # (N, 4) serve: puck (x, y, vx, vy) as served
    s_h: jax.Array  # (N, 4) hitting state: puck right after the learner-side hit (0 if none)
    success: jax.Array  # (N,) bool: repelled into the goal (by any path)
    hit: jax.Array  # (N,) bool
    time: jax.Array  # (N,) s at the end of the episode
    family: jax.Array  # (N,) int32 family of the goal's path (sim.env.FAMILIES); -1: no goal
    expert: jax.Array  # (N,) int32 which expert of the population played it (-1: scripted)


def make_collect(env: Env, policy: Callable[..., jax.Array],
                 n_steps: int | None = None) -> Callable[..., Repels]:
    """``collect(serves (N, 2), key, aux=None, aims=None) -> Repels``, jitted and vmapped over
    serves (and over ``aux``'s and ``aims``' leading axes; ``aims`` sets each episode's
    ``info["aim"]``, ``mjxcoach.sim.env.with_aim``)."""
    n_steps = n_steps or int(np.ceil(env.config.physics.max_time_s / env.dt)) + 1

    def one(serve, key, aux, aim):
        state = env.reset_with_serve(key, serve)
        if aim is not None:
            state = with_aim(state, aim)

        def body(carry, _):
            state, done = carry
            nxt = env.step(state, policy(state, aux))
            state = where_tree(done, state, nxt)
            return (state, done | (nxt.done > 0)), None

        (state, _), _ = scan_until(body, (state, jnp.zeros((), bool)), n_steps,
                                   lambda carry: carry[1], outputs=False)
        info = state.info
        goal = info["goal"].astype(bool)
        return Repels(info["serve"], info["hitting_state"], goal, info["hit"].astype(bool),
                      info["time"], jnp.where(goal, family_of_bank(info["bank"]), -1),
                      jnp.asarray(-1, jnp.int32))

    def collect(serves, key, aux=None, aims=None):
        keys = jax.random.split(key, serves.shape[0])
        axes = (0, 0, None if aux is None else 0, None if aims is None else 0)
        return jax.vmap(one, in_axes=axes)(serves, keys, aux, aims)

    return jax.jit(collect)


def population_policy(network, experts):
    """``policy(state, member)`` of a stacked population (``rl.population.stack_experts``):
    episode by episode, the expert ``member`` acts."""
    from mjxcoach.rl import networks, ppo

    def policy(state, member):
        return networks.expert_policy(network, ppo.select(experts, member))(state.obs)

    return policy


def collect_population(env: Env, network: ActorCritic, members: Sequence[Member],
                       serves: jax.Array, key: jax.Array) -> Repels:
    """Every serve played by every member (``rl.population.Member``s, each under its own aim)
    in one batched call -> Repels of ``len(members) * len(serves)`` episodes, member-major."""
    from mjxcoach.rl import population

    m, n = len(members), serves.shape[0]
    experts = population.stack_experts([x.expert for x in members])
    aims = jnp.repeat(jnp.asarray([aim_index(x.family) for x in members], jnp.int32), n)
    member = jnp.repeat(jnp.arange(m, dtype=jnp.int32), n)
    repels = make_collect(env, population_policy(network, experts))(
        jnp.tile(serves, (m, 1)), key, member, aims)
    return repels._replace(expert=member)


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


def make_serves(config: ml_collections.ConfigDict, key: jax.Array) -> jax.Array:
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


# ---------------------------------------------- the experts to roll out (mjxcoach.artifacts)


def _weakest_success(run_dir: pathlib.Path) -> float | None:
    path = run_dir / "eval.json"
    return json.loads(path.read_text())["success_rate"] if path.exists() else None


def find_experts(config, run_expert: os.PathLike | None = None):
    """``(origin, members)`` of the experts to roll out, in ``mjxcoach.artifacts``' order: an
    ``artifacts.Origin`` and the members (``rl.population.Member``), or ``(Origin("none",
    ...), None)`` where there is none.

    ``run_expert``: the expert stage's directory of the same run, if any.
    """
    candidates = []
    passed_over = None
    named = config.skills.expert_checkpoint
    if named:
        if population_lib.expert_folder(named) is None:
            raise artifacts.ArtifactError(
                f"skills.expert_checkpoint={named!r}: no expert there (expected an experts/ "
                "folder with population.json, or one expert's folder with sizes.json, "
                "config.json and params/, as `train.py expert` writes)")
        candidates.append(("named", pathlib.Path(named)))
    if run_expert is not None:
        score = _weakest_success(pathlib.Path(run_expert))
        least = config.skills.min_expert_success
        if score is not None and score < least:
            passed_over = (artifacts.shown(run_expert), "skills.min_expert_success", least, score)
            log.warning("[skills] this run's experts repel %.0f%% of held-out serves (the "
                        "weakest; < skills.min_expert_success=%.0f%%): using the shipped "
                        "population, or the scripted striker where none ships, instead",
                        100 * score, 100 * least)
        else:
            candidates.append(("run", pathlib.Path(run_expert)))
    candidates.append(("shipped", artifacts.shipped(artifacts.EXPERTS_DIR)))
    for kind, path in candidates:
        folder = population_lib.expert_folder(path)
        if folder is not None:
            members = population_lib.load_experts(folder, config)
            families = tuple(m.family for m in members)
            origin = artifacts.Origin(kind, folder, artifacts.shown(folder), families,
                                      passed_over)
            return origin, members
    return artifacts.Origin("none", passed_over=passed_over), None
