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


def _play(session, rng, n=None):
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


def test_export_reads_back_with_the_study_loaders(setup, tmp_path):
    config, _, teaching = setup
    store = store_lib.Store(tmp_path / "study")
    plan = session_lib.plan_from_config(config.teach)
    rng = np.random.default_rng(3)
    played = 0
    for i, group in enumerate(GROUPS * 2):
        name = f"P{i:02d}"
        seed = i + 10
        store.add_participant(name, group, seed)
        s = session_lib.Session(teaching, plan, group, seed)
        for r in _play(s, rng):
            lesson = r["lesson"]
            row = {"participant": name, "group": group, "stage": lesson.stage,
                   "round": lesson.round, "serve_vx": lesson.serve[0],
                   "serve_vy": lesson.serve[1], "skill": lesson.skill,
                   "instruction": int(lesson.instruction), "outcome": r["outcome"],
                   "strike_angle": None, "strike_speed": None, "arm": lesson.arm}
            store.commit_round(row, [[0.0, 0.1, 0.0, -0.6, 0.0]])
            played += 1
        store.set_answers(name, {c: 3 for c in questionnaires.COLUMNS[2:]})
    with pytest.raises(store_lib.StoreError, match="already committed"):
        store.commit_round(row, [])
    with pytest.raises(store_lib.StoreError, match="already exists"):
        store.add_participant("P00", "random", 1)
    rounds, answers = store_lib.export(store, tmp_path / "export")
    frame = data.load_rounds(rounds)
    assert len(frame) == played and set(frame["group"]) == set(GROUPS)
    assert (frame.sort_values(["participant", "round"])["outcome"].to_numpy()
            == [r["outcome"] for r in store.rounds()]).all()
    assert len(questionnaires.load(answers)) == 8


@pytest.fixture(scope="module")
def client(setup, tmp_path_factory):
    from starlette.testclient import TestClient

    from mjxcoach.teach.coach import server

    config, library, _ = setup
    coach = server.Coach(config, library, tmp_path_factory.mktemp("study"), "synthetic", "tok")
    with TestClient(server.make_app(coach)) as c:
        yield coach, c


def test_bad_messages_get_an_error_and_change_nothing(client):
    coach, c = client
    auth = {"Authorization": "Bearer tok"}
    assert c.get("/api/participants").status_code == 403
    assert c.post("/api/participants", json={"participant": "a b"}, headers=auth).status_code \
        == 400
    bad_group = c.post("/api/participants", json={"participant": "Q1", "group": "best"},
                       headers=auth)
    assert bad_group.status_code == 400 and "group" in bad_group.json()["error"]
    p = c.post("/api/participants", json={"participant": "Q1"}, headers=auth).json()
    assert p["group"] in GROUPS and c.get(p["link"]).status_code == 200
    assert c.get("/p/not-a-link").status_code == 404
    secret = p["link"].split("/")[-1]
    with c.websocket_connect(f"/ws/{secret}") as ws:
        assert ws.receive_json()["phase"] == "instructions"

        def error(msg):
            ws.send_text(msg if isinstance(msg, str) else json.dumps(msg))
            reply = ws.receive_json()
            assert reply["type"] == "error", reply
            return reply["message"]

        assert "JSON" in error("{not json")
        assert "ready" in error({"type": "ready", "round": 1})  # still on the instructions
        ws.send_text(json.dumps({"type": "start"}))
        status = ws.receive_json()
        assert status["phase"] == "lesson" and status["lesson"]["round"] == 1
        assert "'round' must be 1" in error({"type": "ready", "round": 2})
        ws.send_text(json.dumps({"type": "pointer", "x": -0.6, "y": 0.0, "t": 1.0, "seq": 5}))
        assert "seq" in error({"type": "pointer", "x": -0.6, "y": 0.0, "t": 2.0, "seq": 5})
        assert "'x'" in error({"type": "pointer", "x": "far", "y": 0.0, "t": 2.0, "seq": 6})
        assert "'y'" in error({"type": "pointer", "x": 0.0, "y": 9.0, "t": 2.0, "seq": 7})
        assert "questionnaire" in error({"type": "answers", "answers": {}})
        assert "unknown message type" in error({"type": "teleport"})
    participant = coach.participants[secret]
    assert participant.session.played == 0 and participant.pointer == (-0.6, 0.0, 1.0)
    assert coach.store.rounds() == []
    from mjxcoach.teach.coach import server

    with pytest.raises(server.MessageError, match="sus_3"):
        server.check_answers({**{k: 1 for k in questionnaires.RANGES}, "sus_3": 6})
