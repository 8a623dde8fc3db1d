"""The expert stage as a user runs it: ``train.py expert`` (the whole population, trained here),
timed from the command line to its last figure, then its own record read back as one row.

The row: the population's training wall time (compile + every chunk, as the stage measures it),
the whole stage's wall time, the training env steps/s over all members after the compiling
chunk (median), for each kept expert the first update whose training success reached 95 % and
the largest training violation, and the held-out evaluation of each shot family
(``eval_details.json``), with the validation curve during training where the run wrote one
(``heldout.jsonl``: each family's best member per evaluated step count, and the fewest env steps
per member from which every family holds the bar). There is no competitor in this run: it is a
quality and time figure; the loop's share of the raw env is ``ppo_share``.

    python benchmarks/train_expert.py --preset paper --json --out expert.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

from suite import heldout_curve, write_rows  # beside this script

ROOT = pathlib.Path(__file__).resolve().parents[1]


def summarise(run_dir: pathlib.Path, stage_wall_s: float) -> dict:
    """One row from a finished expert run directory."""
    index = json.loads((run_dir / "experts" / "population.json").read_text())
    details = json.loads((run_dir / "eval_details.json").read_text())
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()
               if line.strip()]
    after_compile = [r["steps_per_s"] for r in records if r.get("chunk", 0) > 0]
    per_member = []
    for e in index["experts"]:
        mine = [r for r in records  # training lines (the stage's eval/ lines have no chunk)
                if "chunk" in r and r.get("seed", 0) == e["member"]]
        first = next((i for i, r in enumerate(mine) if r["success_rate"] >= 0.95), None)
        per_member.append({"family": e["family"], "member": e["member"],
                           "first_update_success_ge_0.95": first,
                           "train_max_violation": max(r["max_violation"] for r in mine)})
    training = index["training"]
    return {"members": training["members"],
            "env_steps_per_member": training["env_steps_per_member"],
            "population_train_wall_s": training["wall_s"], "stage_wall_s": round(stage_wall_s, 1),
            "train_env_steps_per_s_after_compile": (statistics.median(after_compile)
                                                    if after_compile else None),
            "per_member": per_member, **heldout_curve(run_dir),
            "held_out": {family: {k: d[k] for k in ("success_rate", "max_violation",
                                                     "mean_time_to_goal_s", "n_serves",
                                                     "goal_rate")}
                         for family, d in details.items()}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--run-dir", default=None, help="keep the run here (default: a temp dir)")
    ap.add_argument("--json", action="store_true", help="also print the row as JSON")
    ap.add_argument("--out", default=None, help="write the row as JSON to this file")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = pathlib.Path(args.run_dir or pathlib.Path(tmp) / "expert")
        command = [sys.executable, str(ROOT / "train.py"), "expert", "--preset", args.preset,
                   "--run-dir", str(run_dir), "--set", "rl.shipped=never"]
        for o in args.overrides:
            command += ["--set", o]
        t0 = time.perf_counter()
        subprocess.run(command, check=True, cwd=ROOT)
        row = summarise(run_dir, time.perf_counter() - t0)
    row.update(preset=args.preset, overrides=args.overrides)
    print(f"expert population ({row['members']} members): training "
          f"{row['population_train_wall_s']:.1f} s, stage {row['stage_wall_s']:.1f} s; held-out "
          + ", ".join(f"{f} {h['success_rate']:.1%} (max violation {h['max_violation']:.3g})"
                      for f, h in row["held_out"].items()))
    if args.json:
        print(json.dumps(row))
    if args.out:
        write_rows(args.out, {"rows": [row]})
    return row


if __name__ == "__main__":
    main()
