"""Write ``BENCHMARKS.md`` from the kept rows (``benchmarks/results/<benchmark>.jsonl``).

One table of the latest finished run per benchmark and device, the target and whether it is
met, then what bounds each target not met, the profiles the rows hold (the simulator's kernels
per implementation and batch), how to reproduce every line, and the latest runs that did not
finish; and the short table between the README's ``benchmarks`` markers. Both are this
script's output only: edit the suite or the rows, never the text.

    python benchmarks/report.py            # rewrite BENCHMARKS.md and the README's table
    python benchmarks/report.py --check    # exit 1 where either is not what it writes
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import suite as suite_lib  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
TARGET = ROOT / "BENCHMARKS.md"
README = ROOT / "README.md"
BEGIN, END = "<!-- benchmarks:begin -->", "<!-- benchmarks:end -->"
CLASS_ORDER = {"gpu": 0, "multi": 1, "cpu": 2}
ORDER = {b.name: i for i, b in enumerate(suite_lib.SUITE)}  # the report's order: the suite's

HEADER = """# Benchmarks

Written by `python benchmarks/report.py` from the rows in `benchmarks/results/<benchmark>.jsonl`
(one line per run: commit, device, versions, date, the script's rows); run the suite with
`python benchmarks/run.py --suite cpu|gpu|multi [--only NAME]`, then the report. Every benchmark
runs its competitor in the same process, so each ratio is within one run. Absolute times count
only from a GPU machine: a CPU line gives ratios and figures that are not times, and a target
that is a time is not judged there (—). The suite, its sizes, targets and time limits are
declared in `benchmarks/suite.py`.
"""


def read(results: pathlib.Path = RESULTS) -> list[dict]:
    records = []
    for path in sorted(results.glob("*.jsonl")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if line.strip():
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError as e:
                    raise SystemExit(f"{path}:{n}: not a JSON line ({e.msg})") from None
    return records


def latest(records: list[dict]) -> tuple[dict, dict]:
    """({(benchmark, device): latest ok record}, {(benchmark, device): a later unfinished one})."""
    done, unfinished = {}, {}
    for r in sorted(records, key=lambda r: r["date"]):
        key = (r["benchmark"], r["device"])
        if r["status"] == "ok":
            done[key] = r
            unfinished.pop(key, None)
        else:
            unfinished[key] = r
    return done, unfinished


def _cell(text: str) -> str:
    return text.replace("|", "\\|") if text else ""


def _run_words(r: dict) -> str:
    commit = f"`{r['commit']}`" if r.get("commit") else "commit unknown"
    dirty = {True: ", uncommitted changes", None: ", tree state unknown"}.get(r.get("dirty"), "")
    ref = f", ref `{r['ref']}`" if r.get("ref") else ""
    return f"{r['date'][:10]}, {commit}{dirty}{ref}"


def _met(met) -> str:
    return {True: "**met**", False: "**not met**", None: "—"}[met]


def _ordered(done: dict) -> list[tuple[str, str]]:
    unknown = sorted({k[0] for k in done} - set(ORDER))
    if unknown:
        raise SystemExit(f"rows of benchmarks not in the suite: {', '.join(unknown)}")
    return sorted(done, key=lambda k: (ORDER[k[0]], CLASS_ORDER[done[k]["suite"]], k[1]))


def render_short(records: list[dict]) -> str:
    """The README's table: the latest GPU line of each benchmark (CPU lines are ratios)."""
    done, _ = latest(records)
    out = ["| benchmark | device | ours | met |", "|---|---|---|---|"]
    for key in _ordered(done):
        r = done[key]
        if r["suite"] != "cpu":
            line = suite_lib.BY_NAME[key[0]].line(r["rows"], r["suite"])
            out.append(f"| {key[0]} | {r['device']} | {_cell(line.ours)} | {_met(line.met)} |")
    return "\n".join(out)


def with_short_table(readme: str, records: list[dict]) -> str:
    """``readme`` with the text between its markers replaced by :func:`render_short`."""
    if BEGIN not in readme or END not in readme:
        raise SystemExit(f"README.md lacks the markers {BEGIN} and {END}")
    head, rest = readme.split(BEGIN, 1)
    return head + BEGIN + "\n" + render_short(records) + "\n" + END + rest.split(END, 1)[1]


def _profile(r: dict) -> list[str]:
    bench = suite_lib.BY_NAME[r["benchmark"]]
    return bench.profile(r["rows"], r["suite"]) if bench.profile else []


def render(records: list[dict]) -> str:
    done, unfinished = latest(records)
    keys = _ordered(done)
    out = [HEADER, "## Latest results", "",
           "| benchmark | device | ours | competitor (same run) | ratio | target | met | run |",
           "|---|---|---|---|---|---|---|---|"]
    missed = []
    for key in keys:
        r, bench = done[key], suite_lib.BY_NAME[key[0]]
        line = bench.line(r["rows"], r["suite"])
        if line.met is False:
            missed.append((bench, r))
        out.append(f"| {bench.title} | {r['device']} | {_cell(line.ours)} | "
                   f"{_cell(line.competitor)} | {_cell(line.ratio)} | {_cell(bench.target)} | "
                   f"{_met(line.met)} | {_run_words(r)} |")
    profiles = {key: lines for key in keys if (lines := _profile(done[key]))}
    out += ["", "## What bounds the targets not met", ""]
    for bench, r in missed:
        seen = (" (its kernel profile is under Profiles)"
                if (bench.name, r["device"]) in profiles else "")
        out.append(f"* **{bench.title}** ({r['device']}): "
                   + (bench.limits or "not yet explained") + seen + ".")
    if not missed:
        out.append("Every judged target is met.")
    if profiles:
        out += ["", "## Profiles"]
        for key, lines in profiles.items():
            out += ["", f"**{suite_lib.BY_NAME[key[0]].title}** ({key[1]}, "
                    f"{_run_words(done[key])}):", "", *lines]
    out += ["", "## Reproduce", "",
            "| benchmark | suite | command (what `run.py` runs) | time limit |",
            "|---|---|---|---|"]
    for bench in suite_lib.SUITE:
        for cls in suite_lib.CLASSES:
            if cls in bench.args:
                out.append(f"| {bench.name} | {cls} | `{' '.join(bench.command(cls))}` | "
                           f"{bench.limit_s[cls]} s |")
    noted = [k for k in keys if done[k].get("note")]
    if noted:
        out += ["", "## Notes on these runs", ""]
        for key in noted:
            out.append(f"* **{suite_lib.BY_NAME[key[0]].title}** ({key[1]}): "
                       f"{done[key]['note']}")
    if unfinished:
        out += ["", "## Latest runs that did not finish", ""]
        for key in sorted(unfinished, key=lambda k: (ORDER.get(k[0], 99), k[1])):
            r = unfinished[key]
            kept = ""  # what its script wrote before it stopped, where its line reads it
            bench = suite_lib.BY_NAME[key[0]]
            if r.get("rows") and bench.partial:
                kept = ": " + bench.line(r["rows"], r["suite"]).ours
            out.append(f"* {key[0]} on {r['device']}: {r['status']} ({_run_words(r)}){kept}")
    return "\n".join(out) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare, do not write")
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    records = read(pathlib.Path(args.results))
    texts = {TARGET: render(records), README: with_short_table(README.read_text(), records)}
    if args.check:
        stale = [p.name for p, text in texts.items() if p.read_text() != text]
        if stale:
            raise SystemExit(f"{', '.join(stale)}: not what benchmarks/report.py writes from "
                             "the rows; run `python benchmarks/report.py`")
        return
    for path, text in texts.items():
        path.write_text(text)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
