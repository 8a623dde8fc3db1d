"""The browser coach's page: frames drawn per second during rounds and the pointer-to-screen
latency, in headless Chromium against `train.py coach` on 127.0.0.1 (one machine).

Latency: from a pointer event to the first drawn frame whose physics applied it (the pointer's
command waits for the next control period, the server steps C MuJoCo, the frame comes back over
the websocket and is drawn at the next animation frame). Competitor in the same run: the same
page's own cursor latency (the event to the next drawn frame, what a mallet drawn at the pointer
would get). The frame rate and latency of each round are read back from what the study stored
(the page reports them with the round; the export's ``rounds.csv`` columns ``fps`` and
``latency_ms``): the row's ``per_round`` and its frame-rate figures are those. Usage::

    python benchmarks/coach_latency.py --rounds 6 --out coach.json [--screenshots DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys
import tempfile

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from suite import write_rows  # noqa: E402  (beside this script)

from mjxcoach.teach.coach import driver  # noqa: E402

SETTINGS = ["teach.coach.rest_between_stages_s=0.0", "teach.coach.rest_in_training_s=0.0",
            "teach.coach.serve_delay_s=0.5", "sim.serve.vy=(-0.01,0.01)",
            "teach.coach.min_refresh_hz=0.0"]  # the benchmark measures the rate, never gates


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=6, help="rounds played (a skill variant)")
    ap.add_argument("--screenshots", default=None,
                    help="also save the participant's page (a lesson with its instruction) here")
    ap.add_argument("--out", default=None, help="write the rows as JSON to this file")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    rounds = max(args.rounds, 2)
    settings = [*SETTINGS, f"teach.coach.rounds=(0,1,{rounds - 2},1)"]
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as pw:
        server = driver.Server(pathlib.Path(tmp) / "study", driver.free_port(), "bench",
                               settings)
        browser = pw.chromium.launch(executable_path=driver.chromium(),
                                     args=driver.CHROMIUM_ARGS)
        try:
            p = server.api("/api/participants", {"participant": "B1", "group": "play_to_coach"})
            page = browser.new_page(viewport={"width": 900, "height": 1000})
            page.goto(server.url(p["link"]))
            shot = None
            if args.screenshots:
                out = pathlib.Path(args.screenshots)
                out.mkdir(parents=True, exist_ok=True)

                def shot(page):
                    page.screenshot(path=str(out / "coach_instructions.png"))
            driver.enter(page, at_instructions=shot)
            results = []
            for k in range(rounds):
                s = driver.wait_phase(page, "lesson")
                if args.screenshots and s["status"]["lesson"]["instruction"] and k < 3:
                    page.wait_for_timeout(300)
                    page.screenshot(path=str(pathlib.Path(args.screenshots)
                                             / "coach_instruction.png"))
                _, result = driver.play_round(page)
                results.append(result)
            stats = page.evaluate("coachStats")
            exported = server.api("/api/export", {})
            stored = list(csv.DictReader(open(exported["rounds"])))
        finally:
            browser.close()
            server.kill()
    per_round = [{"round": int(r["round"]), "fps": float(r["fps"]) if r["fps"] else None,
                  "latency_ms": float(r["latency_ms"]) if r["latency_ms"] else None}
                 for r in stored]
    fps = [r["fps"] for r in per_round if r["fps"] is not None]
    if len(fps) < len(per_round):
        raise RuntimeError(f"{len(per_round) - len(fps)} of {len(per_round)} rounds were "
                           "stored without the page's frame rate")
    lat = np.asarray(stats["latencies"])
    cur = np.asarray(stats["cursorLatencies"])
    row = {"rounds": rounds, "hits": sum(r["hit"] for r in results),
           "goals": sum(r["goal"] for r in results),
           "fps_min_round": round(float(min(fps)), 1),
           "fps_median": round(float(np.median(fps)), 1),
           "latency_ms_p50": round(float(np.percentile(lat, 50)), 1),
           "latency_ms_p95": round(float(np.percentile(lat, 95)), 1),
           "latency_samples": len(lat),
           "cursor_ms_p50": round(float(np.percentile(cur, 50)), 1),
           "cursor_ms_p95": round(float(np.percentile(cur, 95)), 1),
           "per_round": per_round}
    print(json.dumps(row, indent=2))
    if args.out:
        write_rows(args.out, {"rows": [row]})
    return row


if __name__ == "__main__":
    main()
