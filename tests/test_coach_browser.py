"""The browser coach in a real headless Chromium (Debian's package), driven by Playwright
against `train.py coach` on 127.0.0.1: consent, demographics, the comprehension check and the
device check, then synthetic pointer moves strike the served puck, the server is killed with
SIGKILL mid-study and restarted, the participant resumes, the questionnaires refuse an
untouched TLX slider, the completion code is shown, and the export holds what the page saw
(one test: one server start and one page less); and the table's physics as the page shows
it (the mallet stops at the centre line, the robot is drawn where the simulation has it, a
puck sent at the robot's mallet bounces off it)."""

import csv
import json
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
            "sim.serve.vy=(-0.01,0.01)", "sim.serve.speed_x=(0.6,0.7)",
            # the device check's threshold: low, so a loaded test machine's headless page passes
            "teach.coach.min_refresh_hz=20.0", "teach.coach.completion_code=TESTCODE"]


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
        page = _open(browser, server, p["link"] + "?PROLIFIC_PID=5f0c0ffee")
        first = driver.enter(page)  # consent -> demographics -> instructions -> device check
        assert first["status"]["lesson"]["round"] == 1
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
        page.evaluate("window.dispatchEvent(new Event('blur'))")  # the window lost focus
        page.evaluate("window.dispatchEvent(new Event('focus'))")
        played += [driver.play_round(page) for _ in range(4)]
        # the served puck moves toward the participant; hits register; a goal counts
        first, serve_x = played[0][0], driver.state(page)["table"]["serve_x"]
        assert abs(first[0][0] - serve_x) < 0.05 and min(x for x, _ in first) < serve_x - 0.5
        assert any(r["hit"] for _, r in played) and any(r["goal"] for _, r in played), [
            r for _, r in played]
        driver.wait_phase(page, "questionnaire")
        for name in questionnaires.SUS + questionnaires.EXPERIENCE:
            page.check(f"input[name={name}][value='3']")
        for name in questionnaires.MDMT_CAPABILITY[:-1]:
            page.check(f"input[name={name}][value='3']")
        page.check("input[name=mdmt_meticulous][value='does_not_fit']")
        for name in questionnaires.TLX[:-1]:  # every slider moved but the last
            page.fill(f"#{name}", "70")
        page.click("#answers button[type=submit]")
        refused = page.inner_text("#missing")
        assert "Frustration" in refused and "tlx_" not in refused, refused
        assert driver.state(page)["status"]["phase"] == "questionnaire"
        # the server refuses it too (a page that sent the untouched slider anyway)
        answers = {n: 70 for n in questionnaires.TLX[:-1]} | {"tlx_frustration": None}
        answers |= {n: 3 for n in questionnaires.SUS + questionnaires.EXPERIENCE}
        answers |= {n: 3 for n in questionnaires.MDMT_CAPABILITY}
        page.evaluate(f"send({{type: 'answers', answers: {json.dumps(answers)}}})")
        driver.wait(page, lambda s: page.evaluate("coachStats.errors.length") > 0)
        assert page.evaluate("coachStats.errors") == [
            "please answer every question: Frustration is not answered"]
        page.evaluate("coachStats.errors = []")
        assert page.inner_text("#tlx_frustration_value") == "not answered"
        assert page.inner_text("#tlx_effort_value") == "70"
        page.fill("#tlx_frustration", "25")
        page.fill("#open_improve", "more rounds")
        page.click("#answers button[type=submit]")
        driver.wait_phase(page, "done")
        page.wait_for_selector("#completion-code")
        assert page.inner_text("#completion-code") == "TESTCODE"
        errors = page.evaluate("coachStats.errors")
        assert errors == [], errors
        # the experimenter's page lists the participant live and exports the study
        desk = browser.new_page()
        desk.goto(server.url(f"/experimenter?token={TOKEN}"))
        desk.wait_for_selector("#people tr:has-text('P01'):has-text('7 / 7')")
        people_text = desk.inner_text("#people")
        assert "done" in people_text and "partition" in people_text
        assert "complete (5f0c0ffee)" in people_text
        desk.click("#export")
        desk.wait_for_selector("#note:has-text('rounds.csv')")
        exported = server.api("/api/export", {})
        # an experimenter page whose token the server no longer takes says so in words
        desk.route("**/api/participants", lambda route: route.continue_(
            headers={**route.request.headers, "authorization": "Bearer stale"}))
        desk.wait_for_selector("#note:has-text('no longer accepted')")
    finally:
        server.kill()
    people = list(csv.DictReader(open(exported["participants"])))
    assert [(q["participant"], q["status"], q["external_id"], q["hand_used"],
             q["non_dominant_hand"], q["completion_code"]) for q in people] == [
        ("P01", "complete", "5f0c0ffee", "left", "1", "TESTCODE")]
    assert float(people[0]["refresh_hz"]) >= 20 and people[0]["pointer"] == "mouse"
    rows = list(csv.DictReader(open(exported["rounds"])))
    assert [int(r["round"]) for r in rows] == [r["round"] for _, r in played] == list(range(1, 8))
    assert [int(r["outcome"]) for r in rows] == [int(r["goal"]) for _, r in played]
    assert [r["stage"] for r in rows] == ["practice"] + ["trial"] * 2 + ["training"] * 2 + [
        "evaluation"] * 2
    assert all(r["skill"].startswith("bin") for r in rows if r["stage"] == "training")
    for r, (_, result) in zip(rows, played):  # a hit puck has a strike; an unhit one none
        assert (r["strike_speed"] != "") == result["hit"]
    assert all(len(store.Store(study).trajectory("P01", int(r["round"]))) > 10 for r in rows)
    assert all(float(r["fps"]) > 0 for r in rows)  # the page's frame rate, stored per round
    assert int(rows[3]["focus_lost"]) >= 1  # the blur before round 4, stored with it
    events = list(csv.DictReader(open(exported["events"])))
    assert ("P01", "4", "blur") in [(e["participant"], e["round"], e["event"]) for e in events]
    answers = list(csv.DictReader(open(exported["answers"])))
    assert len(answers) == 1 and answers[0]["tlx_effort"] == "70" and answers[0]["sus_1"] == "3"
    assert answers[0]["tlx_frustration"] == "25" and answers[0]["open_improve"] == "more rounds"
    assert answers[0]["mdmt_meticulous"] == "does_not_fit"
    assert list(answers[0]) == list(questionnaires.EXPORT_COLUMNS)
    assert set(rows[0]) >= set(data.ROUND_COLUMNS)


# serves straight down the table's long axis, and the goal off that axis (beside the robot's
# mallet), so a puck returned straight up the table reaches the robot's mallet face on
# without crossing the goal first
ON_AXIS = ["sim.serve.vy=(0.0,0.0)", "sim.goal.center=(0.4,-0.2)", "sim.goal.size=(0.2,0.2)"]


def test_the_mallet_stops_at_the_centre_line_and_the_robot_is_drawn_where_the_sim_has_it(
        browser, tmp_path):
    """Round 1: the pointer held deep in the robot's half leaves the participant's mallet at the
    centre line (the server's 240 Hz record of the round and the frames the page got); the page
    draws the robot's mallet where the simulation has it, it and its arm clear of the goal box.
    Round 2: the mallet held still on the serve's line returns the puck straight up the table
    at the robot's mallet, and the puck bounces off it (it turns back where it touches the
    robot's mallet, short of the end wall)."""
    from mjxcoach.config import get_config
    from mjxcoach.sim import mjcf
    from mjxcoach.teach.coach import store

    settings = SETTINGS + ON_AXIS
    sim = get_config("quick", settings).sim
    study = tmp_path / "study"
    server = driver.Server(study, driver.free_port(), TOKEN, settings)
    try:
        p = server.api("/api/participants", {"participant": "P02", "group": "random"})
        page = _open(browser, server, p["link"])
        table = driver.enter(page)["table"]  # consent -> ... -> device check -> first lesson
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
        # round 2: the mallet held still on the serve's line, so the puck meets it face on and
        # goes back up the table on the line it came along
        driver.wait_phase(page, "lesson")
        page.click("#ready")
        hold = page.evaluate("coachToScreen(-0.45, 0.0)")
        while page.evaluate("coachStats.results.length") == 1:
            page.mouse.move(*hold)
        returned = page.evaluate("coachStats.results")[-1]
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
    # round 2: hit once, no goal; the puck came up the table's axis to the robot's mallet and
    # turned back where the two touch (centres r_puck + r_mallet apart), short of the end wall
    assert returned["round"] == 2 and returned["hit"] and not returned["goal"], returned
    record = np.array(store.Store(study).trajectory("P02", 2))
    puck = record[:, 1:3]
    far = int(np.argmax(puck[:, 0]))
    assert abs(puck[far, 1] - coach[1]) < 0.01, puck[far]  # it met the mallet face on
    gap = np.hypot(*(puck[far] - coach)) - r - sim.table.puck_radius  # 0: touching
    assert -0.006 < gap < 0.006, (puck[far], gap)
    assert puck[far, 0] < sim.table.length / 2 - sim.table.puck_radius - 0.1  # not the end wall
    assert far < len(puck) - 24 and puck[-1, 0] < puck[far, 0] - 0.1  # and came back
