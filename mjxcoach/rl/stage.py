"""`python train.py expert`: train the ATACOM + PPO expert population (or load the shipped one),
evaluate every expert on held-out serves.

One expert per shot family of ``rl.population.aims`` (x ``rl.ppo.num_seeds`` seeds, the best
kept), all trained in one vmapped program (``mjxcoach.rl.population``). Writes into the run
directory: ``metrics.jsonl`` (one line per PPO update and member, with ``seed`` = member and
``aim``), ``checkpoints/`` (orbax, one per chunk, for ``--resume``), ``experts/`` (the
population: ``population.json`` and one folder per family with ``params/``, ``config.json``,
``sizes.json``, ``eval.json``, ``metrics.jsonl``; copy it to ``mjxcoach/checkpoints/experts/`` to
ship it), ``eval.json`` (its public keys over the whole population: the lowest success rate, the
largest violation), ``eval_details.json`` (per expert) and figures (learning curves, hitting states
per expert, constraint margins, rollout GIF). With ``--from-checkpoint`` it loads
``mjxcoach/checkpoints/experts/`` instead of training. So does the quick preset on a machine without
a GPU when the checkpoint ships (``rl.shipped = "auto"``, the default; one line says so): the quick
PPO budget gives no usable expert on a CPU.
``rl.shipped = "never"`` trains anyway, ``"always"`` is ``--from-checkpoint``.
"""

from __future__ import annotations

import logging
import pathlib
import time

import jax
import numpy as np

from mjxcoach import artifacts
from mjxcoach.io import figures as figures_lib
from mjxcoach.io.figures import save_figure
from mjxcoach.io.rundir import atomic_write_text, json_text, read_jsonl
from mjxcoach.rl import atacom, evaluate, ppo, report
from mjxcoach.rl import population as population_lib
from mjxcoach.sim import env as env_lib
from mjxcoach.sim.env import FAMILIES, aim_index

log = logging.getLogger(__name__)

SHIPPED = artifacts.shipped(artifacts.EXPERTS_DIR)


def _dedupe(records: list[dict]) -> list[dict]:
    """Keep the last line per (seed, env_steps): a chunk logged before an interruption repeats."""
    out = {}
    for r in records:
        if "env_steps" in r:
            out[(r.get("seed", 0), r["env_steps"])] = r
    return sorted(out.values(), key=lambda r: (r.get("seed", 0), r["env_steps"]))


def train_population(config, run, options, trainer=None, evaluate_all=None):
    """Train every member in one program (chunks, resume); -> (members, records, chosen,
    training). ``evaluate_all`` (:func:`make_evaluator`'s, with ``trainer``): the held-out
    curve during training (``rl.eval.every_chunks``) runs it."""
    train_config = population_lib.training_config(config)
    if trainer is None:
        trainer = make_trainer(config)
    aims = population_lib.member_aims(config.rl)
    families = tuple(config.rl.population.aims)
    one = jax.eval_shape(trainer.env.reset, jax.random.PRNGKey(0))  # traced, not allocated
    devices = options.devices or jax.device_count()
    # on Warp the members step one after another: a call steps one member's envs
    env_lib.check_batch(one, int(config.rl.ppo.num_envs) * len(aims), "rl.ppo.num_envs",
                        train_config.sim, devices, -(-int(config.rl.ppo.num_envs) // devices))
    log.info("[expert] %d experts (%s x %d seed(s)), %d PPO updates x %d env steps each (%d "
             "chunks), rounds spawned '%s', ATACOM %s", len(aims), ", ".join(families),
             config.rl.ppo.num_seeds, trainer.num_updates, trainer.steps_per_update,
             trainer.num_chunks, config.rl.population.spawn,
             "on" if config.rl.atacom.enabled else "off")
    on_chunk = None
    if int(config.rl.eval.every_chunks) > 0:
        if evaluate_all is None:
            evaluate_all = make_evaluator(config, trainer.network)
        on_chunk = population_lib.make_heldout_curve(
            config, evaluate_all, families, trainer.num_chunks,
            trainer.updates_per_chunk * trainer.steps_per_update,
            run.path / population_lib.CURVE)
    t0 = time.perf_counter()
    state, _ = ppo.fit(trainer, jax.random.PRNGKey(config.seed), run, aims=aims,
                       resume=options.resume, devices=options.devices, on_chunk=on_chunk)
    wall = time.perf_counter() - t0
    records = _dedupe(read_jsonl(run.metrics_path))
    updates = (max(r["chunk"] for r in records if "chunk" in r) + 1) * trainer.updates_per_chunk
    stopped = updates < trainer.num_updates  # rl.eval.stop_after: the curve held the bar
    if stopped:
        log.info("[expert] stopped after %d of %d PPO updates (%d env steps per member): the "
                 "last %d validation points held the bar for every family (rl.eval.stop_after)",
                 updates, trainer.num_updates, updates * trainer.steps_per_update,
                 int(config.rl.eval.stop_after))
    chosen = population_lib.best_members(records, config.rl)
    experts = jax.device_get(ppo.expert_of(state))  # host copies: indexing compiles nothing
    members = [population_lib.Member(
        family, jax.device_put(ppo.select(experts, i)),
        population_lib.member_config(config, family), trainer.network)
        for family, i in zip(families, chosen)]
    training = {"members": len(aims), "updates": updates,
                "env_steps_per_member": updates * trainer.steps_per_update,
                "budget_env_steps_per_member": trainer.num_updates * trainer.steps_per_update,
                "stopped_by_validation": stopped, "wall_s": round(wall, 1),
                "device": jax.devices()[0].device_kind, "resumed": bool(options.resume)}
    return members, records, chosen, training


def use_shipped(config, options, shipped: pathlib.Path = SHIPPED) -> bool:
    """Whether the stage loads ``shipped`` instead of training (see the module docstring)."""
    mode = config.rl.shipped
    if options.from_checkpoint or mode == "always":
        return True
    if mode == "never" or config.preset != "quick" or jax.default_backend() != "cpu":
        return False
    if not population_lib.is_population(shipped):
        return False
    ignored = ignored_training_overrides(config)
    log.info("[expert] quick preset on a CPU: using the shipped %s/ population instead of "
             "training (train here with --set rl.shipped=never)%s", shipped.name,
             f"; {', '.join(ignored)} (set here) do not apply to it" if ignored else "")
    return True


def ignored_training_overrides(config) -> list[str]:
    """The ``rl.*`` training values set away from the preset's (``rl.eval.*`` and
    ``rl.shipped`` aside): a shipped population was trained with its own, so they do not apply
    when it is loaded."""
    from mjxcoach import config as config_lib

    base = dict(config_lib.flat_items(config_lib.get_config(config.preset).rl, "rl."))
    return [key for key, value in config_lib.flat_items(config.rl, "rl.")
            if not key.startswith(("rl.eval.", "rl.shipped")) and base.get(key) != value]


def make_trainer(config) -> ppo.Trainer:
    """The population's PPO trainer, in its training config (``population.training_config``)."""
    train_config = population_lib.training_config(config)
    return ppo.make_trainer(train_config.rl, atacom.build_env(train_config))


def make_evaluator(config, network):
    """The held-out evaluation of a population's members in one jitted, vmapped call
    (``population.make_evaluate_population`` in ``config``'s expert env, with each member's
    episode of the first serve for the figures): one compiled program for the curve during
    training and the final evaluation."""
    return population_lib.make_evaluate_population(config, atacom.build_env(config), network,
                                                   first_trajectory=True)


def evaluate_members(config, members, evaluate_all=None):
    """Held-out evaluation of every member in one vmapped call -> (EvalResult (M, n), evals,
    Trajectory (M, T): each member's episode of the first held-out serve, for the figures);
    ``evaluate_all``: :func:`make_evaluator`'s function (default: made here)."""
    serves = evaluate.held_out_serves(config)
    if evaluate_all is None:
        evaluate_all = make_evaluator(config, members[0].network)
    experts = population_lib.stack_experts([m.expert for m in members])
    aims = jax.numpy.asarray([aim_index(m.family) for m in members], jax.numpy.int32)
    result, first = evaluate_all(experts, aims, serves,
                                 jax.random.PRNGKey(config.rl.eval.seed + 1))
    result = jax.device_get(result)  # read per member on the host (indexing compiles nothing)
    tolerance = float(config.rl.constraints.tolerance)
    evals = [evaluate.summary(ppo.select(result, i), tolerance)
             for i in range(len(members))]
    return result, evals, first


def run(config, run, options) -> str:
    shipped = use_shipped(config, options)
    if shipped:
        members, config = population_lib.load_shipped_population(config)  # in its own env
        records = _dedupe(read_jsonl(SHIPPED / "metrics.jsonl"))
        chosen = [row["member"] for row in population_lib.read_index(SHIPPED)["experts"]]
        training = updates = None
        evaluate_all = None
    else:
        trainer = make_trainer(config)
        evaluate_all = make_evaluator(config, trainer.network)
        members, records, chosen, training = train_population(config, run, options, trainer,
                                                              evaluate_all)
        updates = training["updates"]

    result, evals, first = evaluate_members(config, members, evaluate_all)
    violations = [e[0]["max_violation"] for e in evals]
    main = {"success_rate": min(e[0]["success_rate"] for e in evals),
            # null where any member's rollouts are not finite (evaluate.summary)
            "max_violation": None if None in violations else max(violations),
            "mean_time_to_goal_s": _mean([e[0]["mean_time_to_goal_s"] for e in evals]),
            "n_serves": evals[0][0]["n_serves"]}
    names = _member_names(config, records)

    run.write_json("eval.json", main)
    run.write_json("eval_details.json", {m.family: {**e[0], **e[1]}
                                         for m, e in zip(members, evals)})
    for m, (e, d) in zip(members, evals):
        run.log(**{f"eval/{m.family}/{k}": v for k, v in e.items()},
                **{f"eval/{m.family}/goal_rate": d["goal_rate"]})
    for i, m in enumerate(members):  # a diverged member stops the stage, its numbers written
        evaluate.check_finite(ppo.select(result, i), f"expert {m.family}")
    figs = _figures(config, run, members, result, first, records, names)
    curve = [] if shipped else population_lib.read_curve(run.path / population_lib.CURVE)
    if curve:
        figs["heldout_curve"] = save_figure(evaluate.plot_heldout_curve(curve),
                                            run.figures / "heldout_curve.png")
    if not shipped:
        _save_population(config, run, members, evals, chosen, training, records)

    return report.section(members, evals, records, names, figs, training, updates,
                          config.rl.atacom.enabled,
                          curve_line(curve, float(config.rl.constraints.tolerance)))


def curve_line(curve: list[dict], tolerance: float) -> str | None:
    """The report's sentence on the held-out curve during training (None without one)."""
    if not curve:
        return None
    last = max(r["env_steps"] for r in curve)
    points = len({r["env_steps"] for r in curve})
    budget = population_lib.sufficient_budget(curve, tolerance)
    bar = f"{population_lib.SUCCESS_BAR:.0%}"
    if budget is None:
        held = (f"at the last point ({last} env steps per member) some family has no member at "
                f">= {bar} validation success with no violation")
    else:
        held = (f"every family has a member at >= {bar} validation success with no violation "
                f"from {budget} env steps per member on ({budget / last:.0%} of the budget)")
    return (f"Held-out success during training on validation serves (`rl.eval.curve_seed`, not "
            f"the final evaluation's; {points} points, [heldout.jsonl](heldout.jsonl), figure "
            f"`heldout_curve`): {held}.")


def _figures(config, run, members, result, first, records, names) -> dict:
    """Learning curves, hitting states per expert, constraint margins and a rollout GIF per
    expert (``first``: its episode of the first held-out serve, recorded by the evaluation)
    -> figure name -> path. The GIFs render in a thread beside the other figures (written
    before this returns)."""
    trajectories = [ppo.select(jax.device_get(first), i) for i in range(len(members))]
    gifs = {}

    def write_gifs():
        for m, traj in zip(members, trajectories):
            gifs[f"rollout ({m.family})"] = evaluate.write_rollout_gif(
                run.figures / f"rollout_{m.family}.gif", traj, config.sim,
                frames=int(config.rl.eval.gif_frames))

    with figures_lib.beside(write_gifs):
        figs = {}
        if records:
            figs["learning_curve"] = save_figure(
                evaluate.plot_learning_curve(records, names),
                run.figures / "learning_curve.png")
        for i, m in enumerate(members):
            one = ppo.select(result, i)
            figs[f"hitting_states ({m.family})"] = save_figure(
                evaluate.plot_hitting_states(one, config.sim, title=m.family),
                run.figures / f"hitting_states_{m.family}.png")
        figs["margins"] = save_figure(
            evaluate.plot_margins(trajectories[0], config.sim.physics.control_dt),
            run.figures / "constraint_margins.png")
    return {**figs, **gifs}


def _save_population(config, run, members, evals, chosen, training, records) -> None:
    """The trained population in ``experts/`` (``population_lib.save``), with the metrics of
    each chosen member beside it and those of all members."""
    out = population_lib.save(run.path / "experts", members, evals, chosen, training,
                              int(config.rl.ppo.num_seeds))
    for m, i in zip(members, chosen):
        atomic_write_text(out / m.family / "metrics.jsonl",
                          "".join(json_text(r) + "\n" for r in records
                                  if r.get("seed", 0) == i))
    atomic_write_text(out / "metrics.jsonl", "".join(json_text(r) + "\n" for r in records))


def _mean(values):
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _member_names(config, records) -> dict:
    """Member index -> "family, seed s" (records without an ``aim`` keep their index)."""
    seeds = int(config.rl.ppo.num_seeds)
    names = {}
    for r in records:
        if "aim" in r:
            m = r.get("seed", 0)
            family = "any" if r["aim"] < 0 else FAMILIES[int(r["aim"])]
            names[m] = f"{family}, seed {m % seeds}"
    return names
