"""The browser coach's study folder: one SQLite database in WAL mode (``study.sqlite``).

Every round is committed, with its puck and mallet trajectory, in one transaction before the
next serve, so a closed tab, a lost network or a killed server loses at most the round in
flight. Tables:

* ``meta``: the study's config (JSON) and the skill library it teaches, fixed at creation;
* ``participants``: id, the secret of the participant's link, group, seed, status
  (``active``, ``aborted``, ``done``), questionnaire answers (JSON, once given);
* ``rounds``: one row per played round in the ``rounds.csv`` columns
  (:data:`mjxcoach.teach.data.ROUND_COLUMNS` and the strike), plus the taught arm;
* ``trajectories``: per round, the samples ``[t, puck x, puck y, mallet x, mallet y]`` at the
  tracker's rate, as JSON.

:func:`export` writes ``rounds.csv`` and ``answers.csv`` in the formats ``train.py study --data
... --questionnaires ...`` reads.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
import secrets
import sqlite3
import threading
import time

from mjxcoach.teach import questionnaires
from mjxcoach.teach.data import ROUND_COLUMNS

DB_NAME = "study.sqlite"
ROUND_FIELDS = (*ROUND_COLUMNS, "strike_angle", "strike_speed", "arm")
SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS participants (
  participant TEXT PRIMARY KEY, secret TEXT UNIQUE NOT NULL, grp TEXT NOT NULL,
  seed INTEGER NOT NULL, status TEXT NOT NULL DEFAULT 'active', answers TEXT,
  created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS rounds (
  participant TEXT NOT NULL, grp TEXT NOT NULL, stage TEXT NOT NULL, round INTEGER NOT NULL,
  serve_vx REAL NOT NULL, serve_vy REAL NOT NULL, skill TEXT NOT NULL,
  instruction INTEGER NOT NULL, outcome INTEGER NOT NULL, strike_angle REAL,
  strike_speed REAL, arm INTEGER NOT NULL, committed REAL NOT NULL,
  PRIMARY KEY (participant, round));
CREATE TABLE IF NOT EXISTS trajectories (
  participant TEXT NOT NULL, round INTEGER NOT NULL, samples TEXT NOT NULL,
  PRIMARY KEY (participant, round));
"""


class StoreError(ValueError):
    """The study folder cannot be used as asked; the message says why."""


class Store:
    """The study database under ``folder`` (created if new); safe to share between threads."""

    def __init__(self, folder):
        self.folder = pathlib.Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise StoreError(f"--study-dir {self.folder}: is a file, not a folder")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / DB_NAME
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")  # a committed round survives a power cut
        self._db.executescript(SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _query(self, sql: str, args=()) -> list[tuple]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    # --- meta ---------------------------------------------------------------------------------
    def meta(self, key: str):
        rows = self._query("SELECT value FROM meta WHERE key = ?", (key,))
        return json.loads(rows[0][0]) if rows else None

    def set_meta(self, key: str, value) -> None:
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, json.dumps(value)))

    # --- participants -------------------------------------------------------------------------
    def add_participant(self, participant: str, group: str, seed: int) -> str:
        """A new participant; returns the secret of their link."""
        secret = secrets.token_urlsafe(18)
        with self._lock:
            try:
                self._db.execute(
                    "INSERT INTO participants (participant, secret, grp, seed, created) "
                    "VALUES (?, ?, ?, ?, ?)", (participant, secret, group, seed, time.time()))
            except sqlite3.IntegrityError:
                raise StoreError(f"participant {participant!r} already exists") from None
        return secret

    def participants(self) -> list[dict]:
        rows = self._query("SELECT participant, secret, grp, seed, status, answers FROM "
                           "participants ORDER BY created, participant")
        return [{"participant": p, "secret": s, "group": g, "seed": seed, "status": st,
                 "answers": json.loads(a) if a else None} for p, s, g, seed, st, a in rows]

    def set_status(self, participant: str, status: str) -> None:
        with self._lock:
            self._db.execute("UPDATE participants SET status = ? WHERE participant = ?",
                             (status, participant))

    def set_answers(self, participant: str, answers: dict) -> None:
        with self._lock:
            self._db.execute("UPDATE participants SET answers = ?, status = 'done' WHERE "
                             "participant = ?", (json.dumps(answers), participant))

    # --- rounds -------------------------------------------------------------------------------
    def commit_round(self, row: dict, samples: list) -> None:
        """One played round and its trajectory, in one transaction; a round already committed
        is refused (a replayed message cannot write twice)."""
        values = [row[f] for f in ROUND_FIELDS]
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                self._db.execute(
                    f"INSERT INTO rounds (participant, grp, stage, round, serve_vx, serve_vy, "
                    f"skill, instruction, outcome, strike_angle, strike_speed, arm, committed) "
                    f"VALUES ({', '.join('?' * (len(ROUND_FIELDS) + 1))})",
                    (*values, time.time()))
                self._db.execute("INSERT INTO trajectories VALUES (?, ?, ?)",
                                 (row["participant"], row["round"], json.dumps(samples)))
                self._db.execute("COMMIT")
            except sqlite3.IntegrityError:
                self._db.execute("ROLLBACK")
                raise StoreError(f"round {row['round']} of {row['participant']} is already "
                                 "committed") from None

    def rounds(self, participant: str | None = None) -> list[dict]:
        where, args = ("WHERE participant = ?", (participant,)) if participant else ("", ())
        rows = self._query(
            "SELECT participant, grp, stage, round, serve_vx, serve_vy, skill, instruction, "
            f"outcome, strike_angle, strike_speed, arm FROM rounds {where} "
            "ORDER BY participant, round", args)
        return [dict(zip(ROUND_FIELDS, r)) for r in rows]

    def trajectory(self, participant: str, round_: int) -> list:
        rows = self._query("SELECT samples FROM trajectories WHERE participant = ? AND "
                           "round = ?", (participant, round_))
        return json.loads(rows[0][0]) if rows else []


def export(store: Store, out) -> tuple[pathlib.Path, pathlib.Path]:
    """``rounds.csv`` (every committed round) and ``answers.csv`` (every participant who
    answered) under ``out``; returns their paths."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rounds_path, answers_path = out / "rounds.csv", out / "answers.csv"
    columns = (*ROUND_COLUMNS, "strike_angle", "strike_speed")
    with open(rounds_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in store.rounds():
            w.writerow(["" if isinstance(r[c], float) and math.isnan(r[c]) or r[c] is None
                        else r[c] for c in columns])
    with open(answers_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(questionnaires.COLUMNS)
        for p in store.participants():
            if p["answers"]:
                w.writerow([p["participant"], p["group"],
                            *(p["answers"][c] for c in questionnaires.COLUMNS[2:])])
    return rounds_path, answers_path
