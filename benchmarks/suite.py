"""The declared benchmark suite: what each benchmark runs, at which sizes per device class, its
target, its time limit, and how its raw rows read as one line of ``BENCHMARKS.md``.

A device class is ``cpu`` (no accelerator), ``gpu`` (one GPU) or ``multi`` (several GPUs of one
host). A benchmark runs on a class only where it declares arguments for it. Every benchmark is a
script that runs its competitor in the same process and writes its rows as JSON to ``--out``;
``benchmarks/run.py`` runs them and keeps the rows, ``benchmarks/report.py`` writes the report.

Absolute times count only on an accelerator's machine: on the ``cpu`` class a line gives the
ratios and the figures that are not times, and a target that is a time is not judged there.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from collections.abc import Callable, Mapping, Sequence

CLASSES = ("cpu", "gpu", "multi")
TOLERANCE = 0.01  # rl.constraints.tolerance: a violation above it counts


def heldout_curve(expert_dir: pathlib.Path) -> dict:
    """The validation curve an expert run wrote (``heldout.jsonl``, ``rl.eval.every_chunks``):
    {"heldout_curve": {env steps per member: {family: its best member's success}},
    "sufficient_env_steps": the fewest env steps from which every family holds 95 % with no
    violation (``rl.population.sufficient_budget``)}; empty values without a curve."""
    from mjxcoach.rl import population

    curve = population.read_curve(pathlib.Path(expert_dir) / population.CURVE)
    best: dict = {}  # env steps -> family -> its best member's success
    for r in curve:
        at = best.setdefault(r["env_steps"], {})
        at[r["family"]] = max(at.get(r["family"], 0.0), r["success_rate"])
    sufficient = population.sufficient_budget(curve, TOLERANCE) if curve else None
    return {"heldout_curve": {str(k): v for k, v in sorted(best.items())},
            "sufficient_env_steps": sufficient}


def write_rows(out: str | pathlib.Path, payload: dict):
    """Write a script's ``--out`` JSON whole (through a temporary file, never half-written).

    A script that calls this after each row leaves its finished rows behind when
    ``benchmarks/run.py`` stops it at its limit."""
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    part = out.with_name(out.name + ".part")
    part.write_text(json.dumps(payload, indent=2) + "\n")
    part.replace(out)


@dataclasses.dataclass(frozen=True)
class Line:
    """One benchmark's run as the report shows it; ``met`` is None where no target applies."""

    ours: str
    competitor: str = ""
    ratio: str = ""
    met: bool | None = None


@dataclasses.dataclass(frozen=True)
class Benchmark:
    name: str
    title: str
    script: str  # relative to the repository root
    args: Mapping[str, Sequence[str]]  # per device class; a class missing is not run there
    limit_s: Mapping[str, int]  # the longest a run may take, per device class
    target: str
    line: Callable[[list[dict], str], Line]  # (rows, device class) -> the report's line
    limits: str = ""  # what bounds the figure where the target is missed
    # (rows, device class) -> the report's profile table of a run, [] where its rows hold none
    profile: Callable[[list[dict], str], list[str]] | None = None
    # its script writes a row the line reads before it ends (what a run stopped at its limit
    # leaves behind), so the report shows it beside the stopped run
    partial: bool = False

    def command(self, cls: str) -> list[str]:
        return ["python", self.script, *self.args[cls]]


# ------------------------------------------------------------------------------- formatting


def si(x: float) -> str:
    """3.53e6 -> '3.53 M', 9.66e5 -> '966k', 41.5 -> '41.5'."""
    for scale, unit in ((1e9, " G"), (1e6, " M"), (1e3, "k")):
        if abs(x) >= scale:
            v = x / scale
            return f"{v:.3g}{unit}" if v < 100 else f"{v:.0f}{unit}"
    return f"{x:.3g}"


def times(x: float) -> str:
    """A ratio: 16,012 -> '16,012×', 3.3 -> '3.3×'."""
    return f"{x:,.0f}×" if x >= 100 else f"{x:.3g}×"


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _commas(numbers) -> str:
    return ", ".join(f"{n:,}" for n in numbers)


def _pick(rows, **match):
    return [r for r in rows if all(r.get(k) == v for k, v in match.items())]


# --------------------------------------------------------------------------------- the lines


def sim_line(rows, cls):
    best = max(rows, key=lambda r: r["physics_steps_per_s"])
    rate, ratio = best["physics_steps_per_s"], best["ratio_vs_cpu_mujoco"]
    threads = best.get("cpu_threads")
    impls = sorted({r.get("impl", "jax") for r in rows})
    which = f" ({best.get('impl', 'jax')})" if len(impls) > 1 else ""
    if cls == "cpu":
        batches = _commas(sorted({r["batch"] for r in rows}))
        return Line(f"MJX ({', '.join(impls)}) at batches {batches}, the best{which} at "
                    f"{best['batch']:,}", f"C MuJoCo, {threads} threads", f"{ratio:.2f}×")
    roofs = []
    for impl in impls:  # each implementation's best batch against its memory roofline
        top = max((r for r in rows if r.get("impl", "jax") == impl),
                  key=lambda r: r["physics_steps_per_s"])
        if top.get("roofline_fraction"):
            roofs.append(f"{impl} {si(top['physics_steps_per_s'])}/s, "
                         f"{top['roofline_fraction']:.0%} of its roofline")
    roof = f"; {'; '.join(roofs)}" if roofs else ""
    return Line(f"**{si(rate)} physics steps/s**{which} at batch {best['batch']:,} "
                f"({si(best['env_steps_per_s'])} env steps/s), compile {best['compile_s']:.1f} s"
                f"{roof}",
                f"C MuJoCo, {threads} threads: {si(best['cpu_mujoco_physics_steps_per_s'])} /s",
                f"**{ratio:.1f}×**", rate >= 50e6 and ratio >= 15)


_SOLVER_SETTINGS = ("solver_iterations", "ls_iterations")  # fields of a sim_throughput row


def sim_profile(rows, cls):
    """The kernel profile of a ``--kernels`` run, a row per implementation and batch: where the
    device's time goes as the batch grows. Kernel time per world-step (kernel time per batched
    physics step over the batch) stays flat while the work scales with the batch; where it
    grows, the top kernels say which work stopped scaling. A solver setting that differs
    between the rows is named beside the implementation. [] where no row has a profile."""
    profiled = [r for r in rows if r.get("kernels")]
    if cls == "cpu" or not profiled:
        return []
    varied = [s for s in _SOLVER_SETTINGS if len({r.get(s) for r in profiled}) > 1]

    def impl(r):
        return " ".join([r.get("impl", "jax"), *(f"({s} {r.get(s)})" for s in varied)])

    out = ["| impl | batch | physics steps/s | of roofline | bytes / world-step | "
           "kernels / physics step | device busy | kernel ns / world-step | top kernels |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(profiled, key=lambda r: (r.get("impl", "jax"), r["batch"],
                                             *(str(r.get(s)) for s in varied))):
        k = r["kernels"]
        roof = f"{r['roofline_fraction']:.0%}" if r.get("roofline_fraction") else ""
        nbytes = f"{si(r['bytes_per_physics_step'])}B" if r.get("bytes_per_physics_step") else ""
        top = ", ".join(f"`{t['name'][:40]}` {t['share']:.0%}" for t in k["top"][:3])
        out.append(f"| {impl(r)} | {r['batch']:,} | {si(r['physics_steps_per_s'])} "
                   f"| {roof} | {nbytes} | {k['kernels_per_physics_step']:.0f} | "
                   f"{k['device_busy_fraction']:.0%} | "
                   f"{1e3 * k['kernel_us_per_physics_step'] / r['batch']:.3g} | {top} |")
    return out


def _numpy_seconds_per_study(rows):
    ref = _pick(rows, model="numpy")[0]
    return ref["seconds"] / ref["replications"], ref["participant_rounds_per_s"]


def study_line(rows, cls):
    per_study, _ = _numpy_seconds_per_study(rows)
    runs = sorted(_pick(rows, model="analytic"), key=lambda r: r["replications"])
    parts, ratios = [], []
    for r in runs:
        speedup = per_study * r["replications"] / r["seconds"]
        ratios.append(f"{times(speedup)} ({r['replications']:,})")
        parts.append(f"{r['replications']:,}: {r['seconds']:.3f} s")
    big = runs[-1]
    ratio = per_study * big["replications"] / big["seconds"]
    if cls == "cpu":
        return Line(f"replications {_commas(r['replications'] for r in runs)}",
                    "NumPy + Python loop", ", ".join(ratios))
    return Line(f"**{parts[-1]}** after a {big['compile_s']:.1f} s compile; "
                + "; ".join(parts[:-1]), f"NumPy + Python loop: {per_study:.2f} s a study",
                ", ".join(ratios),
                big["replications"] >= 1000 and big["seconds"] < 60 and ratio >= 100)


def study_mjx_line(rows, cls):
    per_study, _ = _numpy_seconds_per_study(rows)
    r = max(_pick(rows, model="mjx"), key=lambda r: r.get("lookahead", 1))
    look = r.get("lookahead", 1)
    if cls == "cpu":
        return Line(f"1 replication, lookahead {look}", "NumPy loop (analytic rounds)",
                    times(per_study / r["seconds"]))
    return Line(f"**{r['seconds']:.1f} s**, lookahead {look}, after a {r['compile_s']:.1f} s "
                f"compile ({r['participant_rounds_per_s']:.3g} participant-rounds/s)",
                f"NumPy loop (analytic rounds): {per_study:.2f} s", "", r["seconds"] < 60)


def study_power_line(rows, cls):
    _, numpy_rate = _numpy_seconds_per_study(rows)
    agree = _pick(rows, model="agreement")
    theories = [a for a in agree if a.get("learner") not in (None, "random")]
    words = ", ".join(f"{a.get('learner', 'learner-like')} {pct(a['agreement'])}" for a in agree)
    agreed = bool(theories) and all(a["agreement"] >= 0.95 for a in theories)
    power = _pick(rows, model="power")
    p = power[0]
    ratio = times(p["participant_rounds_per_s"] / numpy_rate)
    what = f"{p['replications']:,} replications × {len(p['learners'])} learner theories"
    agreement = f"; analytic vs MJX agreement ({agree[0]['rounds']:,} rounds each): {words}" \
        if agree else ""
    if cls == "cpu":
        return Line(what + agreement, "NumPy loop", ratio)
    return Line(f"{what}: **{p['seconds']:.1f} s** after a {p['compile_s']:.1f} s compile"
                + agreement, f"NumPy loop: {si(numpy_rate)} participant-rounds/s", ratio,
                p["replications"] >= 100_000 and p["seconds"] <= 60 and agreed)


def expert_line(rows, cls):
    r = rows[0]
    held = r["held_out"]
    success = " / ".join(pct(h["success_rate"]) for h in held.values())
    worst = max(h["max_violation"] for h in held.values())
    serves = min(h["n_serves"] for h in held.values())
    ok = all(h["success_rate"] >= 0.95 for h in held.values()) and worst <= TOLERANCE
    quality = (f"held-out success {' / '.join(held)}: **{success}** of {serves:,} serves, "
               f"max violation {worst:.3g}")
    if r.get("sufficient_env_steps"):
        quality += (f"; the validation curve holds the bar from "
                    f"{si(r['sufficient_env_steps'])} env steps per member")
    if cls == "cpu":
        return Line(quality, met=ok)
    return Line(f"{r['members']} experts, {si(r['env_steps_per_member'])} env steps each: "
                f"**{r['population_train_wall_s']:.0f} s** "
                f"({si(r['train_env_steps_per_s_after_compile'])} env steps/s); " + quality,
                met=ok and r["population_train_wall_s"] <= 300)


def pipeline_line(rows, cls):
    r = rows[-1]
    compiles = r.get("stages_compile_s", {})  # of each stage's seconds, JAX's compiling
    beside = r.get("stages_beside", [])  # ran beside the others: its seconds overlap theirs
    stages = ", ".join(f"{k} {v:.0f}" + (f" [compile {compiles[k]:.0f}]" if k in compiles else "")
                       + (" beside" if k in beside else "") for k, v in r["stages_s"].items())
    if not r["finished"]:  # stopped at its limit: the stages that ended before it
        return Line(f"`{r['impl']}`: did not finish (stages done: {stages or 'none'})",
                    met=False)
    held = " / ".join(pct(h["success_rate"]) for h in r["held_out"].values())
    worst = max(h["max_violation"] for h in r["held_out"].values())
    skills = ", ".join(f"{n} {f}" for f, n in r["skills_per_family"].items())
    quality = (f"held-out success {' / '.join(r['held_out'])}: {held}, max violation "
               f"{worst:.3g}; library: {skills}; {r['study_replications']:,} study replications")
    if cls == "cpu":
        return Line(quality, met=r["quality_met"])
    return Line(f"`{r['impl']}`: **{r['wall_s']:.0f} s** ({stages}; population training "
                f"{r['population_train_wall_s']:.0f}); " + quality, met=r["met"])


def _method(rows, name, **match):
    found = _pick(rows, method=name, **match)
    return found[0] if found else None


def ppo_share_line(rows, cls):
    raw = _method(rows, "raw_atacom_env")
    ours = [r for r in _pick(rows, method="ours_atacom") if r.get("reset_every", 32) == 32]
    share = ours[0]["steps_per_s"] / raw["steps_per_s"]
    if cls == "cpu":
        return Line(f"{raw['num_envs']:,} envs", "the raw ATACOM env, same batch",
                    f"{pct(share)} of raw")
    return Line(f"**{si(ours[0]['steps_per_s'])} env steps/s** at {raw['num_envs']:,} envs, "
                f"{pct(share)} of the raw env",
                f"the raw ATACOM env: {si(raw['steps_per_s'])} /s", f"**{pct(share)}** of raw",
                share >= 0.70)


def expert_vs_brax_line(rows, cls):
    ours, brax = _method(rows, "ours_atacom"), _method(rows, "brax_no_atacom")

    def quality(r):
        return (f"max violation {r['max_violation']:.2g}, {pct(r['violation_rate'])} of serves "
                f"violate, success {pct(r['success_rate'])}")

    ratio = f"{ours['steps_per_s'] / brax['steps_per_s']:.2f}× brax's steps/s"
    if cls == "cpu":
        return Line(f"ours + ATACOM: {quality(ours)}", f"brax PPO, no ATACOM: {quality(brax)}",
                    ratio)
    return Line(f"ours + ATACOM: **{si(ours['steps_per_s'])} steps/s**; {quality(ours)}",
                f"brax PPO, no ATACOM: {si(brax['steps_per_s'])} steps/s; {quality(brax)}",
                ratio)


def imitation_reference_line(rows, cls):
    ours = next(r for r in rows if r["side"] == "jax")
    ref = next(r for r in rows if r["side"].startswith("reference"))
    speedup = ref["seconds"] / ours["seconds"]
    check = (f"the same feature selection: {ref['same_selection']}; largest probability "
             f"difference {ref['max_prob_diff_direct']:.2g} direct, "
             f"{ref['max_prob_diff_indirect']:.2g} indirect")
    if cls == "cpu":
        return Line(check, "scikit-learn + NumPy-loop HMM", f"**{speedup:.1f}×**",
                    speedup >= 10)
    return Line(f"**{ours['seconds']:.2f} s** after a {ours['compile_and_first_s']:.1f} s compile;"
                f" {check}", f"scikit-learn + NumPy-loop HMM: {ref['seconds']:.1f} s",
                f"**{speedup:.1f}×**", speedup >= 10)


def imitation_sweep_line(rows, cls):
    sweep = next(r for r in rows if r["side"].startswith("jax sweep"))
    n = int(sweep["side"].rsplit("x", 1)[1])
    if cls == "cpu":
        return Line(f"{n:,} cohorts in one batched call")
    em = ""
    if "em_iters_mean" in sweep:
        em = (f"; EM steps per restart mean {sweep['em_iters_mean']:.1f}, max "
              f"{sweep['em_iters_max']} of {sweep['em_cap']}, "
              f"{sweep['em_loop_steps_mean']:.1f} per vmapped loop")
    solver = f"; direct fits by {sweep['direct_solver']}" if "direct_solver" in sweep else ""
    return Line(f"{n:,} cohorts in one batched call: **{sweep['seconds']:.1f} s** "
                f"({sweep['cohorts_per_s']:.1f} cohorts/s) after a {sweep['compile_s']:.1f} s "
                f"compile{solver}{em}", met=n >= 1000 and sweep["seconds"] <= 30)


def loaders_line(rows, cls):
    size = max(r["file_mb"] for r in rows)
    big = [r for r in rows if r["file_mb"] >= 0.9 * size]
    kinds = ", ".join(r["kind"] for r in big)
    memory = ", ".join(f"{r['loader']['peak_per_file']:.1f}×" for r in big)
    times = ", ".join(f"{r['time_ratio']:.1f}×" for r in big)
    small_memory = all(r["loader"]["peak_per_file"] <= 10 for r in big)
    sessions = next((r for r in big if r["kind"] == "sessions"), None)
    lo = min(r["file_mb"] for r in big)
    words = f"{kinds} at {lo:.0f}–{size:.0f} MB: peak memory {memory} the file"
    if cls == "cpu":
        return Line(words, "`pandas.read_csv` (parsing only)", f"time {times} read_csv's",
                    small_memory if size >= 100 else None)
    seconds = ", ".join(f"{r['loader']['seconds']:.1f} s" for r in big)
    fast = sessions is not None and size >= 190 and sessions["loader"]["seconds"] < 60
    return Line(f"{words}; {seconds}", "`pandas.read_csv` (parsing only)",
                f"time {times} read_csv's", fast and small_memory)


def coach_line(rows, cls):
    r = rows[-1]
    words = (f"{r['fps_median']:.0f} frames/s drawn (slowest round {r['fps_min_round']:.0f}); "
             f"pointer to screen {r['latency_ms_p50']:.0f} ms median, "
             f"{r['latency_ms_p95']:.0f} ms p95 ({r['rounds']} rounds, {r['hits']} hit)")
    cursor = f"the page's own cursor: {r['cursor_ms_p50']:.0f} ms median"
    extra = max(r["latency_ms_p50"] - r["cursor_ms_p50"], 0.0)
    return Line(words, cursor, f"+{extra:.0f} ms", r["fps_min_round"] >= 0.99 * 60)


def scaling_line(rows, cls):
    by = {}
    for r in rows:
        by.setdefault(r["workload"], []).append(r)
    parts, ok = [], True
    for workload, rs in by.items():
        parts.append(f"{workload}: " + ", ".join(f"{r['devices']} → {pct(r['efficiency'])}"
                                                 for r in rs))
        four = [r for r in rs if r["devices"] == 4]
        if workload in ("sim", "study"):
            ok = ok and bool(four) and four[0]["efficiency"] >= 0.85
    return Line("; ".join(parts), "1 device of the same host", "", ok)


# --------------------------------------------------------------------------------- the suite

# the PPO loop's share of the raw env (ppo_share, and the same on MuJoCo Warp)
_PPO_SHARE_GPU = ("--preset", "paper", "--num-envs", "4096", "--minibatches", "16", "--steps",
                  "1048576", "--eval-serves", "64", "--skip", "brax")
_PPO_SHARE_TARGET = "the training loop ≥ 70 % of the raw env's env steps/s at the same batch"
_PPO_SHARE_LIMITS = ("the 4 epochs × 16 minibatches of SGD (64 sequential optimiser steps), GAE "
                     "and the policy's forward passes in the rollout")

_SIM_TARGET = ("≥ 50 M physics steps/s at the best batch and ≥ 15× C MuJoCo on all the host's "
               "threads, on one GPU")
_SIM_LIMITS = ("Warp: its constraint solver's kernels (line search, JᵀDJ, Cholesky); JAX, past "
               "65,536 envs: XLA's slice and transpose fusions around the batched Cholesky, "
               "whose time per world grows with the batch while cuBLAS's stays flat")

_SWEEP_GPU = ("--no-reference", "--cohorts", "1000", "--cohort-batch", "100", "--set",
              "imitation.evaluate.batch_size=0", "--repeats", "1")

_PIPELINE_TARGET = ("≤ 300 s on one GPU, with each shot family ≥ 95 % of ≥ 1,000 held-out serves "
                    "and no violation above tolerance, every family in the library")

SUITE: tuple[Benchmark, ...] = (
    Benchmark(
        "sim_throughput", "simulator: physics steps/s", "benchmarks/sim_throughput.py",
        {"cpu": ("--batches", "32,128,512"),
         "gpu": ("--impls", "jax,warp", "--batches", "4096,65536,262144,1048576", "--kernels")},
        {"cpu": 300, "gpu": 400}, _SIM_TARGET, sim_line, limits=_SIM_LIMITS,
        profile=sim_profile),
    Benchmark(
        "sim_throughput_large", "simulator: physics steps/s past a million envs, MuJoCo Warp",
        "benchmarks/sim_throughput.py",
        {"gpu": ("--impls", "warp", "--batches", "2097152,4194304", "--set",
                 "sim.physics.warp_worlds=4194304")},
        {"gpu": 300}, _SIM_TARGET, sim_line, limits=_SIM_LIMITS),
    Benchmark(
        "study_throughput", "study: analytic rounds, replications of the 28-participant study",
        "benchmarks/study_throughput.py",
        {"cpu": ("--replications", "1", "10", "--skip-mjx", "--agreement", "0"),
         "gpu": ("--replications", "1", "100", "1000", "--skip-mjx", "--agreement", "0")},
        {"cpu": 300, "gpu": 150},
        "1,000 replications < 60 s after compilation and ≥ 100× the NumPy loop", study_line),
    Benchmark(
        "study_mjx", "study: one replication with MJX rounds", "benchmarks/study_throughput.py",
        {"gpu": ("--replications", "1", "--mjx-replications", "1", "--mjx-lookahead", "4",
                 "--agreement", "0", "--repeats", "1")},
        {"gpu": 300},
        "one replication < 60 s", study_mjx_line,
        limits="185 rounds in sequence, each an MJX rollout: the time is the number of "
               "sequential physics steps times MJX's per-step latency, whatever the batch "
               "(`teach.rounds.lookahead` plays several rounds per call)"),
    Benchmark(
        "study_power", "study: the power sweep over both learner theories, and analytic vs "
        "MJX round outcomes per theory", "benchmarks/study_throughput.py",
        {"cpu": ("--replications", "1", "--mjx-replications", "0", "--agreement", "128",
                 "--power", "100", "--power-chunk", "50", "--repeats", "1"),
         "gpu": ("--replications", "1", "--mjx-replications", "0", "--agreement", "1024",
                 "--power", "100000", "--power-chunk", "25000", "--repeats", "2")},
        {"cpu": 600, "gpu": 400},
        "100,000 replications × both theories ≤ 60 s; ≥ 95 % of each theory's rounds end the "
        "same with analytic and MJX rounds", study_power_line),
    Benchmark(
        "train_expert", "expert: `train.py expert --preset paper` (the population)",
        "benchmarks/train_expert.py", {"gpu": ("--preset", "paper")}, {"gpu": 580},
        "each shot family ≥ 95 % of 1,000 held-out serves into the goal, no violation above "
        "tolerance, the population ≤ 5 min", expert_line),
    Benchmark(
        "pipeline_paper", "pipeline: `train.py all --preset paper`, fresh process, empty "
        "compilation cache", "benchmarks/pipeline_paper.py", {"gpu": ("--impls", "jax")},
        {"gpu": 560}, _PIPELINE_TARGET, pipeline_line, partial=True),
    Benchmark(
        "pipeline_paper_warp", "pipeline: `train.py all --preset paper` on MuJoCo Warp "
        "(sim.physics.impl=warp), fresh process, empty compilation cache",
        "benchmarks/pipeline_paper.py", {"gpu": ("--impls", "warp")}, {"gpu": 560},
        _PIPELINE_TARGET, pipeline_line, partial=True),
    Benchmark(
        "ppo_share", "expert: the PPO loop against the raw ATACOM env, paper sizes, 8 updates",
        "benchmarks/expert_vs_brax.py",
        {"cpu": ("--preset", "paper", "--num-envs", "256", "--minibatches", "16", "--steps",
                 "49152", "--updates-per-chunk", "2", "--eval-serves", "16", "--skip", "brax"),
         "gpu": _PPO_SHARE_GPU},
        {"cpu": 600, "gpu": 150}, _PPO_SHARE_TARGET, ppo_share_line, limits=_PPO_SHARE_LIMITS),
    Benchmark(
        "ppo_share_warp", "expert: the PPO loop against the raw ATACOM env, paper sizes, "
        "8 updates, on MuJoCo Warp (sim.physics.impl=warp)", "benchmarks/expert_vs_brax.py",
        {"gpu": (*_PPO_SHARE_GPU, "--set", "sim.physics.impl=warp", "--set",
                 "sim.physics.warp_worlds=16384")},
        {"gpu": 200}, _PPO_SHARE_TARGET, ppo_share_line, limits=_PPO_SHARE_LIMITS),
    Benchmark(
        "expert_vs_brax", "expert: ours + ATACOM against brax PPO, same envs and step budget",
        "benchmarks/expert_vs_brax.py",
        {"cpu": (), "gpu": ("--preset", "paper", "--num-envs", "4096", "--minibatches", "16",
                            "--steps", "1048576", "--eval-serves", "256")},
        {"cpu": 600, "gpu": 300},
        "none (a throughput and constraint comparison, not a quality one)",
        expert_vs_brax_line),
    Benchmark(
        "imitation_reference", "imitation: the full evaluation of the 8-child cohort",
        "benchmarks/imitation_speed.py", {"cpu": ("--repeats", "1"), "gpu": ("--repeats", "1")},
        {"cpu": 600, "gpu": 240},
        "≥ 10× the scikit-learn + NumPy-loop reference, the same feature selection",
        imitation_reference_line),
    Benchmark(
        "imitation_sweep", "imitation: simulated cohorts in one batched call (the default "
        "direct solver, imitation.direct.solver=auto: Newton's method on a GPU)",
        "benchmarks/imitation_speed.py",
        {"gpu": _SWEEP_GPU},
        {"gpu": 300},
        "the 1,000-cohort sweep in one batched call in ≤ 30 s (its compile apart)",
        imitation_sweep_line),
    Benchmark(
        "imitation_sweep_lbfgs", "imitation: simulated cohorts in one batched call, the direct "
        "model fitted by L-BFGS (imitation.direct.solver=lbfgs, the CPU's choice)",
        "benchmarks/imitation_speed.py",
        {"gpu": (*_SWEEP_GPU, "--set", "imitation.direct.solver=lbfgs")},
        {"gpu": 300},
        "the 1,000-cohort sweep in one batched call in ≤ 30 s (its compile apart)",
        imitation_sweep_line),
    Benchmark(
        "loaders", "data: the three CSV loaders on large valid files",
        "benchmarks/loader_scaling.py",
        {"cpu": ("--sizes", "20,200"), "gpu": ("--sizes", "20,200")},
        {"cpu": 600, "gpu": 500},
        "a 200 MB coded-sessions file in under a minute; peak memory ≤ 10× the file",
        loaders_line),
    Benchmark(
        "coach", "browser coach: the participant's page in headless Chromium",
        "benchmarks/coach_latency.py", {"cpu": ("--rounds", "8")}, {"cpu": 300},
        "the page draws ≥ 60 frames/s (the display's rate, within 1 %) in every round; "
        "pointer-to-screen latency measured",
        coach_line,
        "the physics applies a pointer command at the next control period (20 ms), so the "
        "latency is the cursor's plus up to one control period and a websocket round trip"),
    Benchmark(
        "scaling", "scaling: the same batched work on 1, 2, 4 (8) GPUs of one host",
        "benchmarks/scaling.py", {"multi": ()}, {"multi": 600},
        "≥ 85 % weak-scaling efficiency from 1 to 4 GPUs for the sim and the study",
        scaling_line),
)

BY_NAME = {b.name: b for b in SUITE}
