"""Run the declared benchmark suite (``benchmarks/suite.py``) and keep every run's rows.

Each benchmark runs as its own process, killed at its declared time limit. Each run appends
one record to ``<results>/<benchmark>.jsonl``: the benchmark, the device class and the device,
the git commit and whether the tree had uncommitted changes, the library versions, the UTC
date, the command, its status (``ok``, ``timeout``, ``failed``) and the script's rows (a run
that did not finish keeps the rows its script wrote before it stopped). Then
``python benchmarks/report.py`` rewrites ``BENCHMARKS.md`` from the rows.

    python benchmarks/run.py --suite cpu                      # every CPU benchmark
    python benchmarks/run.py --suite gpu --only study_power   # one, on a GPU machine
    python benchmarks/run.py --suite gpu --time-limit 560     # as many as fit in 560 s
    python benchmarks/run.py --suite gpu --only ppo_share --ref some-branch   # a candidate

``--time-limit`` runs the benchmarks in the suite's order and leaves for the next call each
whose own limit would not fit in the time left; it prints the command that runs the rest.
``--ref`` runs a candidate: the git ref checked out in a temporary worktree, never files copied
over the package. ``--commit`` names the commit the tree is, where git cannot say (a copy, or a
copy carrying a ``.git`` of another state), and the dirty flag is recorded as unknown.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import suite as suite_lib  # noqa: E402

# in a child process, so that this one never holds the accelerator the benchmarks need
_PROBE = """
import json, os, platform, sys
from importlib import metadata
import jax
d = jax.devices()
versions = {"python": platform.python_version()}
for name in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "numpy"):
    try:
        versions[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
        versions[name] = None
print(json.dumps({"platform": d[0].platform, "kind": d[0].device_kind, "count": len(d),
                  "cpu_threads": os.cpu_count(), "versions": versions}))
"""


def probe() -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def device_class(found: dict) -> str:
    if found["platform"] == "cpu":
        return "cpu"
    return "gpu" if found["count"] == 1 else "multi"


def device_name(found: dict) -> str:
    if found["platform"] == "cpu":
        return f"cpu, {found['cpu_threads']} threads"
    return found["kind"] + (f" x {found['count']}" if found["count"] > 1 else "")


def git_state(tree: pathlib.Path, commit: str | None) -> tuple[str | None, bool | None]:
    """(commit, dirty) of ``tree``; a given ``commit`` names it (a copy, or a tree whose
    ``.git`` is not its own state), with the dirty flag unknown (None)."""
    if commit is not None:
        return commit, None
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=tree,
                              capture_output=True, text=True, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=tree, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None, None
    return head, bool(status.strip())


@contextlib.contextmanager
def checkout(ref: str | None):
    """The tree to run in: this one, or ``ref`` in a temporary git worktree."""
    if ref is None:
        yield ROOT
        return
    with tempfile.TemporaryDirectory() as tmp:
        tree = pathlib.Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), ref], cwd=ROOT,
                       check=True, capture_output=True)
        try:
            yield tree
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                           check=False, capture_output=True)


def _rows_file(out: pathlib.Path):
    """What a script wrote to ``--out``, or None; a script that writes its rows as it goes
    leaves the finished ones there when it is stopped at its limit or fails later."""
    try:
        return json.loads(out.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def run_one(bench: suite_lib.Benchmark, cls: str, tree: pathlib.Path) -> dict:
    """Run one benchmark in ``tree``; -> the record's run fields (status, seconds, rows)."""
    command = bench.command(cls)
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "rows.json"
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            p for p in (str(tree), os.environ.get("PYTHONPATH", "")) if p)}
        t0 = time.perf_counter()
        try:
            proc = subprocess.run([sys.executable, *command[1:], "--out", str(out)], cwd=tree,
                                  env=env, timeout=bench.limit_s[cls])
            status = "ok" if proc.returncode == 0 else f"failed (exit {proc.returncode})"
        except subprocess.TimeoutExpired:
            status = f"timeout ({bench.limit_s[cls]} s)"
        seconds = time.perf_counter() - t0
        data = _rows_file(out)
    if status == "ok" and data is None:
        status = "failed (no rows written)"
    rows = data if isinstance(data, list) else (data or {}).get("rows", [])
    meta = {k: v for k, v in data.items() if k != "rows"} if isinstance(data, dict) else {}
    return {"command": " ".join(command), "status": status, "seconds": round(seconds, 1),
            "rows": rows, "meta": meta}


def append(results: pathlib.Path, record: dict) -> pathlib.Path:
    results.mkdir(parents=True, exist_ok=True)
    path = results / f"{record['benchmark']}.jsonl"
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
    return path


def select(cls: str, only: str | None) -> list[suite_lib.Benchmark]:
    """The suite's benchmarks for ``cls`` (those named by ``only``, in the suite's order)."""
    names = [n.strip() for n in (only or "").split(",") if n.strip()]
    unknown = [n for n in names if n not in suite_lib.BY_NAME]
    if unknown:
        raise SystemExit(f"--only: {', '.join(unknown)} not in the suite; allowed: "
                         f"{', '.join(suite_lib.BY_NAME)}")
    chosen = [b for b in suite_lib.SUITE if not names or b.name in names]
    absent = [b.name for b in chosen if cls not in b.args]
    if names and absent:
        raise SystemExit(f"--only: {', '.join(absent)} not declared for --suite {cls}; "
                         f"declared there: "
                         f"{', '.join(b.name for b in suite_lib.SUITE if cls in b.args)}")
    return [b for b in chosen if cls in b.args]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", choices=suite_lib.CLASSES, default=None,
                    help="the device class's sizes (default: this machine's)")
    ap.add_argument("--only", default=None, help="comma-separated benchmark names")
    ap.add_argument("--time-limit", type=float, default=None,
                    help="seconds for the whole call: benchmarks that would not fit are left")
    ap.add_argument("--ref", default=None, help="a git ref to run instead of this tree")
    ap.add_argument("--commit", default=None,
                    help="the commit this tree is (overrides git: for a copy)")
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results"),
                    help="where the <benchmark>.jsonl files are")
    ap.add_argument("--note", default=None, help="words kept with each record (what differs)")
    ap.add_argument("--list", action="store_true", help="print the commands and stop")
    args = ap.parse_args(argv)

    found = None if args.suite and args.list else probe()
    cls = args.suite or device_class(found)
    chosen = select(cls, args.only)
    if args.list:
        for b in chosen:
            print(f"{b.name:20s} {b.limit_s[cls]:>4d} s  {' '.join(b.command(cls))}")
        return []
    if device_class(found) != cls:
        print(f"note: --suite {cls} on a {device_class(found)} machine ({device_name(found)})")
    start, records, left = time.perf_counter(), [], []
    with checkout(args.ref) as tree:
        commit, dirty = git_state(tree, args.commit)
        for bench in chosen:
            # whole seconds gone, so a benchmark whose limit is the call's own still fits
            remaining = (None if args.time_limit is None
                         else args.time_limit - int(time.perf_counter() - start))
            if remaining is not None and bench.limit_s[cls] > remaining:
                left.append(bench.name)
                continue
            print(f"== {bench.name} ({' '.join(bench.command(cls))}), limit "
                  f"{bench.limit_s[cls]} s", flush=True)
            record = {"benchmark": bench.name, "suite": cls, "device": device_name(found),
                      "devices": found["count"], "commit": commit, "dirty": dirty,
                      "ref": args.ref, "note": args.note,
                      "date": datetime.datetime.now(datetime.UTC)
                      .strftime("%Y-%m-%dT%H:%M:%SZ"),
                      "versions": found["versions"], **run_one(bench, cls, tree)}
            path = append(pathlib.Path(args.results), record)
            print(f"== {bench.name}: {record['status']} in {record['seconds']:.0f} s -> {path}",
                  flush=True)
            records.append(record)
    if left:
        print(f"left for another call (their limits did not fit): python benchmarks/run.py "
              f"--suite {cls} --only {','.join(left)}")
    return records


if __name__ == "__main__":
    main()
