"""The browser coach in a real headless Chromium (Debian's package), driven by Playwright
against `train.py coach` on 127.0.0.1: synthetic pointer moves strike the served puck, the
server is killed with SIGKILL mid-study and restarted, the participant resumes, and the export
holds what the page saw (one test: one server start and one page less)."""

import csv
import signal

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
