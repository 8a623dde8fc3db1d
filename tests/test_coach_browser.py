"""The browser coach in a real headless Chromium (Debian's package), driven by Playwright
against `train.py coach` on 127.0.0.1: synthetic pointer moves strike the served puck, the
server is killed with SIGKILL mid-study and restarted, the participant resumes, and the export
holds what the page saw (one test: one server start and one page less); and the table's physics
as the page shows it (the mallet stops at the centre line, the robot is drawn where the
simulation has it)."""

import csv
import signal

import numpy as np
import pytest

from mjxcoach.teach.coach import driver

playwright = pytest.importorskip("playwright.sync_api")
CHROMIUM = driver.chromium()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(CHROMIUM is None, reason="needs chromium")]
TOKEN = "test-token"
# a short pilot: straight serves (so a scripted pointer can aim), no rests, a short serve delay
SETTINGS = ["teach.coach.rounds=(1,2,2,2)", "teach.coach.rest_between_stages_s=0.0",
            "teach.coach.rest_in_training_s=0.0", "teach.coach.serve_delay_s=0.2",
            "sim.serve.vy=(-0.01,0.01)", "sim.serve.speed_x=(0.6,0.7)"]


@pytest.fixture(scope="module")
def browser():
    with playwright.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=driver.CHROMIUM_ARGS)
        yield b
        b.close()


def _open(browser, server, link):
    page = browser.new_page(viewport={"width": 900, "height": 1000})
    page.goto(server.url(link))
    return page


def test_a_protocol_played_in_chromium_survives_a_killed_server_and_exports_as_played(
        browser, tmp_path):
    """A short protocol, played with synthetic pointer moves: the served puck moves, hits
    register, a goal counts. Mid-protocol the server is killed (SIGKILL) with a round in
    flight; restarted, it offers the participant's page (which reconnects by itself) that same
    round, with every committed round kept. Then the questionnaires; the export holds exactly
    what the page saw."""
    from mjxcoach.teach import data, questionnaires
    from mjxcoach.teach.coach import store

    study, port = tmp_path / "study", driver.free_port()
    server = driver.Server(study, port, TOKEN, SETTINGS)
    try:
        p = server.api("/api/participants", {"participant": "P01", "group": "partition"})
        page = _open(browser, server, p["link"])
        driver.wait_phase(page, "instructions")
        page.click("#start")
        played = [driver.play_round(page) for _ in range(3)]
        lesson = driver.wait_phase(page, "lesson")["status"]["lesson"]
        page.click("#ready")  # round 4 in flight when the server dies
        driver.wait_phase(page, "playing")
        server.kill(signal.SIGKILL)
        assert [r["round"] for r in store.Store(study).rounds("P01")] == [1, 2, 3]
        server = driver.Server(study, port, TOKEN, SETTINGS)
        resumed = driver.wait(page, lambda s: s["status"]["phase"] == "lesson"
                              and s["status"]["played"] == 3, timeout=60)["status"]["lesson"]
        assert resumed == lesson
        played += [driver.play_round(page) for _ in range(4)]
        # the served puck moves toward the participant; hits register; a goal counts
        first, serve_x = played[0][0], driver.state(page)["table"]["serve_x"]
        assert abs(first[0][0] - serve_x) < 0.05 and min(x for x, _ in first) < serve_x - 0.5
        assert any(r["hit"] for _, r in played) and any(r["goal"] for _, r in played), [
            r for _, r in played]
        driver.wait_phase(page, "questionnaire")
        for name in questionnaires.SUS + questionnaires.MDMT_CAPABILITY:
            page.check(f"input[name={name}][value='3']")
        page.fill("#tlx_effort", "70")  # a range input
        page.click("#answers button[type=submit]")
        driver.wait_phase(page, "done")
        errors = page.evaluate("coachStats.errors")
        assert errors == [], errors
        # the experimenter's page lists the participant live and exports the study
        desk = browser.new_page()
        desk.goto(server.url(f"/experimenter?token={TOKEN}"))
        desk.wait_for_selector("#people tr:has-text('P01'):has-text('7 / 7')")
        assert "done" in desk.inner_text("#people") and "partition" in desk.inner_text("#people")
        desk.click("#export")
        desk.wait_for_selector("#note:has-text('rounds.csv')")
        exported = server.api("/api/export", {})
    finally:
        server.kill()
    rows = list(csv.DictReader(open(exported["rounds"])))
    assert [int(r["round"]) for r in rows] == [r["round"] for _, r in played] == list(range(1, 8))
    assert [int(r["outcome"]) for r in rows] == [int(r["goal"]) for _, r in played]
    assert [r["stage"] for r in rows] == ["practice"] + ["trial"] * 2 + ["training"] * 2 + [
        "evaluation"] * 2
    assert all(r["skill"].startswith("bin") for r in rows if r["stage"] == "training")
    for r, (_, result) in zip(rows, played):  # a hit puck has a strike; an unhit one none
        assert (r["strike_speed"] != "") == result["hit"]
    assert all(len(store.Store(study).trajectory("P01", int(r["round"]))) > 10 for r in rows)
    answers = list(csv.DictReader(open(exported["answers"])))
    assert len(answers) == 1 and answers[0]["tlx_effort"] == "70" and answers[0]["sus_1"] == "3"
    assert list(answers[0]) == list(questionnaires.COLUMNS)
    assert set(rows[0]) >= set(data.ROUND_COLUMNS)


def test_the_mallet_stops_at_the_centre_line_and_the_robot_is_drawn_where_the_sim_has_it(
        browser, tmp_path):
    """The pointer held deep in the robot's half leaves the participant's mallet at the centre
    line (the server's 240 Hz record of the round and the frames the page got); the page draws
    the robot's mallet where the simulation has it, it and its arm clear of the goal box."""
    from mjxcoach.config import get_config
    from mjxcoach.sim import mjcf
    from mjxcoach.teach.coach import store

    sim = get_config("quick", SETTINGS).sim
    study = tmp_path / "study"
    server = driver.Server(study, driver.free_port(), TOKEN, SETTINGS)
    try:
        p = server.api("/api/participants", {"participant": "P02", "group": "random"})
        page = _open(browser, server, p["link"])
        driver.wait_phase(page, "instructions")
        page.click("#start")
        table = driver.wait_phase(page, "lesson")["table"]
        page.click("#ready")
        driver.wait_phase(page, "playing")
        target = (0.45, 0.25)  # the robot's half, off the served puck's line
        frames, drawn = [], []
        while page.evaluate("coachStats.results.length") == 0:
            dx = 0.05 * (len(frames) % 3)  # keep the pointer moving in that half
            page.mouse.move(*page.evaluate(f"coachToScreen({target[0] + dx}, {target[1]})"))
            s = page.evaluate("({frame: coachState().frame, robot: coachStats.robot})")
            if s["frame"] is not None:
                frames.append(s["frame"])
                drawn.append(s["robot"])
        errors = page.evaluate("coachStats.errors")
    finally:
        server.kill()
    assert errors == [], errors
    # the round as the server recorded it: (t, puck x, y, hand x, y) at 240 Hz
    record = np.array(store.Store(study).trajectory("P02", 1))
    t, hand = record[:, 0], record[:, 3:]
    assert t[-1] > 1.0  # the served puck went by the mallet to the participant's end
    assert hand[:, 0].max() <= sim.hand.max_x + 0.006, hand[:, 0].max()
    late = t > t[-1] - 0.5  # at 3 m/s the mallet reaches the line in a quarter of a second
    np.testing.assert_allclose(hand[late], np.tile([sim.hand.max_x, target[1]],
                                                   (late.sum(), 1)), atol=0.005)
    assert frames and max(f["hand"][0] for f in frames) <= sim.hand.max_x + 0.006
    assert not any(f["hit"] for f in frames)  # the puck went by: nothing reached past the line
    # the robot's mallet: the sim's place for it, in every frame and where the page drew it
    coach = np.array(mjcf.coach_mallet_xy(sim))  # frames round to 10 um
    seen = np.array([table["coach_mallet"]] + [f["coach"] for f in frames]
                    + [d["mallet"] for d in drawn if d])
    assert len(seen) > len(frames) and np.abs(seen - coach).max() < 1e-5, seen
    (gx, gy), (sx, sy) = sim.goal.center, sim.goal.size
    r = sim.table.mallet_radius
    # the arm runs straight from the mallet to past the far end: the band it sweeps is behind
    # the goal box or beside it
    for d in filter(None, drawn):
        (ax, ay), (mx, my) = d["arm"]
        assert ay == my and ax > sim.table.length / 2 and mx == d["mallet"][0]
        assert mx - r >= gx + sx / 2 or abs(my - gy) >= sy / 2 + r
