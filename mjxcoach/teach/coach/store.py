"""The browser coach's study folder: one SQLite database in WAL mode (``study.sqlite``).

Every round is committed, with its puck and mallet trajectory, in one transaction before the
next serve, and the write-ahead log is checkpointed into ``study.sqlite`` after every commit,
so a closed tab, a lost network or a killed server (``kill -9`` included) loses at most the
round in flight, and ``study.sqlite`` alone (without ``-wal`` and ``-shm``) holds every
committed round. Tables:

* ``meta``: the study's config (JSON), the skill library it teaches, fixed at creation, and
  the experimenter token's SHA-256 (the token itself is never stored);
* ``participants``: id, the secret of the participant's link, group, seed, status
  (``active``, ``aborted``, ``done``), questionnaire answers (JSON, once given), and the
  study's entry and exit: the external ID (a recruitment platform's), consent time,
  demographics, comprehension attempts, device check (JSON each), the rest in progress,
  completion code and time;
* ``rounds``: one row per played round in the ``rounds.csv`` columns
  (:data:`mjxcoach.teach.data.ROUND_COLUMNS` and the strike), the taught arm, and the page's
  frame rate, pointer latency and focus losses during the round;
* ``trajectories``: per round, the samples ``[t, puck x, puck y, mallet x, mallet y]`` at the
  tracker's rate, as JSON;
* ``events``: the page's focus and fullscreen events, each with the round it happened in.

:func:`export` writes ``rounds.csv`` and ``answers.csv`` in the formats ``train.py study --data
... --questionnaires ...`` reads, ``participants.csv``, ``trajectories.csv``, ``events.csv``
and a consistent copy of the database (SQLite's backup API); ``docs/coach.md`` lists every
column.
"""

from __future__ import annotations

import csv
import datetime
import hashlib
import json
import logging
import math
import pathlib
import secrets
import sqlite3
import threading
import time
from typing import NamedTuple

from mjxcoach.teach import questionnaires
from mjxcoach.teach.data import ROUND_COLUMNS

log = logging.getLogger(__name__)

DB_NAME = "study.sqlite"
ROUND_FIELDS = (*ROUND_COLUMNS, "strike_angle", "strike_speed", "arm")
# what the page measured during a round (None where it sent nothing)
PAGE_FIELDS = ("fps", "latency_ms", "focus_lost")
# the rounds.csv columns: the study loader's, the strike (the learner-model fit reads it, by
# these names), the participant's status, then what the page measured
EXPORT_ROUND_COLUMNS = (*ROUND_COLUMNS, "strike_angle", "strike_speed", "status", *PAGE_FIELDS)
TRAJECTORY_COLUMNS = ("participant", "round", "t", "puck_x", "puck_y", "mallet_x", "mallet_y")
EVENT_COLUMNS = ("participant", "round", "time_utc", "event", "detail")
PARTICIPANT_COLUMNS = (
    "participant", "external_id", "group", "status", "complete", "rounds_played",
    "num_rounds", "created_utc", "consent_utc", "age", "gender", "handedness", "hand_used",
    "non_dominant_hand", "air_hockey_experience", "comprehension_attempts", "refresh_hz",
    "pointer", "screen_width", "screen_height", "fullscreen", "finished_utc",
    "completion_code")
# the store's status -> the export's
EXPORT_STATUS = {"done": "complete", "aborted": "aborted", "active": "incomplete"}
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
CREATE TABLE IF NOT EXISTS events (
  participant TEXT NOT NULL, round INTEGER NOT NULL, time REAL NOT NULL, event TEXT NOT NULL,
  detail TEXT NOT NULL DEFAULT '');
"""
# columns added since the first schema: (table, column, SQL type); a study folder made before
# them gains them when opened
ADDED_COLUMNS = (
    ("participants", "external_id", "TEXT"), ("participants", "consent", "REAL"),
    ("participants", "demographics", "TEXT"), ("participants", "comprehension", "TEXT"),
    ("participants", "device", "TEXT"), ("participants", "rest_until", "REAL"),
    ("participants", "rest_done_at", "INTEGER NOT NULL DEFAULT -1"),
    ("participants", "completion_code", "TEXT"), ("participants", "finished", "REAL"),
    ("rounds", "fps", "REAL"), ("rounds", "latency_ms", "REAL"),
    ("rounds", "focus_lost", "INTEGER"),
)
# participant fields set_participant may write; JSON ones are stored as text
PARTICIPANT_FIELDS = {"status": False, "external_id": False, "consent": False,
                      "demographics": True, "comprehension": True, "device": True,
                      "rest_until": False, "rest_done_at": False, "completion_code": False,
                      "finished": False, "answers": True}


def _column(field: str) -> str:
    """The database column of a rounds field (``group`` is an SQL word)."""
    return "grp" if field == "group" else field


class StoreError(ValueError):
    """The study folder cannot be used as asked; the message says why."""


class Exported(NamedTuple):
    """The files :func:`export` wrote."""

    rounds: pathlib.Path
    answers: pathlib.Path
    participants: pathlib.Path
    trajectories: pathlib.Path
    events: pathlib.Path
    database: pathlib.Path
    library: pathlib.Path | None = None  # skills.json: the library the study taught


def token_digest(token: str) -> str:
    """The experimenter token as kept in the study folder (its SHA-256, hex)."""
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).hexdigest()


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
        for table, column, kind in ADDED_COLUMNS:
            have = {r[1] for r in self._db.execute(f"PRAGMA table_info({table})")}
            if column not in have:
                self._db.execute(f"ALTER TABLE {table} ADD COLUMN {column} {kind}")
        self._checkpoint()
        self.closed = False

    def _checkpoint(self) -> None:
        """Copy the write-ahead log into ``study.sqlite`` (caller holds the lock, or init):
        the database file alone is then complete, whatever happens to the process next."""
        busy, _, _ = self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
        if busy:  # another process reads the study (an export): its next commit catches up
            log.warning("%s: the write-ahead log could not be checkpointed (the database is "
                        "being read elsewhere); the next commit tries again", self.path)

    def close(self) -> None:
        """Checkpoint and close (the ``-wal`` file is removed); safe to call twice."""
        with self._lock:
            if not self.closed:
                self._checkpoint()
                self._db.close()
                self.closed = True

    def _query(self, sql: str, args=()) -> list[tuple]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    def _write(self, sql: str, args=()) -> None:
        with self._lock:
            self._db.execute(sql, args)
            self._checkpoint()

    # --- meta ---------------------------------------------------------------------------------
    def meta(self, key: str):
        rows = self._query("SELECT value FROM meta WHERE key = ?", (key,))
        return json.loads(rows[0][0]) if rows else None

    def set_meta(self, key: str, value) -> None:
        self._write("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, json.dumps(value)))

    # --- participants -------------------------------------------------------------------------
    def add_participant(self, participant: str, group: str, seed: int,
                        external_id: str | None = None) -> str:
        """A new participant; returns the secret of their link."""
        secret = secrets.token_urlsafe(18)
        try:
            self._write("INSERT INTO participants (participant, secret, grp, seed, created, "
                        "external_id) VALUES (?, ?, ?, ?, ?, ?)",
                        (participant, secret, group, seed, time.time(), external_id))
        except sqlite3.IntegrityError:
            raise StoreError(f"participant {participant!r} already exists") from None
        return secret

    def participants(self) -> list[dict]:
        fields = list(PARTICIPANT_FIELDS)
        rows = self._query(f"SELECT participant, secret, grp, seed, created, {', '.join(fields)} "
                           "FROM participants ORDER BY created, participant")
        out = []
        for p, s, g, seed, created, *values in rows:
            info = {"participant": p, "secret": s, "group": g, "seed": seed, "created": created}
            for name, value in zip(fields, values):
                info[name] = json.loads(value) if PARTICIPANT_FIELDS[name] and value else value
            out.append(info)
        return out

    def set_participant(self, participant: str, **fields) -> None:
        """Write some of a participant's fields (:data:`PARTICIPANT_FIELDS`)."""
        unknown = set(fields) - set(PARTICIPANT_FIELDS)
        if unknown:
            raise ValueError(f"unknown participant field(s) {', '.join(sorted(unknown))}")
        values = [json.dumps(v) if PARTICIPANT_FIELDS[k] and v is not None else v
                  for k, v in fields.items()]
        self._write(f"UPDATE participants SET {', '.join(f'{k} = ?' for k in fields)} "
                    "WHERE participant = ?", (*values, participant))

    def set_status(self, participant: str, status: str) -> None:
        self.set_participant(participant, status=status)

    def set_answers(self, participant: str, answers: dict, completion_code: str | None = None
                    ) -> None:
        self.set_participant(participant, answers=answers, status="done",
                             finished=time.time(), completion_code=completion_code)

    # --- rounds -------------------------------------------------------------------------------
    def commit_round(self, row: dict, samples: list, page: dict | None = None) -> None:
        """One played round, its trajectory and what the page measured (``page``:
        :data:`PAGE_FIELDS`), in one transaction; a round already committed is refused (a
        replayed message cannot write twice)."""
        page = page or {}
        values = [row[f] for f in ROUND_FIELDS] + [page.get(f) for f in PAGE_FIELDS]
        columns = [_column(f) for f in (*ROUND_FIELDS, *PAGE_FIELDS, "committed")]
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                self._db.execute(
                    f"INSERT INTO rounds ({', '.join(columns)}) "
                    f"VALUES ({', '.join('?' * len(columns))})", (*values, time.time()))
                self._db.execute("INSERT INTO trajectories VALUES (?, ?, ?)",
                                 (row["participant"], row["round"], json.dumps(samples)))
                self._db.execute("COMMIT")
            except sqlite3.IntegrityError:
                self._db.execute("ROLLBACK")
                raise StoreError(f"round {row['round']} of {row['participant']} is already "
                                 "committed") from None
            self._checkpoint()

    def rounds(self, participant: str | None = None, page: bool = False) -> list[dict]:
        """The committed rounds (:data:`ROUND_FIELDS`, and :data:`PAGE_FIELDS` with
        ``page``), by participant and round."""
        where, args = ("WHERE participant = ?", (participant,)) if participant else ("", ())
        fields = (*ROUND_FIELDS, *PAGE_FIELDS) if page else ROUND_FIELDS
        rows = self._query(f"SELECT {', '.join(map(_column, fields))} FROM rounds {where} "
                           "ORDER BY participant, round", args)
        return [dict(zip(fields, r)) for r in rows]

    def trajectory(self, participant: str, round_: int) -> list:
        rows = self._query("SELECT samples FROM trajectories WHERE participant = ? AND "
                           "round = ?", (participant, round_))
        return json.loads(rows[0][0]) if rows else []

    def trajectories(self):
        """(participant, round, samples) of every committed round, in order."""
        rows = self._query("SELECT participant, round, samples FROM trajectories "
                           "ORDER BY participant, round")
        for participant, round_, samples in rows:
            yield participant, round_, json.loads(samples)

    # --- events -------------------------------------------------------------------------------
    def add_events(self, participant: str, round_: int, events: list[tuple]) -> None:
        """The page's events ``(time, event, detail)`` during round ``round_``."""
        if not events:
            return
        with self._lock:
            self._db.executemany("INSERT INTO events VALUES (?, ?, ?, ?, ?)",
                                 [(participant, round_, *e) for e in events])
            self._checkpoint()

    def events(self) -> list[tuple]:
        return self._query("SELECT participant, round, time, event, detail FROM events "
                           "ORDER BY participant, time")

    def backup(self, path) -> pathlib.Path:
        """A consistent copy of the database at ``path``, one file (rollback journal)."""
        path = pathlib.Path(path)
        path.unlink(missing_ok=True)
        target = sqlite3.connect(path)
        try:
            with self._lock:
                self._db.backup(target)
            target.execute("PRAGMA journal_mode=DELETE")
        finally:
            target.close()
        return path


def _utc(t) -> str:
    if t is None:
        return ""
    return datetime.datetime.fromtimestamp(t, datetime.UTC).isoformat(timespec="milliseconds")


def _cell(v):
    return "" if v is None or isinstance(v, float) and math.isnan(v) else v


def participant_row(p: dict, played: int, num_rounds: int) -> list:
    """A participant's ``participants.csv`` row (:data:`PARTICIPANT_COLUMNS`)."""
    demo, device = p.get("demographics") or {}, p.get("device") or {}
    hand, used = demo.get("handedness"), demo.get("hand_used")
    non_dominant = "" if hand not in ("left", "right") or not used else int(hand != used)
    status = EXPORT_STATUS.get(p["status"], p["status"])
    values = {
        "participant": p["participant"], "external_id": p.get("external_id"),
        "group": p["group"], "status": status, "complete": int(status == "complete"),
        "rounds_played": played, "num_rounds": num_rounds or None,
        "created_utc": _utc(p["created"]),
        "consent_utc": _utc(p.get("consent")), "age": demo.get("age"),
        "gender": demo.get("gender"), "handedness": hand, "hand_used": used,
        "non_dominant_hand": non_dominant,
        "air_hockey_experience": demo.get("air_hockey_experience"),
        "comprehension_attempts": len(p.get("comprehension") or []) or "",
        "refresh_hz": device.get("refresh_hz"), "pointer": device.get("pointer"),
        "screen_width": device.get("screen_width"), "screen_height": device.get("screen_height"),
        "fullscreen": "" if "fullscreen" not in device else int(bool(device["fullscreen"])),
        "finished_utc": _utc(p.get("finished")), "completion_code": p.get("completion_code"),
    }
    return [_cell(values[c]) for c in PARTICIPANT_COLUMNS]


def export(store: Store, out, num_rounds: int | None = None) -> Exported:
    """Every file of the study under ``out`` (``docs/coach.md`` documents their columns):
    ``rounds.csv`` (every committed round), ``answers.csv`` (every participant who answered),
    ``participants.csv``, ``trajectories.csv``, ``events.csv``, ``study.sqlite``, a
    consistent copy of the database, and ``skills.json``, the skill library the study taught
    (which ``train.py study --data rounds.csv --fit`` reads beside the rounds; studies
    created before the library was kept whole have none). ``num_rounds``: the protocol's
    length (default: the study's saved config)."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = Exported(*(out / name for name in (
        "rounds.csv", "answers.csv", "participants.csv", "trajectories.csv", "events.csv",
        DB_NAME)))
    if num_rounds is None:
        config = store.meta("config") or {}
        num_rounds = sum(config.get("teach", {}).get("coach", {}).get("rounds", ()) or ())
    people = store.participants()
    status = {p["participant"]: EXPORT_STATUS.get(p["status"], p["status"]) for p in people}
    rounds = store.rounds(page=True)
    with open(paths.rounds, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EXPORT_ROUND_COLUMNS)
        for r in rounds:
            r["status"] = status.get(r["participant"], "incomplete")
            w.writerow([_cell(r[c]) for c in EXPORT_ROUND_COLUMNS])
    with open(paths.answers, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(questionnaires.EXPORT_COLUMNS)
        for p in people:
            if p["answers"]:
                w.writerow(questionnaires.export_row(p["participant"], p["group"], p["answers"]))
    played = {}
    for r in rounds:
        played[r["participant"]] = played.get(r["participant"], 0) + 1
    with open(paths.participants, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(PARTICIPANT_COLUMNS)
        for p in people:
            w.writerow(participant_row(p, played.get(p["participant"], 0), num_rounds))
    with open(paths.trajectories, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRAJECTORY_COLUMNS)
        for participant, round_, samples in store.trajectories():
            for s in samples:
                w.writerow([participant, round_, *(_cell(v) for v in s[:5])])
    with open(paths.events, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EVENT_COLUMNS)
        for participant, round_, t, event, detail in store.events():
            w.writerow([participant, round_, _utc(t), event, detail])
    store.backup(paths.database)
    skills = (store.meta("library") or {}).get("skills")
    if skills:
        (out / "skills.json").write_text(json.dumps(skills, indent=1) + "\n")
        paths = paths._replace(library=out / "skills.json")
    return paths
