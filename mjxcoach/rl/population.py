"""The expert population: one ATACOM + PPO expert per shot family, trained in one program.

The paper collects repels "for each policy trained using ATACOM"; a library with bank shots
needs experts that bank. ``rl.population.aims`` names the shot families (``sim.reward.aim``'s
values); each gets ``rl.ppo.num_seeds`` seeds, and all members train side by side in one
vmapped program (``mjxcoach.rl.ppo.fit`` with ``aims``), each rewarded for goals of its own
family only, with the same reward terms aimed at its own path (``mjxcoach.sim.env``). Members
train on rounds spawned as ``rl.population.spawn`` says (the paper's Fig. 5: anywhere on the
opposite half) and are evaluated together, vmapped over experts, on the paper's held-out
serves. Per family the seed with the best training success over its last 5 metrics lines is
kept. On MuJoCo Warp (``sim.physics.impl=warp``), whose calls take one batch axis, the members
run one after another instead (``mjxcoach.rl.ppo.map_members``).

On disk (``experts/`` of a run, ``mjxcoach/checkpoints/experts/`` shipped)::

    experts/population.json      {"experts": [{"family", "member", "seed", "eval",
                                  "eval_details"}, ...], "training": {...}}
    experts/<family>/            one expert as ``networks.save_expert`` writes it; its
                                 config.json has sim.reward.aim = <family>
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import NamedTuple

import jax
import numpy as np

from mjxcoach import artifacts
from mjxcoach import config as config_lib
from mjxcoach.io.rundir import append_jsonl, atomic_write_text, json_text, read_jsonl
from mjxcoach.rl import atacom, evaluate, networks, ppo
from mjxcoach.sim.env import aim_index

INDEX = "population.json"
CURVE = "heldout.jsonl"  # the held-out success curve during training (rl.eval.every_chunks)
SUCCESS_BAR = 0.95  # the population's quality bar: every expert >= 95 % of the held-out serves


class Member(NamedTuple):
    family: str  # sim.reward.aim value
    expert: networks.Expert
    config: object  # the whole config it was trained with (sim.reward.aim = family)
    network: networks.ActorCritic


def training_config(config):
    """The whole config the population trains in: ``sim.serve.spawn = rl.population.spawn``."""
    c = config.copy_and_resolve_references()
    with c.unlocked():
        c.sim.serve.spawn = config.rl.population.spawn
    return c


def member_config(config, family: str):
    """The config saved with the expert of ``family`` (its env rewards that family)."""
    c = training_config(config)
    with c.unlocked():
        c.sim.reward.aim = family
    return c


def member_aims(rl_config) -> list[int]:
    """``info["aim"]`` of every member, family-major: ``num_seeds`` seeds per family."""
    seeds = int(rl_config.ppo.num_seeds)
    return [aim_index(a) for a in rl_config.population.aims for _ in range(seeds)]


def best_members(records: list[dict], rl_config) -> list[int]:
    """Per family of ``rl.population.aims``, the member index (the ``seed`` field of the
    records) with the best mean training success over its last 5 metrics lines."""
    seeds = int(rl_config.ppo.num_seeds)
    chosen = []
    for f in range(len(rl_config.population.aims)):
        members = range(f * seeds, (f + 1) * seeds)
        score = []
        for m in members:
            rs = [r["success_rate"] for r in records if r.get("seed", 0) == m][-5:]
            score.append(np.mean(rs) if rs else -1.0)
        chosen.append(members[int(np.argmax(score))])
    return chosen


def stack_experts(experts: list[networks.Expert]) -> networks.Expert:
    """Concrete experts stacked over a leading member axis, on the device. Stacked on the host
    (they are small): an eager ``jnp.stack`` compiles once per leaf shape."""
    return jax.device_put(jax.tree.map(lambda *xs: np.stack(xs), *jax.device_get(experts)))


def make_evaluate_population(config, env, network, first_trajectory: bool = False):
    """``evaluate(experts (stacked), aims (M,), serves, key) -> EvalResult (M, n, ...)``: the
    held-out evaluation of every expert in one vmapped, jitted call (``env`` = the expert env
    of ``rl.atacom.build_env``). ``first_trajectory``: ``(EvalResult, Trajectory (M, T,
    ...))``, each member's episode of the first serve (``evaluate.make_evaluate``)."""

    warp = config.sim.physics.impl == "warp"  # members in sequence (ppo.map_members)

    def evaluate_all(experts, aims, serves, key):
        def one(expert, aim):
            policy = networks.expert_policy(network, expert)
            return evaluate.make_evaluate(config, env, policy,
                                          first_trajectory=first_trajectory)(serves, key, aim)

        return ppo.map_members(one, warp)(experts, aims)

    return jax.jit(evaluate_all)


def make_heldout_curve(config, evaluate_all, families, num_chunks: int, env_steps_per_chunk: int,
                       path: os.PathLike):
    """``on_chunk(chunks_done, state)`` for :func:`mjxcoach.rl.ppo.fit`: after every
    ``rl.eval.every_chunks`` chunks and after the last, every member of the training population
    (``state`` stacked family-major, ``member_aims``) on validation serves (as many as the final
    evaluation's, drawn with ``rl.eval.curve_seed``: a budget read off the curve is not chosen on
    the serves that report the final success), one line per member appended to ``path``
    (jsonl: chunk, env_steps per member, member, family, seed, success_rate, max_violation,
    goal_rate, n_serves). ``evaluate_all``: :func:`make_evaluate_population`'s function with
    ``first_trajectory`` (the final evaluation's: ``(EvalResult, Trajectory)``, the trajectory
    not used here), called once per seed with one member per family (the final evaluation's
    shapes, so its compiled program serves both). A chunk already on the curve (a resumed run's)
    is not evaluated again. Returns whether to stop training there (:func:`should_stop`, with
    ``rl.eval.stop_after``: its last points all hold the bar)."""
    every = int(config.rl.eval.every_chunks)
    stop_after = int(config.rl.eval.stop_after)
    seeds = int(config.rl.ppo.num_seeds)
    aims = jax.numpy.asarray([aim_index(f) for f in families], jax.numpy.int32)
    serves = evaluate.held_out_serves(config, seed=config.rl.eval.curve_seed)
    key = jax.random.PRNGKey(config.rl.eval.curve_seed + 1)
    tolerance = float(config.rl.constraints.tolerance)

    def on_chunk(done: int, state) -> bool:
        rows = [r for r in read_curve(path) if r["chunk"] <= done]
        evaluated = every > 0 and (done % every == 0 or done == num_chunks)
        if evaluated and not any(r["chunk"] == done for r in rows):
            rows += _evaluate(done, state)
        return should_stop(rows, tolerance, stop_after)

    def _evaluate(done: int, state) -> list[dict]:
        experts = jax.device_get(ppo.expert_of(state))  # host copies: indexing compiles nothing
        lines = []
        for s in range(seeds):
            index = np.arange(len(families)) * seeds + s  # seed s of every family
            group = jax.tree.map(lambda x, i=index: x[i], experts)
            result, _ = evaluate_all(group, aims, serves, key)  # the trajectory unused
            result = jax.device_get(result)
            for j, family in enumerate(families):
                main, details = evaluate.summary(ppo.select(result, j), tolerance)
                lines.append({"chunk": done, "env_steps": done * env_steps_per_chunk,
                              "member": int(index[j]), "family": family, "seed": s,
                              "success_rate": main["success_rate"],
                              "max_violation": main["max_violation"],
                              "goal_rate": details["goal_rate"], "n_serves": main["n_serves"]})
        for line in lines:
            append_jsonl(path, line)
        return lines

    return on_chunk


def read_curve(path: os.PathLike) -> list[dict]:
    """The held-out curve's lines (:func:`make_heldout_curve`), the last per (chunk, member):
    a chunk evaluated again after a resume counts once; [] without the file."""
    path = pathlib.Path(path)
    if not path.exists():
        return []
    rows = {(r["chunk"], r["member"]): r for r in read_jsonl(path)}
    return [rows[k] for k in sorted(rows)]


def _holding(rows: list[dict], tolerance: float) -> dict[int, bool]:
    """env steps -> whether every family has, at that evaluated point, a member at >=
    :data:`SUCCESS_BAR` success with no violation (max violation <= ``tolerance``)."""
    ok_at: dict = {}
    for r in rows:
        good = (r["success_rate"] >= SUCCESS_BAR and r["max_violation"] is not None
                and r["max_violation"] <= tolerance)
        ok_at.setdefault(r["env_steps"], {}).setdefault(r["family"], False)
        ok_at[r["env_steps"]][r["family"]] |= good
    return {steps: all(families.values()) for steps, families in ok_at.items()}


def sufficient_budget(rows: list[dict], tolerance: float) -> int | None:
    """The fewest env steps per member from which on every evaluated point has, for every
    family, a member at >= :data:`SUCCESS_BAR` held-out success with no violation (max
    violation <= ``tolerance``); None if the last point does not."""
    held, budget = _holding(rows, tolerance), None
    for steps in sorted(held, reverse=True):  # back from the end while every family holds
        if not held[steps]:
            break
        budget = steps
    return budget


def should_stop(rows: list[dict], tolerance: float, stop_after: int) -> bool:
    """Whether the last ``stop_after`` evaluated points of the curve ``rows`` all hold (every
    family a member at the bar, no violation): ``rl.eval.stop_after``'s rule; False for 0."""
    held = _holding(rows, tolerance)
    last = [held[steps] for steps in sorted(held)][-stop_after:] if stop_after > 0 else []
    return stop_after > 0 and len(last) == stop_after and all(last)


def save(directory: os.PathLike, members: list[Member], evals: list[tuple[dict, dict]],
         chosen: list[int], training: dict, num_seeds: int = 1) -> pathlib.Path:
    """Write ``directory/<family>/`` for every member and ``directory/population.json``;
    ``chosen`` is each kept expert's member index (``seed`` in the metrics records)."""
    directory = pathlib.Path(directory)
    rows = []
    for m, (main, details), member in zip(members, evals, chosen):
        out = networks.save_expert(directory / m.family, m.expert, m.config)
        atomic_write_text(out / "eval.json", json_text(main, indent=2))
        rows.append({"family": m.family, "member": int(member),
                     "seed": int(member) % int(num_seeds), "eval": main,
                     "eval_details": details})
    atomic_write_text(directory / INDEX, json_text({"experts": rows, "training": training},
                                                    indent=2))
    return directory


def is_population(folder: os.PathLike) -> bool:
    return (pathlib.Path(folder) / INDEX).exists()


def read_index(directory: os.PathLike) -> dict:
    """The population.json dict of a folder written by :func:`save` (no parameters loaded)."""
    directory = pathlib.Path(directory)
    if not is_population(directory):
        raise networks.ExpertError(
            f"no expert population at {directory} (expected {INDEX} and one folder per family, "
            "as `python train.py expert` writes in experts/)")
    return json.loads((directory / INDEX).read_text())


def load(directory: os.PathLike) -> tuple[list[Member], dict]:
    """-> (members, the population.json dict) of a folder written by :func:`save`."""
    directory = pathlib.Path(directory)
    index = read_index(directory)
    members = []
    for row in index["experts"]:
        expert, trained, network = networks.load_expert(directory / row["family"])
        members.append(Member(row["family"], expert, trained, network))
    return members, index


def trained_config(members: list[Member], run_config=None):
    """The config the population was trained with (any member's, with sim.reward.aim "any").
    With ``run_config``, its physics implementation (``sim.physics.impl``, ``warp_worlds``)
    applies: how the table is stepped is the run's choice, not the experts'."""
    c = config_lib.from_json(members[0].config.to_json())
    with c.unlocked():
        c.sim.reward.aim = "any"
        if run_config is not None:
            c.sim.physics.impl = run_config.sim.physics.impl
            c.sim.physics.warp_worlds = run_config.sim.physics.warp_worlds
    return c


# ------------------------------------------------- saved populations (mjxcoach.artifacts)


def expert_folder(path: os.PathLike) -> pathlib.Path | None:
    """The population (or single expert) folder at ``path``: itself, or the ``experts/`` of a
    run directory; None where there is none (a run that loaded the shipped population)."""
    path = pathlib.Path(path)
    for folder in (path / artifacts.EXPERTS_DIR, path):
        if is_population(folder) or (folder / "sizes.json").exists():
            return folder
    return None


def load_members(folder: pathlib.Path):
    """(members, the config they were trained with, its env) of the population, or the one
    expert, saved in ``folder`` (one config and env for all members)."""
    if is_population(folder):
        members, _ = load(folder)
    else:
        expert, trained, network = networks.load_expert(folder)
        members = [Member(trained.sim.reward.aim, expert, trained, network)]
    trained = trained_config(members)
    return members, trained, atacom.build_env(trained)


def load_experts(folder: os.PathLike, config) -> list:
    """The members (``rl.population.Member``) of a saved population, or of one saved expert
    (its family: the ``sim.reward.aim`` it was trained with), checked to fit ``config``'s
    table (``artifacts.MUST_MATCH``) and their own env's observation and action sizes."""
    folder = pathlib.Path(folder)
    members, _, env = load_members(folder)
    for m in members:
        key, ours, theirs = artifacts.table_mismatch(config.sim, m.config.sim)
        if key is not None:
            raise artifacts.ArtifactError(
                f"the expert at {folder} ({m.family}) was trained with sim.{key}={theirs!r} but "
                f"this run has sim.{key}={ours!r}: train experts for this table (python "
                f"train.py expert --set sim.{key}=...) or run with --set sim.{key}={theirs!r}")
        networks.check_fits(m.expert, env, folder)
    return members


def load_shipped_population(config, folder: os.PathLike | None = None):
    """-> (members, config to evaluate in): the shipped population (or the one in ``folder``),
    each expert checked against the env it was trained in.

    The config is the one the population was trained with (its env), with this run's
    ``rl.eval``.
    """
    shipped = artifacts.shipped(artifacts.EXPERTS_DIR)
    folder = pathlib.Path(folder if folder is not None else shipped)
    if not is_population(folder):
        raise artifacts.ArtifactError(
            f"no shipped expert population at {folder}; train one with `python train.py "
            "expert --preset paper` and copy its run's experts/ folder there")
    members, trained, env = load_members(folder)
    for m in members:
        networks.check_fits(m.expert, env, folder / m.family)
    with trained.unlocked():
        trained.rl.eval = config.rl.eval
    return members, trained
