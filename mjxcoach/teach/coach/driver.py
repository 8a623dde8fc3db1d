"""A scripted participant for the browser coach: starts ``train.py coach`` on 127.0.0.1 and
plays the participant's page in a real browser (Playwright driving Chromium) with synthetic
pointer moves. The browser tests and the frame-rate and latency benchmark use it; a lab can use
it to check a setup before the first participant (``pip install playwright``; any Chromium).

The pointer waits on the puck's line, a little ahead of the participant's end, and once the
puck comes close drives through it toward the goal centre: with straight serves
(``sim.serve.vy`` near 0) most rounds are hit and many score.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import time
import urllib.request

ROOT = pathlib.Path(__file__).resolve().parents[3]
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def chromium() -> str | None:
    """Path of a Chromium on this machine (Debian's package), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``train.py coach`` in a subprocess on 127.0.0.1:``port``."""

    def __init__(self, study_dir, port: int, token: str, settings=(), timeout: float = 120.0,
                 pass_token: bool = True):
        """``pass_token``: give the server ``token`` with ``--token`` (else it uses the
        study's; ``token`` is still what :meth:`api` sends)."""
        self.port, self.token = port, token
        argv = [sys.executable, "-c", "import sys; from mjxcoach.cli import main; "
                "sys.exit(main(sys.argv[1:]))", "coach", "--study-dir", str(study_dir),
                "--port", str(port), *(("--token", token) if pass_token else ())]
        for s in settings:
            argv += ["--set", s]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(ROOT), os.environ.get("PYTHONPATH", "")]))
        import jax  # noqa: PLC0415

        if jax.config.jax_compilation_cache_dir:  # the caller's compilation cache, shared
            env["JAX_COMPILATION_CACHE_DIR"] = str(jax.config.jax_compilation_cache_dir)
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=env)
        deadline = time.time() + timeout
        while True:
            try:
                self.api("/api/participants")
                return
            except OSError:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"the coach server exited:\n{self.proc.stdout.read()}"
                                       ) from None
                if time.time() > deadline:
                    self.kill()
                    raise RuntimeError("the coach server did not start") from None
                time.sleep(0.3)

    def api(self, path: str, body=None):
        req = urllib.request.Request(
            f"http://127.0.0.1:{self.port}{path}",
            data=None if body is None else json.dumps(body).encode(),
            headers={"Authorization": f"Bearer {self.token}"},
            method="GET" if body is None else "POST")
        with urllib.request.urlopen(req, timeout=60) as r:
            return json.loads(r.read())

    def url(self, link: str) -> str:
        return f"http://127.0.0.1:{self.port}{link}"

    def kill(self, sig=None) -> str:
        """Stop the server (SIGKILL, or ``sig``); returns what it printed."""
        if self.proc.poll() is None:
            if sig is None:
                self.proc.kill()
            else:
                self.proc.send_signal(sig)
        out, _ = self.proc.communicate(timeout=60)
        return out or ""


def state(page) -> dict:
    """The page's status, latest frame and table (``coachState()``)."""
    return page.evaluate("coachState()")


def wait(page, predicate, timeout: float = 30.0) -> dict:
    deadline = time.time() + timeout
    while time.time() < deadline:
        s = state(page)
        if s["status"] and predicate(s):
            return s
        time.sleep(0.02)
    raise TimeoutError(f"timed out; last state {json.dumps(state(page))[:400]}")


def wait_phase(page, phase: str, timeout: float = 30.0) -> dict:
    return wait(page, lambda s: s["status"]["phase"] == phase, timeout)


DEMOGRAPHICS = {"gender": "prefer not to say", "handedness": "right", "hand_used": "left",
                "air_hockey_experience": "never"}


def enter(page, age: int = 30, demographics=None, timeout: float = 30.0,
          at_instructions=None) -> dict:
    """Take the participant's page from consent to the first round: consent, demographics
    (``DEMOGRAPHICS``), the instructions' comprehension check answered right, the device
    check. ``at_instructions(page)`` is called when the instructions show (a screenshot).
    Returns the page's state at the first lesson."""
    from mjxcoach.teach.coach import entry  # noqa: PLC0415

    wait_phase(page, "consent", timeout)
    page.check("#agree")
    page.click("#consent")
    wait_phase(page, "demographics", timeout)
    page.fill("input[name=age]", str(age))
    for key, value in (demographics or DEMOGRAPHICS).items():
        page.check(f"input[name={key}][value='{value}']")
    page.click("#demographics button[type=submit]")
    wait_phase(page, "instructions", timeout)
    if at_instructions is not None:
        at_instructions(page)
    for key, _, choices, right in entry.COMPREHENSION:
        page.check(f"input[name={key}][value='{choices[right]}']")
    page.click("#start")
    wait_phase(page, "device", timeout)
    page.mouse.move(300, 300)
    page.mouse.move(310, 320)
    page.click("#check")
    return wait_phase(page, "lesson", timeout)


def play_round(page, timeout: float = 15.0):
    """Click Serve and play the round with the scripted pointer. Returns (puck positions seen,
    the page's ``result`` message)."""
    s = wait_phase(page, "lesson")
    number = s["status"]["lesson"]["round"]
    table = s["table"]
    seen = page.evaluate("coachStats.results.length")
    wait_x = -table["length"] / 2 + 0.25
    gx, gy = table["goal_center"]
    page.click("#ready")
    pucks = []
    deadline = time.time() + timeout
    while page.evaluate("coachStats.results.length") == seen:
        if time.time() > deadline:
            raise TimeoutError(f"round {number} did not end")
        frame = state(page)["frame"]
        if frame is None:
            continue
        px, py = frame["puck"]
        pucks.append((px, py))
        if px > wait_x + 0.12 and not frame["hit"]:
            target = (wait_x, py)
        else:  # through the puck toward the goal
            dx, dy = gx - px, gy - py
            n = max((dx * dx + dy * dy) ** 0.5, 1e-6)
            target = (px + 0.2 * dx / n, py + 0.2 * dy / n)
        page.mouse.move(*page.evaluate(f"coachToScreen({target[0]}, {target[1]})"))
        time.sleep(0.008)
    result = page.evaluate("coachStats.results")[-1]
    if result["round"] != number:
        raise RuntimeError(f"played round {number} but the page reports {result['round']}")
    return pucks, result
