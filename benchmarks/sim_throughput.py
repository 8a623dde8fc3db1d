"""Throughput of the MJX air-hockey env (jit + vmap) against C MuJoCo on all CPU cores.

On a GPU (``python benchmarks/run.py --suite gpu --only sim_throughput`` runs the suite's sizes):

    python benchmarks/sim_throughput.py --batches 1024,4096,16384,65536,262144 --json \
        --out sim.json

Solver variants (the default is Newton, 1 iteration, 3 line-search steps; the MJX line search is
a fixed-length scan and more Newton iterations add a while loop per physics step):

    python benchmarks/sim_throughput.py --batches 65536,262144 --json \
        --set sim.physics.solver_iterations=4 --set sim.physics.ls_iterations=4

MJX's two implementations side by side (``sim.physics.impl``; ``warp`` needs warp-lang):

    python benchmarks/sim_throughput.py --impls jax,warp --batches 4096,65536,1048576 --json

CPU smoke run (small default batches):

    python benchmarks/sim_throughput.py

For each batch B it times ``steps`` env steps of a jitted ``lax.scan`` over the vmapped
``AirHockeyEnv.step`` (each env step = ``n_substeps`` MJX physics steps), after a warm-up call
that compiles it, with ``block_until_ready``; the median of ``--repeats`` runs is reported.
Actions are a fixed random command per env (the arm sweeps, the puck bounces and hits). The C
MuJoCo figure steps the same MJCF with ``mujoco.rollout`` on ``--threads`` threads (default: all
cores) from the same kind of initial states, also the median of repeats.

``--json`` prints one JSON object per line: device, impl, batch, env_steps_per_s,
physics_steps_per_s, cpu_mujoco_physics_steps_per_s, ratio_vs_cpu_mujoco, and the setup.
**Roofline.** Memory traffic bounds the GPU figure: the device's bandwidth (measured in the same
run: a jitted read-and-write of a 1 GiB array) divided by the bytes one physics step moves is
the most physics steps per second the memory could feed. The bytes are XLA's cost analysis of
one vmapped ``mjx.step`` for ``jax``; for ``warp``, whose kernels XLA does not see, the data it
steps, read and written once (a lower bound on what its kernels move). ``roofline_fraction`` is
the measured rate over that bound.

**Kernels.** ``--kernels`` traces one more timed run per batch (jax.profiler; kept under
``--profile DIR`` when given) and adds what the device did to the row: the kernels launched per
physics step, the fraction of the traced time some kernel ran (``device_busy_fraction``: low
means launch or host bound), the kernel time per physics step and the kernels that took the most
of it. Across batches these say where throughput goes (which kernels grow faster than the batch);
``benchmarks/report.py`` shows them as the run's table under Profiles in ``BENCHMARKS.md``,
with the kernel time per world-step (per physics step of one env), flat where the work scales.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import os
import pathlib
import platform
import statistics
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from suite import write_rows  # noqa: E402  (beside this script)

from mjxcoach.config import get_config  # noqa: E402
from mjxcoach.sim import AirHockeyEnv, mjcf, serves  # noqa: E402
from mjxcoach.sim.env import shared_warp_leaves  # noqa: E402


def _parse():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", default="64,256", help="comma-separated batch sizes")
    p.add_argument("--impls", default="jax",
                   help="comma-separated sim.physics.impl values (jax, warp); an impl whose "
                        "package is missing is left out, with a line that says so")
    p.add_argument("--steps", type=int, default=50, help="env steps per timed run")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=os.cpu_count(), help="C MuJoCo threads")
    p.add_argument("--cpu-batch", type=int, default=None,
                   help="C MuJoCo rollouts (default: 64 per thread)")
    p.add_argument("--cpu-steps", type=int, default=1000, help="physics steps per C rollout")
    p.add_argument("--preset", default="quick")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="config override, e.g. sim.hand.enabled=true")
    p.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    p.add_argument("--out", default=None, help="also write all rows to this JSON file")
    p.add_argument("--profile", default=None,
                   help="write a jax.profiler trace of one timed run per batch under this folder")
    p.add_argument("--kernels", action="store_true",
                   help="trace one timed run per batch and add its kernel summary to the row")
    return p.parse_args()


def _device() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', d.platform)}"


def batch_states(env: AirHockeyEnv, one, batch: int):
    """``batch`` copies of the reset state ``one`` with serve velocities from the distribution
    (a broadcast instead of a vmapped reset: no compilation per batch size)."""
    m = env.mj_model
    dofs = [int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)])
            for n in mjcf.PUCK_JOINTS[:2]]
    def copies(x, shared):  # Warp's buffers shared by every world get no batch axis (a copy:
        return jnp.copy(x) if shared else jnp.broadcast_to(x, (batch, *x.shape))  # donated)

    state = jax.tree.map(copies, one, shared_warp_leaves(one))
    serve = serves.sample_serves(jax.random.PRNGKey(2), batch, env.config)
    qvel = state.pipeline_state.qvel.at[:, jnp.array(dofs)].set(serve)
    return state.replace(pipeline_state=state.pipeline_state.replace(qvel=qvel))


def mjx_throughput(env: AirHockeyEnv, one, batch: int, steps: int, repeats: int,
                   profile_dir: str | None = None) -> dict:
    state0 = batch_states(env, one, batch)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (batch, env.action_size),
                                 minval=-1.0, maxval=1.0)
    step = jax.vmap(env.step)

    @functools.partial(jax.jit, donate_argnums=0)
    def rollout(state):
        def body(s, _):
            return step(s, actions), ()
        return jax.lax.scan(body, state, (), length=steps)[0]

    t0 = time.perf_counter()
    state = jax.block_until_ready(rollout(state0))  # compile + warm-up
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(rollout(state))
        times.append(time.perf_counter() - t0)
    kernels = None
    if profile_dir:
        with jax.profiler.trace(profile_dir):
            state = jax.block_until_ready(rollout(state))
        kernels = kernel_summary(profile_dir, steps * env.n_substeps)
    dt = statistics.median(times)
    ok = bool(np.isfinite(np.asarray(state.obs)).all())
    return {"env_steps_per_s": batch * steps / dt,
            "physics_steps_per_s": batch * steps * env.n_substeps / dt,
            "compile_s": compile_s, "finite": ok, "kernels": kernels}


def _union_ns(intervals) -> float:
    """Length of the union of (start, end) intervals."""
    total, reach = 0.0, -np.inf
    for start, end in sorted(intervals):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


def kernel_summary(trace_dir, physics_steps: int, top: int = 6) -> dict | None:
    """What the device ran in the newest jax.profiler trace under ``trace_dir`` of a run of
    ``physics_steps`` batched physics steps: kernels per physics step, the fraction of the
    traced span in which some kernel ran, kernel time per physics step, and the ``top`` kernels
    by time. None where the trace has no device (GPU) plane."""
    from jax.profiler import ProfileData

    found = sorted(pathlib.Path(trace_dir).rglob("*.xplane.pb"), key=lambda f: f.stat().st_mtime)
    if not found:
        return None
    data = ProfileData.from_file(str(found[-1]))
    spans, by_name = [], {}
    for plane in data.planes:
        if not plane.name.startswith("/device:") or plane.name.startswith("/device:CPU"):
            continue
        for line in plane.lines:
            if not line.name.startswith("Stream"):  # streams hold kernels; others are derived
                continue
            for event in line.events:
                spans.append((event.start_ns, event.end_ns))
                calls, ns = by_name.get(event.name, (0, 0.0))
                by_name[event.name] = (calls + 1, ns + event.duration_ns)
    if not spans:
        return None
    busy = _union_ns(spans)
    span = max(e for _, e in spans) - min(s for s, _ in spans)
    ranked = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]
    kernel_ns = sum(ns for _, ns in by_name.values())
    return {"kernels_per_physics_step": len(spans) / physics_steps,
            "device_busy_fraction": busy / span if span else 1.0,
            "kernel_us_per_physics_step": kernel_ns / 1e3 / physics_steps,
            "top": [{"name": name[:80], "share": ns / kernel_ns,
                     "calls_per_physics_step": calls / physics_steps,
                     "us_per_call": ns / 1e3 / calls} for name, (calls, ns) in ranked]}


def physics_step_cost(env: AirHockeyEnv, one, batch: int = 1024) -> dict:
    """Bytes one physics step moves per env (what bounds the GPU figure): XLA's cost analysis
    of one vmapped ``mjx.step`` (the line-search scan body counted once) for ``jax``, with its
    flops; for ``warp`` the per-world data read and written once (a lower bound)."""
    from mujoco import mjx

    data = batch_states(env, one, batch).pipeline_state
    if env.impl == "warp":
        shared = jax.tree.leaves(shared_warp_leaves(data))
        per_world = sum(x.nbytes for x, s in zip(jax.tree.leaves(data), shared, strict=True)
                        if hasattr(x, "nbytes") and not s) / batch
        return {"bytes_per_physics_step": 2.0 * per_world,
                "bytes_source": "warp data read and written once (lower bound)"}
    step = jax.jit(jax.vmap(lambda d: mjx.step(env.mjx_model, d)))
    try:
        c = step.lower(data).compile().cost_analysis()
        c = c[0] if isinstance(c, list | tuple) else c
        return {"xla_flops_per_physics_step": float(c.get("flops", 0.0)) / batch,
                "bytes_per_physics_step": float(c.get("bytes accessed", 0.0)) / batch,
                "bytes_source": "XLA cost analysis"}
    except Exception:  # noqa: BLE001  (cost analysis is optional on some backends)
        return {}


def memory_bandwidth(nbytes: int = 1 << 30, repeats: int = 5) -> float:
    """The device's bandwidth in bytes/s: a jitted ``2 x + 1`` over ``nbytes`` of float32,
    which reads and writes each byte once (the median of ``repeats``)."""
    x = jnp.ones(nbytes // 4, jnp.float32)
    f = jax.jit(lambda x: 2.0 * x + 1.0)
    jax.block_until_ready(f(x))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(x))
        times.append(time.perf_counter() - t0)
    return 2.0 * x.nbytes / statistics.median(times)


def cpu_mujoco_throughput(env: AirHockeyEnv, one, threads: int, batch: int, nstep: int,
                          repeats: int) -> float:
    from mujoco import rollout

    m = env.mj_model
    rng = np.random.default_rng(0)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(m)
    state0 = np.empty((batch, mujoco.mj_stateSize(m, spec)))
    state = jax.tree.map(np.asarray, one.pipeline_state)
    for i in range(batch):
        d.qpos[:] = state.qpos
        d.qvel[:] = state.qvel
        d.qvel[:2] = [-rng.uniform(*env.config.serve.speed_x), rng.uniform(*env.config.serve.vy)]
        mujoco.mj_getState(m, d, state0[i], spec)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    control = rng.uniform(lo, hi, size=(batch, 1, m.nu)) if m.nu else None
    control = np.repeat(control, nstep, axis=1) if m.nu else None
    datas = [mujoco.MjData(m) for _ in range(threads)]
    out = np.empty((batch, nstep, state0.shape[1]))
    kw = dict(nstep=nstep, state=out)
    rollout.rollout(m, datas, state0, control, **kw)  # warm-up (thread pool, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rollout.rollout(m, datas, state0, control, **kw)
        times.append(time.perf_counter() - t0)
    return batch * nstep / statistics.median(times)


def _impls(names: str) -> list[str]:
    import importlib.util

    impls = []
    for impl in [n.strip() for n in names.split(",") if n.strip()]:
        if impl == "warp" and importlib.util.find_spec("warp") is None:
            print("warp left out: warp-lang is not installed (pip install 'mjxcoach[warp]')",
                  file=sys.stderr)
            continue
        impls.append(impl)
    return impls


def main():
    args = _parse()
    batches = [int(b) for b in args.batches.split(",") if b]
    threads = max(1, args.threads)
    cpu_batch = args.cpu_batch or 64 * threads
    bandwidth = memory_bandwidth()
    # --kernels alone: the traces go to a folder removed at the end (a trace per batch is large)
    scratch = tempfile.TemporaryDirectory(prefix="sim-trace-") if args.kernels else None
    traces = args.profile or (scratch.name if scratch else None)
    rows, cpu = [], None
    for impl in _impls(args.impls):
        config = get_config(args.preset, [*args.overrides, f"sim.physics.impl={impl}",
                                          f"sim.physics.warp_worlds={max(batches)}"]).sim
        env = AirHockeyEnv(config)
        one = jax.jit(env.reset)(jax.random.PRNGKey(0))
        if cpu is None:  # the same MJCF whatever the implementation
            cpu = cpu_mujoco_throughput(env, one, threads, cpu_batch, args.cpu_steps,
                                        args.repeats)
            if not args.json:
                print(f"device {_device()}, {bandwidth / 1e9:,.0f} GB/s; C MuJoCo on "
                      f"{threads} threads: {cpu:,.0f} physics steps/s")
                print(f"{'impl':>5} {'batch':>8} {'env steps/s':>14} {'physics steps/s':>16} "
                      f"{'x C MuJoCo':>11} {'roofline':>9} {'compile s':>10}")
        cost = physics_step_cost(env, one)
        setup = {
            "date": datetime.date.today().isoformat(), "jax": jax.__version__,
            "mujoco": mujoco.__version__, "host": platform.node(), "cpu_threads": threads,
            "n_substeps": env.n_substeps, "physics_dt": config.physics.dt,
            "solver_iterations": config.physics.solver_iterations,
            "ls_iterations": config.physics.ls_iterations, "npair": int(env.mj_model.npair),
            "nv": int(env.mj_model.nv), "expert": env.expert_enabled,
            "hand": env.hand_enabled, "steps": args.steps, "bandwidth_bytes_per_s": bandwidth,
            **cost,
        }
        for batch in batches:
            prof = None if traces is None else str(pathlib.Path(traces) / f"{impl}_batch{batch}")
            r = mjx_throughput(env, one, batch, args.steps, args.repeats, prof)
            bound = bandwidth / cost["bytes_per_physics_step"] if cost else None
            row = {"device": _device(), "impl": impl, "batch": batch, **r,
                   "cpu_mujoco_physics_steps_per_s": cpu,
                   "ratio_vs_cpu_mujoco": r["physics_steps_per_s"] / cpu,
                   "roofline_physics_steps_per_s": bound,
                   "roofline_fraction": r["physics_steps_per_s"] / bound if bound else None,
                   **setup}
            rows.append(row)
            if args.out:  # after each batch, so a run stopped at its limit keeps its rows
                _write(args.out, rows)
            if args.json:
                print(json.dumps(row), flush=True)
            else:
                roof = f"{row['roofline_fraction']:.1%}" if bound else "-"
                print(f"{impl:>5} {batch:>8} {r['env_steps_per_s']:>14,.0f} "
                      f"{r['physics_steps_per_s']:>16,.0f} {row['ratio_vs_cpu_mujoco']:>11.2f} "
                      f"{roof:>9} {r['compile_s']:>10.1f}", flush=True)
                if r["kernels"]:
                    k = r["kernels"]
                    top = ", ".join(f"{t['name'][:40]} {t['share']:.0%}" for t in k["top"][:3])
                    print(f"      {k['kernels_per_physics_step']:.0f} kernels/physics step, "
                          f"busy {k['device_busy_fraction']:.0%}, "
                          f"{k['kernel_us_per_physics_step']:.1f} us/physics step: {top}")
    if scratch is not None:
        scratch.cleanup()
    if args.out:
        _write(args.out, rows)


def _write(out: str, rows: list[dict]):
    best = max(rows, key=lambda r: r["physics_steps_per_s"]) if rows else None
    write_rows(out, {"benchmark": "sim_throughput", "rows": rows, "best": best})


if __name__ == "__main__":
    main()
