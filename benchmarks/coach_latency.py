"""The browser coach's page: frames drawn per second during rounds and the pointer-to-screen
latency, in headless Chromium against `train.py coach` on 127.0.0.1 (one machine).

Latency: from a pointer event to the first drawn frame whose physics applied it (the pointer's
command waits for the next control period, the server steps C MuJoCo, the frame comes back over
the websocket and is drawn at the next animation frame). Competitor in the same run: the same
page's own cursor latency (the event to the next drawn frame, what a mallet drawn at the pointer
would get). Usage::

    python benchmarks/coach_latency.py --rounds 6 --out coach.json [--screenshots DIR]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from suite import write_rows  # noqa: E402  (beside this script)

from mjxcoach.teach.coach import driver  # noqa: E402

SETTINGS = ["teach.coach.rest_between_stages_s=0.0", "teach.coach.rest_in_training_s=0.0",
            "teach.coach.serve_delay_s=0.5", "sim.serve.vy=(-0.01,0.01)"]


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
            driver.wait_phase(page, "instructions")
            if args.screenshots:
                out = pathlib.Path(args.screenshots)
                out.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out / "coach_instructions.png"))
            page.click("#start")
            fps, results = [], []
            for k in range(rounds):
                s = driver.wait_phase(page, "lesson")
                if args.screenshots and s["status"]["lesson"]["instruction"] and k < 3:
                    page.wait_for_timeout(300)
                    page.screenshot(path=str(pathlib.Path(args.screenshots)
                                             / "coach_instruction.png"))
                page.evaluate("coachStats.drawTimes = []")
                _, result = driver.play_round(page)
                results.append(result)
                times = np.asarray(page.evaluate("coachStats.drawTimes"))
                if len(times) > 10:
                    fps.append(1000.0 * (len(times) - 1) / (times[-1] - times[0]))
            stats = page.evaluate("coachStats")
        finally:
            browser.close()
            server.kill()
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
           "cursor_ms_p95": round(float(np.percentile(cur, 95)), 1)}
    print(json.dumps(row, indent=2))
    if args.out:
        write_rows(args.out, {"rows": [row]})
    return row


if __name__ == "__main__":
    main()
