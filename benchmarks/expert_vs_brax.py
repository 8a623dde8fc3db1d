"""Expert training, side by side at the same env and step budget:

* ``ours``: mjxcoach PPO (``mjxcoach.rl.ppo``) on the ATACOM-wrapped ``AirHockeyEnv``;
* ``brax``: ``brax.training.agents.ppo.train.train`` on the plain ``AirHockeyEnv`` (no ATACOM;
  actions are the normalised joint velocities), with matched sizes (envs, unroll, minibatches,
  epochs, learning rate, discount, network sizes);
* ``raw_env`` / ``raw_atacom_env``: env steps/s of the vmapped env alone (random actions, the
  same batch), the reference for the training-loop throughput.

Both policies are then evaluated deterministically on the same held-out serves (success rate,
max constraint violation, share of serves with a violation above ``rl.constraints.tolerance``).
Steps/s exclude compilation (ours: chunks after the first; brax: the fastest interval between
its progress calls after the first, which includes one of its small evals).

    python benchmarks/expert_vs_brax.py                       # small CPU defaults
    python benchmarks/expert_vs_brax.py --num-envs 4096 --steps 40_000_000 --json   # GPU
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import tempfile
import time

import jax
from suite import write_rows  # beside this script

from mjxcoach import config as config_lib
from mjxcoach.io.rundir import open_run_dir
from mjxcoach.rl import atacom, evaluate, networks, ppo
from mjxcoach.sim import AirHockeyEnv


def _config(args):
    p = config_lib.get_config(args.preset).rl.ppo
    steps_per_update = args.num_envs * args.rollout_length
    overrides = {
        "rl.ppo.num_envs": args.num_envs, "rl.ppo.rollout_length": args.rollout_length,
        "rl.ppo.num_minibatches": args.minibatches, "rl.ppo.num_epochs": args.epochs,
        "rl.ppo.total_env_steps": max(args.steps, steps_per_update),
        "rl.ppo.updates_per_chunk": args.updates_per_chunk or max(1, min(
            p.updates_per_chunk, args.steps // steps_per_update // 4)),
        "rl.eval.num_serves": args.eval_serves,
    }
    overrides.update(dict(config_lib.parse_override(s) for s in args.overrides))
    return config_lib.get_config(args.preset, overrides)


def raw_throughput(env, num_envs: int, steps: int = 100) -> float:
    """Env steps/s of ``steps`` vmapped steps with random actions (compile excluded).

    The final state is an output, as in ``sim_throughput.py``: were only the rewards returned,
    XLA would drop the work they do not depend on (observations, metrics, fields of the physics
    state nothing reads within a step), work a trainer cannot skip.
    """

    @jax.jit
    def run(key):
        state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

        def body(carry, k):
            s = jax.vmap(env.step)(carry, jax.random.uniform(
                k, (num_envs, env.action_size), minval=-1, maxval=1))
            return s, s.reward

        return jax.lax.scan(body, state, jax.random.split(key, steps))  # (state, rewards)

    jax.block_until_ready(run(jax.random.PRNGKey(0)))
    best = float("inf")
    for i in range(3):  # best of 3: the CPU machine is shared
        t0 = time.perf_counter()
        jax.block_until_ready(run(jax.random.PRNGKey(i + 1)))
        best = min(best, time.perf_counter() - t0)
    return num_envs * steps / best


def _eval(config, env, policy):
    serves = evaluate.held_out_serves(config)
    result = jax.jit(evaluate.make_evaluate(config, env, policy))(
        serves, jax.random.PRNGKey(config.rl.eval.seed + 1))
    main, details = evaluate.summary(result, float(config.rl.constraints.tolerance))
    return {**main, "violation_rate": details["violation_rate"], "hit_rate": details["hit_rate"]}


def run_ours(config):
    env = atacom.AtacomEnv(AirHockeyEnv(config.sim), config)
    trainer = ppo.make_trainer(config.rl, env)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        state, records = ppo.fit(trainer, jax.random.PRNGKey(config.seed),
                                 open_run_dir(os.path.join(tmp, "run"), config), progress=False)
        wall = time.perf_counter() - t0
    per_chunk = [r for r in records if r["chunk"] > 0]
    sps = (len(per_chunk) * trainer.steps_per_update / sum(r["wall_s"] for r in per_chunk)
           if per_chunk else float("nan"))
    policy = networks.expert_policy(trainer.network, ppo.expert_of(state))
    return {"method": "ours_atacom", "env_steps": trainer.num_updates * trainer.steps_per_update,
            "train_wall_s": wall, "steps_per_s": sps,
            "train_max_violation": max(r["max_violation"] for r in records),
            **_eval(config, env, policy)}


def run_brax(config):
    from mjxcoach.rl import brax_ppo

    env = atacom.ConstraintMonitor(AirHockeyEnv(config.sim), config)
    calls = []

    def progress(step, metrics):
        calls.append((time.perf_counter(), int(step)))

    t0 = time.perf_counter()
    make_policy, params, _ = brax_ppo.train(env, config, num_evals=5, num_eval_envs=16,
                                            progress_fn=progress)
    wall = time.perf_counter() - t0
    # the fastest interval between progress calls after the first one (which compiles)
    sps = max((b[1] - a[1]) / (b[0] - a[0]) for a, b in zip(calls[1:], calls[2:]))
    s2 = calls[-1][1]
    inference = make_policy(params, deterministic=True)
    policy = lambda obs: inference(obs, jax.random.PRNGKey(0))[0]
    return {"method": "brax_no_atacom", "env_steps": s2, "train_wall_s": wall,
            "steps_per_s": sps, "train_max_violation": None,
            **_eval(config, env, policy)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--rollout-length", type=int, default=32)
    ap.add_argument("--minibatches", type=int, default=4)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--steps", type=int, default=32 * 32 * 40, help="env step budget per method")
    ap.add_argument("--updates-per-chunk", type=int, default=0,
                    help="0: about a quarter of the run")
    ap.add_argument("--eval-serves", type=int, default=64)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--skip", action="append", default=[], choices=["ours", "brax", "raw"])
    ap.add_argument("--json", action="store_true", help="print JSON lines")
    ap.add_argument("--out", default=None, help="also write all rows as JSON to this file")
    args = ap.parse_args(argv)
    config = _config(args)
    device = f"{jax.default_backend()}: {jax.devices()[0].device_kind}"
    stamp = datetime.date.today().isoformat()
    rows = []

    def emit(row):  # each row as soon as it exists: a run cut short keeps what it finished
        row.update(benchmark="expert_vs_brax", num_envs=args.num_envs, device=device, date=stamp)
        rows.append(row)
        if args.json:
            print(json.dumps(row), flush=True)
        if args.out:
            write_rows(args.out, {"benchmark": "expert_vs_brax", "rows": rows})

    if "raw" not in args.skip:
        base = AirHockeyEnv(config.sim)
        emit({"method": "raw_env", "steps_per_s": raw_throughput(base, args.num_envs)})
        emit({"method": "raw_atacom_env", "steps_per_s": raw_throughput(
            atacom.AtacomEnv(base, config), args.num_envs)})
    if "ours" not in args.skip:
        emit(run_ours(config))
    if "brax" not in args.skip:
        emit(run_brax(config))
    if args.json:
        return 0
    cols = ("method", "env_steps", "steps_per_s", "train_wall_s", "success_rate",
            "max_violation", "violation_rate", "hit_rate", "mean_time_to_goal_s")
    print(f"expert_vs_brax on {device}, {args.num_envs} envs, {stamp}")
    print(" | ".join(f"{c:>14}" for c in cols))
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            cells.append(f"{v:>14.4g}" if isinstance(v, float) else f"{str(v):>14}")
        print(" | ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
