"""The whole pipeline as a user runs it: ``train.py all --preset paper`` in a fresh process with an
empty compilation cache (every stage compiles what it runs), timed from the command line to the
combined report, then the run's own records read back as one row per implementation.

The row: the command's wall time, each stage's seconds (the run's top-level ``metrics.jsonl``,
compile included) and of those the seconds JAX spent tracing, lowering and compiling (with the
programs that took the most), the stages that ran beside the others (``stages_beside``: their
seconds overlap the others', so the stages' sum exceeds the wall time), the population's training
seconds (``experts/population.json``) and the quality figures of that same run: each shot family's
held-out success and largest violation (``expert/eval_details.json``), the held-out curve during
training (``expert/heldout.jsonl``: per evaluated step count, each family's best member;
``sufficient_env_steps``, the fewest env steps per member from which every family holds the bar),
the library's skills per family (``skills/skills.json``) and the study's replications
(``teach.power.replications`` of the run's config). ``met`` is the time target with every quality
bar held. There is no competitor in the process: the two physics implementations (``--impls
jax,warp``) run one after the other, each in its own fresh process, so their rows sit side by side.

    python benchmarks/pipeline_paper.py --impls jax,warp --out pipeline.json
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib
import subprocess
import sys
import tempfile
import time

from suite import TOLERANCE, heldout_curve, write_rows  # beside this script

ROOT = pathlib.Path(__file__).resolve().parents[1]
TARGET_S = 300.0  # the whole pipeline on one GPU
MIN_SUCCESS = 0.95  # each family's held-out success
MIN_SERVES = 1000  # held-out serves per family
FAMILIES = ("direct", "bank_left", "bank_right")  # skills.library.FAMILIES


def _jsonl(path: pathlib.Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def summarise(run_dir: pathlib.Path, wall_s: float) -> dict:
    """One row from a finished ``train.py all`` run directory."""
    done = [r for r in _jsonl(run_dir / "metrics.jsonl") if r.get("status") == "done"]
    stages = {r["stage"]: r["elapsed_s"] for r in done}
    compiles = {r["stage"]: r["compile_s"] for r in done if "compile_s" in r}
    programs = {r["stage"]: r["compile_top"] for r in done if "compile_top" in r}
    beside = [r["stage"] for r in done if r.get("beside")]  # its seconds overlap the others'
    population = json.loads((run_dir / "expert" / "experts" / "population.json").read_text())
    details = json.loads((run_dir / "expert" / "eval_details.json").read_text())
    held_out = {family: {k: d[k] for k in ("success_rate", "max_violation", "n_serves")}
                for family, d in details.items()}
    skills = json.loads((run_dir / "skills" / "skills.json").read_text())
    skills = skills["skills"] if isinstance(skills, dict) else skills
    per_family = collections.Counter(s["family"] for s in skills)
    config = json.loads((run_dir / "config.json").read_text())
    imitation = run_dir / "imitation" / "metrics.jsonl"  # which fits its "auto" choices ran
    fits = next((r for r in _jsonl(imitation) if "direct_solver" in r), {}) if imitation.exists() \
        else {}
    replications = config["teach"]["power"]["replications"]
    quality = (all(h["success_rate"] >= MIN_SUCCESS and h["max_violation"] <= TOLERANCE
                   and h["n_serves"] >= MIN_SERVES for h in held_out.values())
               and all(per_family.get(f, 0) >= 1 for f in FAMILIES))
    return {"wall_s": round(wall_s, 1), "stages_s": stages, "stages_compile_s": compiles,
            "stages_compile_top": programs, "stages_beside": beside,
            "population_train_wall_s": population["training"]["wall_s"],
            "members": population["training"]["members"], "held_out": held_out,
            "skills_per_family": dict(per_family), "study_replications": replications,
            **{k: fits[k] for k in ("direct_solver", "indirect_scan") if k in fits},
            **heldout_curve(run_dir / "expert"),
            "quality_met": quality, "met": quality and wall_s <= TARGET_S}


def _stages_done(run_dir: pathlib.Path) -> dict:
    path = run_dir / "metrics.jsonl"
    try:
        rows = _jsonl(path) if path.exists() else []
    except json.JSONDecodeError:  # a line being written
        return {}
    return {r["stage"]: r["elapsed_s"] for r in rows if r.get("status") == "done"}


def run_one(impl: str, preset: str, overrides: list[str], keep: str | None,
            progress=lambda row: None) -> dict:
    """``train.py all`` in a fresh process on physics implementation ``impl``. While it runs,
    ``progress(row)`` gets a row with ``finished: False`` and the stages done so far each time
    one more ends (what a run stopped at its limit leaves behind)."""
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = pathlib.Path(keep) / impl if keep else pathlib.Path(tmp) / "run"
        cache = pathlib.Path(tmp) / "compile-cache"  # empty: every stage compiles
        command = [sys.executable, str(ROOT / "train.py"), "all", "--preset", preset,
                   "--run-dir", str(run_dir), "--set", "rl.shipped=never",
                   "--set", f"sim.physics.impl={impl}",
                   "--set", f"io.compilation_cache_dir={cache}"]
        for o in overrides:
            command += ["--set", o]
        head = {"impl": impl, "preset": preset, "overrides": overrides}
        t0 = time.perf_counter()
        child, seen = subprocess.Popen(command, cwd=ROOT), {}
        while child.poll() is None:
            time.sleep(2.0)
            done = _stages_done(run_dir)
            if len(done) > len(seen):
                seen = done
                progress({**head, "finished": False, "stages_s": done,
                          "wall_s": round(time.perf_counter() - t0, 1)})
        if child.returncode:
            raise subprocess.CalledProcessError(child.returncode, command)
        row = summarise(run_dir, time.perf_counter() - t0)
    return {**head, "finished": True, **row}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--impls", default="jax", help="comma-separated: jax, warp")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--keep", default=None, help="keep each run in KEEP/<impl>")
    ap.add_argument("--out", default=None, help="write the rows as JSON to this file")
    args = ap.parse_args(argv)
    rows = []

    def keep_rows(partial=None):  # each finished row survives a later failure or the limit
        if args.out:
            write_rows(args.out, {"rows": rows + ([partial] if partial else [])})

    for impl in args.impls.split(","):
        rows.append(run_one(impl, args.preset, args.overrides, args.keep, keep_rows))
        keep_rows()
        r = rows[-1]
        print(f"{impl}: {r['wall_s']:.0f} s (" + ", ".join(
            f"{k} {v:.0f}" for k, v in r["stages_s"].items()) + "); held-out "
            + ", ".join(f"{f} {h['success_rate']:.1%}" for f, h in r["held_out"].items())
            + f"; held-out bar from {r.get('sufficient_env_steps')} env steps"
            + f"; skills {r['skills_per_family']}; quality "
            + ("met" if r["quality_met"] else "MISSED"))
    return rows


if __name__ == "__main__":
    main()
