"""Scaling over the devices of one host: the same batched work on 1, 2, 4 (8) devices.

Weak scaling: the per-device batch is fixed, the total grows with the device count, and
efficiency(n) = throughput(n) / (n * throughput(1)) (target on GPUs: >= 85 % from 1 to 4 for the
sim and the study). Each workload shards its batched axis with ``mjxcoach.sharding``:

* sim   - env steps/s of the jitted, vmapped ``AirHockeyEnv`` (envs sharded);
* study - participant-rounds/s of whole studies (replications sharded, analytic rounds);
* ppo   - training env steps/s of ``mjxcoach.rl.ppo.fit`` (envs sharded, gradients all-reduced).

    python benchmarks/scaling.py --json --out scaling.json     # GPU host
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/scaling.py \\
        --sim-batch 16 --study-replications 2 --ppo-envs 8 --devices 1,2           # CPU check
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import pathlib
import sys
import time

import jax
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from suite import write_rows  # noqa: E402

from mjxcoach import sharding  # noqa: E402
from mjxcoach.config import get_config  # noqa: E402


def _best_time(fn, arg, repeats: int) -> float:
    jax.block_until_ready(fn(arg))  # compile
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        times.append(time.perf_counter() - t0)
    return min(times)


def sim_rate(config, n: int, per_device: int, steps: int, repeats: int) -> float:
    from sim_throughput import batch_states

    from mjxcoach.sim import AirHockeyEnv

    env = AirHockeyEnv(config.sim)
    mesh = sharding.make_mesh(n)
    batch = per_device * n
    one = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = sharding.shard_batch(batch_states(env, one, batch), mesh)
    actions = sharding.shard_batch(jax.random.uniform(
        jax.random.PRNGKey(1), (batch, env.action_size), minval=-1.0, maxval=1.0), mesh)
    step = jax.vmap(env.step)

    @jax.jit
    def rollout(s):
        return jax.lax.scan(lambda s, _: (step(s, actions), ()), s, (), length=steps)[0]

    return batch * steps / _best_time(rollout, state, repeats)


def study_rate(config, n: int, per_device: int, repeats: int) -> float:
    from mjxcoach.skills.library import synthetic_library
    from mjxcoach.teach import study

    library = synthetic_library(config.sim)
    protocol = study.protocol_from_config(config.teach)
    simulate = jax.jit(jax.vmap(study.make_study(config, library, protocol)))
    reps = per_device * n
    keys = sharding.shard_batch(jax.random.split(jax.random.PRNGKey(0), reps),
                                sharding.make_mesh(n))
    rounds = reps * protocol.num_participants * protocol.num_rounds
    return rounds / _best_time(simulate, keys, repeats)


def ppo_rate(config, n: int, per_device: int, chunks: int) -> float:
    from mjxcoach.rl import ppo
    from mjxcoach.rl.atacom import build_env

    envs = per_device * n
    rl = config.rl.ppo
    overrides = {"rl.ppo.num_envs": envs,
                 "rl.ppo.total_env_steps": envs * rl.rollout_length * rl.updates_per_chunk
                 * (chunks + 1)}
    config = get_config(config.preset, overrides)
    trainer = ppo.make_trainer(config.rl, build_env(config))
    _, records = ppo.fit(trainer, jax.random.PRNGKey(0), progress=False, devices=n)
    return float(np.median([r["steps_per_s"] for r in records[rl.updates_per_chunk:]]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", default=None, help="comma-separated counts (default 1,2,4,8 "
                    "up to the visible devices)")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--sim-batch", type=int, default=16384, help="envs per device")
    ap.add_argument("--sim-steps", type=int, default=50)
    ap.add_argument("--study-replications", type=int, default=100, help="per device")
    ap.add_argument("--ppo-envs", type=int, default=2048, help="per device")
    ap.add_argument("--ppo-chunks", type=int, default=2)
    ap.add_argument("--skip", action="append", default=[], choices=["sim", "study", "ppo"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    visible = len(jax.devices())
    counts = ([int(x) for x in args.devices.split(",")] if args.devices
              else [c for c in (1, 2, 4, 8) if c <= visible])
    config = get_config(args.preset)
    work = {
        "sim": functools.partial(sim_rate, config, per_device=args.sim_batch,
                                 steps=args.sim_steps, repeats=args.repeats),
        "study": functools.partial(study_rate, config, per_device=args.study_replications,
                                   repeats=args.repeats),
        "ppo": functools.partial(ppo_rate, config, per_device=args.ppo_envs,
                                 chunks=args.ppo_chunks),
    }
    unit = {"sim": "env steps/s", "study": "participant-rounds/s", "ppo": "train env steps/s"}
    rows = []
    for name, fn in work.items():
        if name in args.skip:
            continue
        base = None
        for n in counts:
            rate = fn(n)
            base = rate if base is None else base
            row = dict(benchmark="scaling", workload=name, devices=n, rate=rate, unit=unit[name],
                       efficiency=rate / (n * base), device=str(jax.devices()[0].device_kind),
                       date=datetime.date.today().isoformat())
            rows.append(row)
            print(json.dumps(row) if args.json else
                  f"{name:>6} {n:>2} devices: {rate:>14,.0f} {unit[name]}  "
                  f"efficiency {row['efficiency']:.0%}", flush=True)
    if args.out:
        write_rows(args.out, {"benchmark": "scaling", "rows": rows})


if __name__ == "__main__":
    main()
