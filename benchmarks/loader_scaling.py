"""The three CSV loaders on large files: time and peak memory against the file's size.

Each loader (``imitation.data.load_sessions`` for coded sessions, ``teach.data.load_rounds``
for a study's rounds, ``teach.questionnaires.load`` for answers) reads a valid file of each size
in a fresh process; the competitor, in the same run and on the same file, is ``pandas.read_csv``
alone (parsing without any checking: the floor). Each row gives seconds, MB/s, the peak
resident memory the call adds to the process (Linux: the peak is reset after the imports), as
MB and as a multiple of the file, and the ratios to ``read_csv``.

Files are valid throughout (every check runs on every row); their rows repeat a small valid
block with fresh ids (children, participants) until the size is reached.

    python benchmarks/loader_scaling.py --sizes 20,200 --json --out loaders.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np
import pandas as pd
from suite import write_rows  # beside this script

ROOT = pathlib.Path(__file__).resolve().parents[1]
KINDS = ("sessions", "rounds", "questionnaires")
LOADERS = {
    "sessions": "from mjxcoach.imitation.data import load_sessions as load",
    "rounds": "from mjxcoach.teach.data import load_rounds as load",
    "questionnaires": "from mjxcoach.teach.questionnaires import load",
}
# the child resets its peak resident memory after the imports (Linux: /proc/self/clear_refs)
# and reports the peak of the call above what it held before it, in kB
_CHILD = """
import pathlib, time
{imports}
import pandas as pd
def status(field):
    for line in pathlib.Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
pathlib.Path("/proc/self/clear_refs").write_text("5")
before = status("VmRSS")
t = time.perf_counter()
{call}
seconds = time.perf_counter() - t
print(seconds, status("VmHWM") - before)
"""


def _block(kind: str, rng: np.random.Generator) -> pd.DataFrame:
    """A small valid block of ``kind`` (its ids made unique per copy by :func:`write_file`)."""
    from mjxcoach.imitation import data
    from mjxcoach.teach import questionnaires as q
    from mjxcoach.teach.config import GROUPS

    if kind == "sessions":  # 4 children x 2 sessions x 240 s, one teacher action at a time
        n = 4 * 2 * 240
        cols = {"child_id": np.repeat([f"c{i}" for i in range(4)], 480),
                "session_id": np.tile(np.repeat([1, 2], 240), 4), "t": np.tile(np.arange(240), 8)}
        act = rng.integers(0, 6, n)  # 4, 5: no teacher action
        for a, name in enumerate(data.TEACHER_CHANNELS):
            cols[name] = (act == a).astype(int)
        for name in data.OBSERVATIONS:
            cols[name] = (rng.random(n) < 0.2).astype(int)
        cols["robot_name"] = (rng.random(n) < 0.05).astype(int)
        return pd.DataFrame(cols)[list(data.COLUMNS)]
    if kind == "rounds":  # 8 participants (2 per group) x 40 rounds
        rows = []
        for p, group in enumerate(np.repeat(GROUPS, 2)):
            for r in range(1, 41):
                stage = "trial" if r <= 5 else ("evaluation" if r > 35 else "training")
                taught = stage == "training" and group != "random"
                skill = (f"bin{rng.integers(16):02d}" if group == "partition"
                         else f"skill{rng.integers(15):02d}") if taught else ""
                rows.append({"participant": f"p{p}", "group": group, "stage": stage, "round": r,
                             "serve_vx": round(-rng.uniform(0.5, 0.85), 4),
                             "serve_vy": round(rng.uniform(-0.2, 0.2), 4), "skill": skill,
                             "instruction": int(taught and group in GROUPS[2:]),
                             "outcome": int(rng.random() < 0.5)})
        return pd.DataFrame(rows)
    rows = []  # questionnaires: 8 participants, 2 per group
    for p, group in enumerate(np.repeat(GROUPS, 2)):
        rows.append({"participant": f"p{p}", "group": group,
                     **{c: int(rng.integers(0, 101)) for c in q.TLX},
                     **{c: int(rng.integers(1, 6)) for c in q.SUS},
                     **{c: int(rng.integers(0, 8)) for c in q.MDMT_CAPABILITY}})
    return pd.DataFrame(rows)


def write_file(kind: str, megabytes: float, path: pathlib.Path) -> int:
    """A valid ``kind`` file of about ``megabytes`` MB at ``path``; returns its bytes."""
    block = _block(kind, np.random.default_rng(0))
    id_column = "child_id" if kind == "sessions" else "participant"
    one = len(block.to_csv(index=False).encode()) - len(",".join(block.columns)) - 1
    copies = max(1, int(megabytes * 1e6 / one))
    per_write = max(1, 2_000_000 // len(block))  # rows go out in pieces of ~2 M
    with open(path, "w") as f:
        f.write(",".join(block.columns) + "\n")
        for start in range(0, copies, per_write):
            ks = np.arange(start, min(copies, start + per_write))
            piece = pd.concat([block] * len(ks), ignore_index=True)
            piece[id_column] = (piece[id_column].to_numpy(object)
                                + np.repeat([f"_{k}" for k in ks], len(block)))
            piece.to_csv(f, index=False, header=False)
    return path.stat().st_size


def _child(imports: str, call: str) -> tuple[float, int]:
    """(seconds, peak resident kB) of ``call`` in a fresh Python process."""
    code = _CHILD.format(imports=imports, call=call)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    seconds, kb = out.stdout.split()[-2:]
    return float(seconds), int(kb)


def measure(kind: str, path: pathlib.Path) -> dict:
    size = path.stat().st_size
    row = {"kind": kind, "file_mb": round(size / 1e6, 1)}
    raw = {}
    for who, call in (("loader", f"load({str(path)!r})"),
                      ("read_csv", f"pd.read_csv({str(path)!r})")):
        seconds, kb = raw[who] = _child(LOADERS[kind], call)
        extra_mb = max(kb, 0) / 1e3
        row[who] = {"seconds": round(seconds, 2), "mb_per_s": round(size / 1e6 / seconds, 1),
                    "peak_mb": round(extra_mb, 0), "peak_per_file": round(extra_mb * 1e6 / size, 2)}
    row["time_ratio"] = round(raw["loader"][0] / raw["read_csv"][0], 2)  # unrounded times
    row["memory_ratio"] = round(row["loader"]["peak_mb"] / max(row["read_csv"]["peak_mb"], 1), 2)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="20,200", help="file sizes in MB, comma-separated")
    ap.add_argument("--kinds", default=",".join(KINDS), help=f"some of {', '.join(KINDS)}")
    ap.add_argument("--dir", default=None, help="where to write the files (default: a temp dir)")
    ap.add_argument("--json", action="store_true", help="also print JSON lines")
    ap.add_argument("--out", default=None, help="write all rows as JSON to this file")
    args = ap.parse_args(argv)
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown:
        ap.error(f"--kinds: {', '.join(unknown)} unknown; allowed: {', '.join(KINDS)}")
    sizes = [float(s) for s in args.sizes.split(",")]
    rows = []
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        for kind in kinds:
            for mb in sizes:
                path = pathlib.Path(tmp) / f"{kind}_{mb:g}mb.csv"
                t = time.perf_counter()
                write_file(kind, mb, path)
                written = time.perf_counter() - t
                row = measure(kind, path)
                row["write_s"] = round(written, 1)
                rows.append(row)
                lo, rc = row["loader"], row["read_csv"]
                print(f"{kind:15s} {row['file_mb']:7.1f} MB: {lo['seconds']:7.2f} s "
                      f"({lo['mb_per_s']:.1f} MB/s), peak +{lo['peak_mb']:.0f} MB "
                      f"({lo['peak_per_file']:.2f}x the file) | read_csv {rc['seconds']:.2f} s, "
                      f"+{rc['peak_mb']:.0f} MB | x{row['time_ratio']} time, "
                      f"x{row['memory_ratio']} memory", flush=True)
                if args.json:
                    print(json.dumps(row), flush=True)
                path.unlink()
    if args.out:
        write_rows(args.out, {"date": str(datetime.date.today()), "machine":
                              platform.processor() or platform.machine(),
                              "cpus": os.cpu_count(), "rows": rows})
    return rows


if __name__ == "__main__":
    main()
