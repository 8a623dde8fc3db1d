"""`python train.py expert`: train the ATACOM + PPO expert (or load the shipped one), evaluate it.

Writes into the run directory: ``metrics.jsonl`` (one line per PPO update), ``checkpoints/``
(orbax, one per chunk, for ``--resume``), ``expert/`` (the policy: ``params/`` = orbax pytree of
params + observation normaliser, ``config.json`` = the config it was trained with,
``sizes.json``, plus copies of ``eval.json`` and ``metrics.jsonl``; copy this folder to
``checkpoints/expert/`` to ship it), ``eval.json`` / ``eval_details.json`` and figures
(learning curve, hitting states, constraint margins, rollout GIF).
With ``--from-checkpoint`` it loads ``checkpoints/expert/`` instead of training. So does the
quick preset on a machine without a GPU when the checkpoint ships (``rl.shipped = "auto"``, the
default; one line says so): the quick PPO budget gives no usable expert on a CPU.
``rl.shipped = "never"`` trains anyway, ``"always"`` is ``--from-checkpoint``.
"""

from __future__ import annotations

import json
import pathlib
import shutil

import jax
import numpy as np

from mjxcoach import config as config_lib
from mjxcoach.io.figures import save_figure
from mjxcoach.io.rundir import read_jsonl
from mjxcoach.rl import atacom, evaluate, networks, ppo
from mjxcoach.rl import config as rl_config_lib

SHIPPED = pathlib.Path(__file__).resolve().parents[2] / "checkpoints" / "expert"


def build_env(config):
    """The expert's env (no auto-reset): AirHockeyEnv under ATACOM, or only monitored."""
    from mjxcoach.sim import AirHockeyEnv

    base = AirHockeyEnv(config.sim)
    if config.rl.atacom.enabled:
        return atacom.AtacomEnv(base, config)
    return atacom.ConstraintMonitor(base, config)


def _dedupe(records: list[dict]) -> list[dict]:
    """Keep the last line per (seed, env_steps): a chunk logged before an interruption repeats."""
    out = {}
    for r in records:
        if "env_steps" in r:
            out[(r.get("seed", 0), r["env_steps"])] = r
    return sorted(out.values(), key=lambda r: (r.get("seed", 0), r["env_steps"]))


def _best_seed(records: list[dict], num_seeds: int) -> int:
    if num_seeds == 1:
        return 0
    score = []
    for s in range(num_seeds):
        rs = [r["success_rate"] for r in records if r.get("seed", 0) == s][-5:]
        score.append(np.mean(rs) if rs else -1.0)
    return int(np.argmax(score))


def train_expert(config, run, options):
    """Train with chunks/resume; -> (Expert, network, records)."""
    env = build_env(config)
    trainer = ppo.make_trainer(config, env)
    num_seeds = int(config.rl.ppo.num_seeds)
    print(f"[expert] {trainer.num_updates} PPO updates x {trainer.steps_per_update} env steps "
          f"({trainer.num_chunks} chunks), {num_seeds} seed(s), "
          f"ATACOM {'on' if config.rl.atacom.enabled else 'off'}")
    state, _ = ppo.fit(trainer, jax.random.PRNGKey(config.seed), run, num_seeds=num_seeds,
                       resume=options.resume, devices=options.devices)
    records = _dedupe(read_jsonl(run.metrics_path))
    seed = _best_seed(records, num_seeds)
    if num_seeds > 1:
        state = jax.tree.map(lambda x: x[seed], state)
    return ppo.expert_of(state), trainer.network, records, seed


def use_shipped(config, options, shipped: pathlib.Path = SHIPPED) -> bool:
    """Whether the stage loads ``shipped`` instead of training (see the module docstring)."""
    mode = config.rl.shipped
    if options.from_checkpoint or mode == "always":
        return True
    if mode == "never" or config.preset != "quick" or jax.default_backend() != "cpu":
        return False
    if not (shipped / "config.json").exists():
        return False
    print(f"[expert] quick preset on a CPU: using the shipped {shipped.name}/ checkpoint instead "
          "of training (train here with --set rl.shipped=never)")
    return True


def load_shipped(config, shipped: pathlib.Path = SHIPPED):
    """-> (Expert, network, config to evaluate in): the shipped expert, checked against the env.

    The config is the one the expert was trained with (its env), with this run's ``rl.eval``.
    """
    if not (shipped / "config.json").exists():
        raise networks.ExpertError(
            f"no shipped expert at {shipped}; train one with `python train.py expert "
            "--preset paper` and copy its run's expert/ folder there")
    expert, trained, network = networks.load_expert(shipped)
    networks.check_fits(expert, build_env(trained), shipped)
    trained = config_lib.from_json(trained.to_json())
    with trained.unlocked():
        trained.rl.eval = config.rl.eval
    return expert, network, trained


def run(config, run, options) -> str:
    shipped = use_shipped(config, options)
    if shipped:
        expert, network, config = load_shipped(config)  # evaluate in the expert's own env
        records = _dedupe(read_jsonl(SHIPPED / "metrics.jsonl"))
        seed, source = 0, "the shipped checkpoint `checkpoints/expert/`"
    else:
        expert, network, records, seed = train_expert(config, run, options)
        source = f"trained here ({rl_config_lib.schedule(config.rl)[0]} PPO updates)"

    env = build_env(config)
    policy = networks.expert_policy(network, expert)
    serves = evaluate.held_out_serves(config)
    result = jax.jit(evaluate.make_evaluate(config, env, policy))(
        serves, jax.random.PRNGKey(config.rl.eval.seed + 1))
    main, details = evaluate.summary(result, float(config.rl.constraints.tolerance))
    run.write_json("eval.json", main)
    run.write_json("eval_details.json", details)
    run.log(**{f"eval/{k}": v for k, v in main.items()})

    figs = {}
    if records:
        figs["learning_curve"] = save_figure(evaluate.plot_learning_curve(records),
                                             run.figures / "learning_curve.png")
    figs["hitting_states"] = save_figure(evaluate.plot_hitting_states(result, config.sim),
                                         run.figures / "hitting_states.png")
    rollout = jax.jit(evaluate.make_rollout(config, env, policy))
    traj = rollout(serves[0], jax.random.PRNGKey(0))
    figs["margins"] = save_figure(evaluate.plot_margins(traj, config.sim.physics.control_dt),
                                  run.figures / "constraint_margins.png")
    figs["rollout"] = evaluate.write_rollout_gif(run.figures / "rollout.gif", traj, config,
                                                 frames=int(config.rl.eval.gif_frames))

    if not shipped:
        out = networks.save_expert(run.path / "expert", expert, config)
        shutil.copy(run.path / "eval.json", out / "eval.json")
        (out / "metrics.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in records if r.get("seed", 0) == seed))

    last = records[-1] if records else {}
    ttg = main["mean_time_to_goal_s"]
    lines = [
        f"Expert policy: {source}; ATACOM {'on' if config.rl.atacom.enabled else 'off'}.",
        "",
        "| held-out serves | success rate | max violation | violation rate "
        f"(> {details['tolerance']}) | hit rate | mean time to goal |",
        "|---|---|---|---|---|---|",
        f"| {main['n_serves']} | {main['success_rate']:.1%} | {main['max_violation']:.4f} | "
        f"{details['violation_rate']:.1%} | {details['hit_rate']:.1%} | "
        f"{'n/a' if ttg is None else f'{ttg:.2f} s'} |",
        "",
    ]
    if last:
        lines += [f"Training: {int(last['env_steps'])} env steps, last update: return "
                  f"{last['episode_return']:.2f}, success {last['success_rate']:.1%}, "
                  f"{last['steps_per_s']:.0f} env steps/s.", ""]
    lines += [f"![{k}](figures/{pathlib.Path(p).name})" for k, p in figs.items()]
    if not shipped:
        lines += ["", "The policy is in [expert/](expert/) (copy it to `checkpoints/expert/` "
                  "to ship it)."]
    return "\n".join(lines)
