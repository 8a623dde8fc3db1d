"""The browser coach without a browser: the protocol plan, the teacher's replay, the database
and its export (read back by the study's own loaders), and the validation of page messages
(Starlette's test client over the real app)."""

import json

import numpy as np
import pytest

from mjxcoach.config import get_config
from mjxcoach.skills.library import synthetic_library
from mjxcoach.teach import data, questionnaires
from mjxcoach.teach.coach import session as session_lib
from mjxcoach.teach.coach import store as store_lib
from mjxcoach.teach.config import GROUPS

pytest.importorskip("starlette")


@pytest.fixture(scope="module")
def setup():
    config = get_config("quick", ["teach.coach.rounds=(1,3,6,3)"])
    library = synthetic_library(config.sim, 6)
    return config, library, session_lib.Teaching(config, library)


def _play(session, rng, n=None):  # noqa: D103 - up to n rounds with random outcomes
    rows = []
    while (lesson := session.lesson()) is not None and (n is None or len(rows) < n):
        outcome = bool(rng.random() < 0.5)
        rows.append({"participant": "p", "round": lesson.round, "stage": lesson.stage,
                     "serve_vx": lesson.serve[0], "serve_vy": lesson.serve[1],
                     "skill": lesson.skill, "outcome": int(outcome), "lesson": lesson})
        session.record(lesson, outcome)
    return rows


def test_the_paper_plan_has_its_rounds_and_rests():
    plan = session_lib.plan_from_config(get_config("paper").teach)
    assert plan.num_rounds == 185
    assert [plan.stages.count(s) for s in ("practice", "trial", "training", "evaluation")] == [
        5, 30, 100, 50]
    # 5 min before trial, training, evaluation; 2 min half way through training
    assert plan.rests == {5: 300.0, 35: 300.0, 135: 300.0, 85: 120.0}


def test_a_replayed_session_continues_as_the_original(setup):
    config, library, teaching = setup
    rng = np.random.default_rng(0)
    for group in GROUPS:
        plan = session_lib.plan_from_config(config.teach)
        original = session_lib.Session(teaching, plan, group, seed=7)
        rows = _play(original, rng, n=7)
        rest = _play(original, np.random.default_rng(1))
        again = session_lib.Session(teaching, plan, group, seed=7)
        again.replay(rows)
        assert [r["lesson"] for r in _play(again, np.random.default_rng(1))] == [
            r["lesson"] for r in rest]
        training = [r["lesson"] for r in rows + rest if r["stage"] == "training"]
        if group in ("random_skill", "play_to_coach"):  # the skill's serve and its s_h shown
            for lesson in training:
                np.testing.assert_allclose(lesson.serve, np.asarray(library.s0)[lesson.arm, 2:],
                                           atol=1e-6)
                np.testing.assert_allclose(lesson.hitting_state,
                                           np.asarray(library.s_h)[lesson.arm], atol=1e-6)
                assert lesson.instruction and lesson.skill == f"skill{lesson.arm:02d}"
        else:
            assert all(not lesson.instruction and lesson.hitting_state is None
                       for lesson in training)
            prefix = "bin" if group == "partition" else ""
            assert all(lesson.skill.startswith(prefix) and (lesson.arm >= 0) == bool(prefix)
                       for lesson in training)
    tampered = [dict(r) for r in rows]
    tampered[3]["serve_vx"] += 0.1
    with pytest.raises(ValueError, match="round 4 is not the lesson"):
        session_lib.Session(teaching, plan, GROUPS[-1], seed=7).replay(tampered)


def _rows(path) -> list[dict]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _commit_session(store, teaching, plan, name, group, seed, rng, stop_after=None):
    """Play a session with random outcomes into ``store``; returns the committed samples by
    round (each round's trajectory: two samples, the second with its round number in it)."""
    store.add_participant(name, group, seed)
    s = session_lib.Session(teaching, plan, group, seed)
    samples = {}
    for r in _play(s, rng, stop_after):
        lesson = r["lesson"]
        row = {"participant": name, "group": group, "stage": lesson.stage,
               "round": lesson.round, "serve_vx": lesson.serve[0],
               "serve_vy": lesson.serve[1], "skill": lesson.skill,
               "instruction": int(lesson.instruction), "outcome": r["outcome"],
               "strike_angle": 0.25 if r["outcome"] else None,
               "strike_speed": 1.5 if r["outcome"] else None, "arm": lesson.arm}
        samples[lesson.round] = [[0.0, 0.1, 0.0, -0.6, 0.0],
                                 [0.02, 0.1, 0.01 * lesson.round, -0.59, 0.0]]
        store.commit_round(row, samples[lesson.round],
                           {"fps": 60.0 - lesson.round, "latency_ms": 20.0 + lesson.round,
                            "focus_lost": lesson.round % 2})
    return samples


ANSWERS = {**{c: 50 for c in questionnaires.TLX}, **{c: 3 for c in questionnaires.SUS},
           **{c: 5 for c in questionnaires.MDMT_CAPABILITY},
           **{c: 4 for c in questionnaires.EXPERIENCE}, "open_improve": "more, \"quoted\"\nlines"}


def test_export_with_an_aborted_participant_is_analysed_without_them(setup, tmp_path, caplog):
    """Two complete participants per group and one aborted during training (no evaluation
    rounds): every file of the export reads back as committed (the rounds through the
    study's own loader, the trajectories with their documented columns, the database copy
    on its own), and `train.py study --data` analyses the eight, naming the ninth in one
    line."""
    import sqlite3

    from mjxcoach.cli import main

    config, _, teaching = setup
    store = store_lib.Store(tmp_path / "study")
    plan = session_lib.plan_from_config(config.teach)
    rng = np.random.default_rng(3)
    committed = {}
    for i, group in enumerate(GROUPS * 2):
        name = f"P{i:02d}"
        committed[name] = _commit_session(store, teaching, plan, name, group, i + 10, rng)
        answers = dict(ANSWERS, mdmt_meticulous="does_not_fit") if i == 0 else ANSWERS
        store.set_answers(name, questionnaires.check_answers(answers, group), "CODE1")
    committed["Q09"] = _commit_session(store, teaching, plan, "Q09", "random", 99, rng,
                                       stop_after=5)  # 1 practice, 3 trial, 1 training
    store.set_participant("Q09", answers=questionnaires.check_answers(ANSWERS, "random"))
    store.set_status("Q09", "aborted")  # answered (at the end, say), then taken out
    with pytest.raises(store_lib.StoreError, match="already exists"):
        store.add_participant("P00", "random", 1)
    files = store_lib.export(store, tmp_path / "export", plan.num_rounds)
    played = sum(len(v) for v in committed.values())

    rows = list(_rows(files.rounds))
    assert list(rows[0]) == list(store_lib.EXPORT_ROUND_COLUMNS) and len(rows) == played
    assert {r["status"] for r in rows if r["participant"] == "Q09"} == {"aborted"}
    assert {r["status"] for r in rows if r["participant"] != "Q09"} == {"complete"}
    for r in rows:  # the strike is kept (empty when unhit), the page's figures per round
        assert (r["strike_angle"], r["strike_speed"]) == (
            ("0.25", "1.5") if r["outcome"] == "1" else ("", ""))
        n = int(r["round"])
        assert (float(r["fps"]), float(r["latency_ms"]), int(r["focus_lost"])) == (
            60 - n, 20 + n, n % 2)
    traj = list(_rows(files.trajectories))
    assert tuple(traj[0]) == store_lib.TRAJECTORY_COLUMNS == (
        "participant", "round", "t", "puck_x", "puck_y", "mallet_x", "mallet_y")
    back = {}
    for r in traj:
        back.setdefault(r["participant"], {}).setdefault(int(r["round"]), []).append(
            [float(r[c]) for c in store_lib.TRAJECTORY_COLUMNS[2:]])
    assert back == committed
    people = {r["participant"]: r for r in _rows(files.participants)}
    assert people["Q09"]["status"] == "aborted" and people["Q09"]["complete"] == "0"
    assert people["Q09"]["rounds_played"] == "5" and people["P03"]["complete"] == "1"
    assert people["P03"]["completion_code"] == "CODE1"
    with sqlite3.connect(files.database) as copy:  # the copy alone, one file
        assert copy.execute("SELECT COUNT(*) FROM rounds").fetchone()[0] == played
    assert not files.database.with_name("study.sqlite-wal").exists()
    with pytest.raises(data.DataError, match="'Q09' has no evaluation rounds"):
        data.load_rounds(files.rounds)  # the strict loader keeps everyone
    loaded = questionnaires.load(files.answers)
    assert len(loaded) == 9 and np.isnan(loaded["mdmt_meticulous"][0])
    assert questionnaires.score(loaded)["mdmt_capability"].tolist() == [5.0] * 9

    caplog.set_level("WARNING")
    run = tmp_path / "run"
    assert main(["study", "--data", str(files.rounds), "--questionnaires", str(files.answers),
                 "--run-dir", str(run)]) == 0
    lines = [r.getMessage() for r in caplog.records if "left out" in r.getMessage()]
    assert len(lines) == 1 and "'Q09'" in lines[0] and "aborted" in lines[0], lines
    analysed = list(_rows(run / "participants.csv"))
    assert sorted(r["participant"] for r in analysed) == sorted(committed.keys() - {"Q09"})
    assert "Q09: aborted; no evaluation rounds" in (run / "report.md").read_text()
    answered = _rows(run / "questionnaires.csv")  # Q09's answers left out with Q09
    assert sorted(r["participant"] for r in answered) == sorted(committed.keys() - {"Q09"})
    with pytest.raises(data.DataError, match="'Q09' has no evaluation"):
        data.load_study_rounds(files.rounds, keep_incomplete=True)


@pytest.fixture(scope="module")
def client(setup, tmp_path_factory):
    from starlette.testclient import TestClient

    from mjxcoach.teach.coach import server

    config, library, _ = setup
    folder = tmp_path_factory.mktemp("study")
    coach = server.Coach(config, library, folder, "synthetic", "tok")
    with TestClient(server.make_app(coach)) as c:
        yield coach, c, folder


DEMOGRAPHICS = {"age": 25, "gender": "female", "handedness": "right", "hand_used": "left",
                "air_hockey_experience": "never"}
DEVICE = {"type": "device", "refresh_hz": 60.0, "pointer": "mouse", "screen_width": 900,
          "screen_height": 1000, "fullscreen": False}


def _error(ws, msg):
    """Send ``msg`` (a dict as JSON, text as is, bytes as a binary frame); the one reply must
    be an error: its message."""
    if isinstance(msg, bytes):
        ws.send_bytes(msg)
    else:
        ws.send_text(msg if isinstance(msg, str) else json.dumps(msg))
    reply = ws.receive_json()
    assert reply["type"] == "error", reply
    return reply["message"]


def _send(ws, msg) -> dict:
    ws.send_text(json.dumps(msg))
    reply = ws.receive_json()
    assert reply["type"] == "status", reply
    return reply


def test_entry_steps_in_order_and_bad_messages_get_an_error_and_change_nothing(client, caplog):
    """consent -> demographics -> instructions with the comprehension check -> device check
    -> round 1; each step refuses what is not allowed, naming it, and changes nothing."""
    coach, c, _ = client
    auth = {"Authorization": "Bearer tok"}
    assert c.get("/api/participants").status_code == 403
    assert c.post("/api/participants", json={"participant": "a b"}, headers=auth).status_code \
        == 400
    bad_group = c.post("/api/participants", json={"participant": "Q1", "group": "best"},
                       headers=auth)
    assert bad_group.status_code == 400 and "group" in bad_group.json()["error"]
    extra = c.post("/api/participants", json={"participant": "Q1", "colour": 1}, headers=auth)
    assert extra.status_code == 400 and "'colour'" in extra.json()["error"]
    p = c.post("/api/participants", json={"participant": "Q1"}, headers=auth).json()
    assert p["group"] in GROUPS and c.get(p["link"] + "?PROLIFIC_PID=abc").status_code == 200
    assert c.get("/p/not-a-link").status_code == 404
    secret = p["link"].split("/")[-1]
    caplog.set_level("WARNING")
    with c.websocket_connect(f"/ws/{secret}") as ws:
        status = ws.receive_json()
        assert status["phase"] == "consent" and any("voluntary" in t for t in status["consent"])
        assert "JSON" in _error(ws, "{not json")
        assert "ready" in _error(ws, {"type": "ready", "round": 1})  # no round before consent
        assert "'agree' must be true" in _error(ws, {"type": "consent", "agree": "yes"})
        assert _send(ws, {"type": "consent", "agree": True})["phase"] == "demographics"
        assert "hand will you play with" in _error(
            ws, {"type": "demographics", "answers": {**DEMOGRAPHICS, "hand_used": "both"}})
        assert "'shoe_size'" in _error(
            ws, {"type": "demographics", "answers": {**DEMOGRAPHICS, "shoe_size": 9}})
        assert "Your age" in _error(
            ws, {"type": "demographics", "answers": {**DEMOGRAPHICS, "age": 25.5}})
        status = _send(ws, {"type": "demographics", "answers": DEMOGRAPHICS})
        assert status["phase"] == "instructions" and len(status["comprehension"]) == 3
        right = {q["key"]: q["choices"][1] for q in status["comprehension"]}
        wrong = _error(ws, {"type": "start", "comprehension": {**right, "hand": "either hand"}})
        assert "Which hand do you play with?" in wrong and "read the instructions" in wrong
        assert _send(ws, {"type": "start", "comprehension": right})["phase"] == "device"
        refused = _error(ws, {**DEVICE, "refresh_hz": 24.0})
        assert "about 24 frames per second" in refused and "at least 50" in refused
        assert "'pointer'" in _error(ws, {**DEVICE, "pointer": "laser"})
        status = _send(ws, DEVICE)
        assert status["phase"] == "lesson" and status["lesson"]["round"] == 1
        assert "'round' must be 1" in _error(ws, {"type": "ready", "round": 2})
        ws.send_text(json.dumps({"type": "pointer", "x": -0.6, "y": 0.0, "t": 1.0, "seq": 5}))
        assert "seq" in _error(ws, {"type": "pointer", "x": -0.6, "y": 0.0, "t": 2.0, "seq": 5})
        assert "'x'" in _error(ws, {"type": "pointer", "x": "far", "y": 0.0, "t": 2.0, "seq": 6})
        assert "'y'" in _error(ws, {"type": "pointer", "x": 0.0, "y": 9.0, "t": 2.0, "seq": 7})
        assert "questionnaire" in _error(ws, {"type": "answers", "answers": {}})
        assert "unknown message type" in _error(ws, {"type": "teleport"})
        # malformed payloads: one error reply each, the connection kept
        assert "binary" in _error(ws, b"\x00\x01binary")
        assert "at most 65536" in _error(ws, "[" * 100_000 + "]" * 100_000)
        assert "nested too deep" in _error(ws, '{"type": "x", "a": ' + "[" * 30_000
                                           + "]" * 30_000 + "}")
        huge = _error(ws, '{"type": "pointer", "x": 1' + "0" * 5000 + ', "y": 0, "t": 0, '
                      '"seq": 9}')
        assert "at most 20 digits" in huge
        assert "at most 65536 characters" in _error(
            ws, json.dumps({"type": "pointer", "pad": "x" * 70_000}))
        assert "finite" in _error(ws, '{"type": "pointer", "x": NaN}')
        long_type = _error(ws, {"type": "t" * 5000})  # echoed input is cut short
        assert "5002 characters" in long_type and len(long_type) < 300
        ws.send_text(json.dumps({"type": "focus", "event": "blur"}))
        assert "'event'" in _error(ws, {"type": "focus", "event": "x" * 5000})
        assert _send(ws, {"type": "ready", "round": 1})["phase"] == "playing"  # still alive
    participant = coach.participants[secret]
    assert participant.pointer == (-0.6, 0.0, 1.0) and participant.focus_lost == 1
    assert participant.info["external_id"] == "abc"
    assert [e[3] for e in coach.store.events() if e[0] == "Q1"] == ["device_refused", "blur"]
    info = next(i for i in coach.store.participants() if i["participant"] == "Q1")
    assert info["demographics"] == DEMOGRAPHICS and info["device"]["refresh_hz"] == 60.0
    assert [a["passed"] for a in info["comprehension"]] == [False, True]
    assert not [r for r in caplog.records if r.levelname in ("ERROR", "CRITICAL")]
    # HTTP: a non-ASCII token is refused like any other, in words a page can show
    for bad in ("t\u00f6k", "\u4e2d\u6587", "tok\u0000"):
        r = c.get("/api/participants", params={"token": bad})
        assert r.status_code == 403 and "token" in r.json()["error"]
    assert c.get("/experimenter", params={"token": "\u00e9"}).status_code == 403
    assert c.get("/api/participants", params={"token": "tok"}).status_code == 200


def test_token_and_a_rest_survive_a_restart(setup, tmp_path):
    """The token is kept (hashed) in the study folder: a restart without --token accepts the
    old one; a rest in progress ends when it would have, not after its full length again."""
    from mjxcoach.teach.coach import server

    config, library, _ = setup
    first = server.Coach(config, library, tmp_path, "synthetic", "secret-1")
    assert "secret-1" not in (tmp_path / "study.sqlite").read_bytes().decode("latin-1")
    p = first.add("R1", "random")
    lesson = p.session.lesson()  # the practice round, played: the rest before the trial
    first.store.commit_round({"participant": "R1", "group": "random", "stage": lesson.stage,
                              "round": 1, "serve_vx": lesson.serve[0],
                              "serve_vy": lesson.serve[1], "skill": "", "instruction": 0,
                              "outcome": 0, "strike_angle": None, "strike_speed": None,
                              "arm": -1}, [])
    p.session.record(lesson, False)
    assert p.session.rest_before() == config.teach.coach.rest_between_stages_s
    left = p.rest_remaining()
    ends = p.rest_until
    saved = first.store.meta("config")  # a study made before a key was added continues
    del saved["teach"]["coach"]["completion_url"]
    first.store.set_meta("config", saved)
    first.store.close()
    again = server.Coach(config, library, tmp_path, "synthetic", None)
    assert again.token is None and again.authorised("secret-1")
    assert not again.authorised("secret-2") and not again.authorised("\u00e9")
    q = again.participants[p.secret]
    assert q.rest_until == ends and 0 < left
    q.skip_rest()
    again.store.close()
    third = server.Coach(config, library, tmp_path, "synthetic", "secret-2")
    assert third.participants[p.secret].rest_done_at == 1
    assert third.authorised("secret-2") and not third.authorised("secret-1")
    third.store.close()


def test_questionnaire_answers_as_published(tmp_path):
    """TLX: a multiple of 5, unanswered until moved (null); Likert: whole numbers; MDMT's
    "does not fit"; open answers optional text; unknown fields refused by name; messages name
    items by their wording."""
    from mjxcoach.teach.coach import server

    group = "play_to_coach"
    keys = questionnaires.items_for(group)
    assert keys == [*questionnaires.COLUMNS[2:], *questionnaires.EXPERIENCE,
                    *questionnaires.OPEN]
    assert "open_not_used" not in questionnaires.items_for("random")
    good = dict(ANSWERS)
    assert server.check_answers(good, group)["open_not_used"] == ""
    cases = [({"tlx_mental": None}, "Mental demand is not answered"),
             ({"tlx_mental": None, "tlx_effort": None, "sus_1": None, "mdmt_capable": None},
              "Mental demand; Effort; usability statement 1 ('I think that I would like to use "
              "this system frequently.') and 1 more are not answered"),
             ({"tlx_mental": 52}, "Mental demand: the answer must be a multiple of 5"),
             ({"sus_3": 2.5}, "usability statement 3 ('I thought the system was easy to "
                              "use.'): the answer must be a whole number"),
             ({"mdmt_skilled": 3.7}, "'skilled': the answer must be a whole number from 0 to 7 "
                                     "or 'does not fit'"),
             ({"exp_focused": 6}, "'The training focused on the shots I needed"),
             ({"sus_1": True}, "usability statement 1"),
             ({"open_improve": "x" * 2001}, "at most 2000 characters"),
             ({"bonus": 1, "x" * 5000: 2}, "unknown field(s) 'bonus', 'xxxxxxxx")]
    for change, words in cases:
        with pytest.raises(server.MessageError) as e:
            server.check_answers({**good, **change}, group)
        assert words in str(e.value) and "tlx_" not in str(e.value), (change, str(e.value))
        assert len(str(e.value)) < 400
    with pytest.raises(server.MessageError, match="unknown field"):
        server.check_answers({**good, "open_not_used": "hm"}, "random")  # not asked of random
    assert server.check_answers({**good, "mdmt_capable": "does_not_fit"}, group)[
        "mdmt_capable"] == "does_not_fit"
    # the CSV loader: whole numbers for Likert items; a group left without an MDMT score fails
    header = ",".join(questionnaires.COLUMNS)
    rows = [f"p{i},{g}," + ",".join(["50"] * 6 + ["3"] * 10 + ["4"] * 4)
            for i, g in enumerate(GROUPS * 2)]
    path = tmp_path / "answers.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    assert len(questionnaires.load(path)) == 8
    path.write_text("\n".join([header, rows[0].replace(",3,", ",2.5,", 1), *rows[1:]]) + "\n")
    with pytest.raises(data.DataError, match="line 2, column 'sus_1': 2.5 is not a whole"):
        questionnaires.load(path)
    none_fit = rows[0].rsplit(",", 4)[0] + ",does_not_fit" * 4
    path.write_text("\n".join([header, none_fit, *rows[1:]]) + "\n")
    with pytest.raises(data.DataError, match="the MDMT score.*random has 1"):
        questionnaires.load(path)


def test_join_takes_the_id_from_the_url_and_resumes_a_returning_participant(setup, tmp_path):
    from starlette.testclient import TestClient

    from mjxcoach.config import get_config
    from mjxcoach.teach.coach import server

    _, library, _ = setup
    closed = server.Coach(get_config("quick", ["teach.coach.rounds=(1,3,6,3)"]), library,
                          tmp_path / "closed", "synthetic", "tok")
    with TestClient(server.make_app(closed)) as c:
        assert c.get("/join", params={"PROLIFIC_PID": "abc"}).status_code == 404
        long_id = c.post("/api/participants", json={"participant": "x" * 5000},
                         headers={"Authorization": "Bearer tok"}).json()["error"]
        assert "5002 characters" in long_id and len(long_id) < 200  # echoed input cut short
    config = get_config("quick", ["teach.coach.rounds=(1,3,6,3)",
                                  "teach.coach.open_enrolment=true"])
    coach = server.Coach(config, library, tmp_path / "open", "synthetic", "tok")
    with TestClient(server.make_app(coach)) as c:
        r = c.get("/join", params={"PROLIFIC_PID": "5f0c0ffee", "STUDY_ID": "s1"},
                  follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"].startswith("/p/")
        again = c.get("/join", params={"participant_id": "x", "PROLIFIC_PID": "5f0c0ffee"},
                      follow_redirects=False)  # the first parameter listed wins; same person
        assert again.headers["location"] == r.headers["location"]
        assert [(p.id, p.info["external_id"]) for p in coach.participants.values()] == [
            ("5f0c0ffee", "5f0c0ffee")]
        assert c.get("/join").status_code == 400 and "PROLIFIC_PID" in c.get("/join").text
        bad = c.get("/join", params={"PROLIFIC_PID": "a b" * 3000})
        assert bad.status_code == 400 and "characters" in bad.text and len(bad.text) < 300


def test_a_study_folder_of_the_first_schema_opens_with_its_rounds(tmp_path):
    """A database made before the entry, page and event columns existed gains them, and its
    rounds read and export as before (the new columns empty)."""
    import sqlite3

    old = sqlite3.connect(tmp_path / "study.sqlite")
    old.executescript("""
    CREATE TABLE participants (participant TEXT PRIMARY KEY, secret TEXT UNIQUE NOT NULL,
      grp TEXT NOT NULL, seed INTEGER NOT NULL, status TEXT NOT NULL DEFAULT 'active',
      answers TEXT, created REAL NOT NULL);
    CREATE TABLE rounds (participant TEXT NOT NULL, grp TEXT NOT NULL, stage TEXT NOT NULL,
      round INTEGER NOT NULL, serve_vx REAL NOT NULL, serve_vy REAL NOT NULL,
      skill TEXT NOT NULL, instruction INTEGER NOT NULL, outcome INTEGER NOT NULL,
      strike_angle REAL, strike_speed REAL, arm INTEGER NOT NULL, committed REAL NOT NULL,
      PRIMARY KEY (participant, round));
    INSERT INTO participants VALUES ('O1', 's', 'random', 1, 'active', NULL, 0.0);
    INSERT INTO rounds VALUES ('O1', 'random', 'trial', 1, -0.6, 0.1, '', 0, 1, 0.2, 1.1, -1,
      0.0);
    """)
    old.close()
    store = store_lib.Store(tmp_path)
    assert store.rounds(page=True) == [
        {"participant": "O1", "group": "random", "stage": "trial", "round": 1,
         "serve_vx": -0.6, "serve_vy": 0.1, "skill": "", "instruction": 0, "outcome": 1,
         "strike_angle": 0.2, "strike_speed": 1.1, "arm": -1, "fps": None,
         "latency_ms": None, "focus_lost": None}]
    assert store.participants()[0]["rest_done_at"] == -1
    rows = _rows(store_lib.export(store, tmp_path / "export").rounds)
    assert rows[0]["fps"] == "" and rows[0]["status"] == "incomplete"
    store.close()


@pytest.mark.parametrize("setting, words", [
    ("teach.coach.consent_file='../consent.md'", "teach.coach.consent_file='../consent.md' is "
                                                 "invalid: must be a file name in the study"),
    ("teach.coach.min_refresh_hz=-5.0", "teach.coach.min_refresh_hz=-5.0 is invalid: must be a "
                                        "number of frames per second in [0, 500]"),
    ("teach.coach.pointer_types=('mouse','laser')", "teach.coach.pointer_types=('mouse', "
                                                    "'laser') is invalid: must be a non-empty"),
    ("teach.coach.completion_url='javascript:alert(1)'", "teach.coach.completion_url="),
    ("teach.coach.completion_code='a b'", "must be '' (a random code per participant) or 1-64"),
    ("teach.coach.participant_id_params=('PID&x',)", "must be URL parameter names"),
])
def test_entry_settings_are_checked_naming_the_key(setting, words):
    from mjxcoach.config import ConfigError, get_config

    with pytest.raises(ConfigError) as e:
        get_config("quick", [setting])
    assert words in str(e.value) and "\n" not in str(e.value)
