"""The browser coach's server as a real process (`train.py coach` on 127.0.0.1), played over
its websocket without a browser: after `kill -9` and after SIGTERM, a copy of `study.sqlite`
alone (no -wal, no -shm) holds every committed round; malformed payloads each get one error
reply and leave no traceback in the server's log; a restart without --token keeps the token."""

import json
import shutil
import signal
import sqlite3
import urllib.error

import pytest

from mjxcoach.teach.coach import driver

websockets = pytest.importorskip("websockets.sync.client")
pytestmark = pytest.mark.slow
TOKEN = "test-token"
SETTINGS = ["teach.coach.rounds=(1,2,2,2)", "teach.coach.rest_between_stages_s=0.0",
            "teach.coach.rest_in_training_s=0.0", "teach.coach.serve_delay_s=0.0",
            ]
DEMOGRAPHICS = {"age": 30, "gender": "male", "handedness": "left", "hand_used": "right",
                "air_hockey_experience": "a few times"}


def _receive(ws, kind: str, predicate=lambda m: True) -> dict:
    while True:
        msg = json.loads(ws.recv(timeout=60))
        if msg["type"] == kind and predicate(msg):
            return msg
        assert msg["type"] != "error", msg


def _enter(ws) -> dict:
    """Consent, demographics, comprehension and device check: the first lesson's status."""
    status = _receive(ws, "status")
    if status["phase"] == "lesson":  # resumed
        return status
    if status["phase"] == "consent":
        ws.send(json.dumps({"type": "consent", "agree": True}))
        ws.send(json.dumps({"type": "demographics", "answers": DEMOGRAPHICS}))
        status = _receive(ws, "status", lambda m: m["phase"] == "instructions")
        right = {q["key"]: q["choices"][1] for q in status["comprehension"]}
        ws.send(json.dumps({"type": "start", "comprehension": right}))
        ws.send(json.dumps({"type": "device", "refresh_hz": 60, "pointer": "mouse",
                            "screen_width": 800, "screen_height": 900, "fullscreen": False}))
    return _receive(ws, "status", lambda m: m["phase"] == "lesson")


def _play(ws, status, n: int) -> list[int]:
    """Play ``n`` rounds (no pointer: the puck gets past); the rounds whose result came."""
    done = []
    for _ in range(n):
        number = status["lesson"]["round"]
        ws.send(json.dumps({"type": "ready", "round": number}))
        done.append(_receive(ws, "result")["round"])
        status = _receive(ws, "status", lambda m: m["phase"] == "lesson")
    return done


def _rounds_in_copy(study, tmp_path, name) -> list:
    """The rounds of a copy of study.sqlite alone (what a lab would archive)."""
    copy = tmp_path / name
    copy.mkdir()
    shutil.copy(study / "study.sqlite", copy / "study.sqlite")
    with sqlite3.connect(copy / "study.sqlite") as db:
        return [r[0] for r in db.execute("SELECT round FROM rounds ORDER BY round")]


def test_a_killed_and_a_terminated_server_leave_a_complete_database_file(tmp_path):
    study, port = tmp_path / "study", driver.free_port()
    server = driver.Server(study, port, TOKEN, SETTINGS)
    try:
        p = server.api("/api/participants", {"participant": "K1", "group": "random"})
        url = f"ws://127.0.0.1:{port}/ws/{p['link'].split('/')[-1]}"
        with websockets.connect(url, max_size=None) as ws:
            played = _play(ws, _enter(ws), 3)
            # malformed payloads: one error each, and the connection goes on
            for bad in (b"\x00binary", "[" * 100_000 + "]" * 100_000,
                        '{"type": "x", "a": ' + "[" * 30_000 + "]" * 30_000 + "}",
                        '{"type": "pointer", "seq": 1' + "0" * 5000 + "}",
                        json.dumps({"type": "answers", "pad": "x" * 1_000_000}),
                        json.dumps({"type": "é" * 5000})):
                ws.send(bad)
                reply = json.loads(ws.recv(timeout=30))
                assert reply["type"] == "error" and len(reply["message"]) < 300, reply
            ws.send(json.dumps({"type": "ready", "round": 4}))  # in flight when killed
            _receive(ws, "status", lambda m: m["phase"] == "playing")
            log = server.kill(signal.SIGKILL)
        assert played == [1, 2, 3] and "Traceback" not in log, log
        assert (study / "study.sqlite-wal").exists()  # killed: the log was left behind...
        assert _rounds_in_copy(study, tmp_path, "after-kill") == played  # ...and not needed

        # restarted without --token: the study's token still opens the experimenter's API
        server = driver.Server(study, port, TOKEN, SETTINGS, pass_token=False)
        assert [q["played"] for q in server.api("/api/participants")] == [3]
        with pytest.raises(urllib.error.HTTPError) as e:
            driver.Server.api(type("S", (), {"port": port, "token": "wrong"})(),
                              "/api/participants")
        assert e.value.code == 403
        with websockets.connect(url) as ws:
            played += _play(ws, _enter(ws), 2)
            log = server.kill(signal.SIGTERM)
        assert played == [1, 2, 3, 4, 5]
        assert "stopped (SIGTERM)" in log and "Traceback" not in log, log
        assert not (study / "study.sqlite-wal").exists()  # closed: the log folded in
        assert _rounds_in_copy(study, tmp_path, "after-term") == played
    finally:
        server.kill()
