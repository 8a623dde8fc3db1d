"""The browser coach's web server (Starlette on uvicorn): Play-to-Coach with real people.

* ``/p/{secret}``: the participant's page. It draws the table to scale and the pointer moves the
  participant's mallet (the MJCF's hand mallet, which stops at the centre line: ``sim.hand.max_x``);
  the physics is the project's MJCF in C MuJoCo (``mjxcoach.sim.live``), stepped here at the
  sim's dt in real time, one control period per pointer command; the page receives
  ``frames_per_control_step`` frames per control period. The robot's mallet is drawn where the
  simulation has it (``sim.coach``: a body the puck bounces off, clear of the goal).
* ``/experimenter?token=...``: each participant's stage, round and success rates, live; add a
  participant (group balanced at random, or set), pause, resume, skip a rest, abort, export.
  The token is printed when the study is created (or with ``--token``/``--new-token``) and
  kept in the study folder as its SHA-256 only, so it survives restarts; participant links
  are unguessable.
* ``/join?PROLIFIC_PID=...``: with ``teach.coach.open_enrolment``, a recruitment platform's
  link: makes the participant (ID from the first of ``teach.coach.participant_id_params``
  present, group balanced) or resumes theirs, and sends the browser to their page.

Messages (JSON text over one websocket per participant page, ``/ws/{secret}``). From the page:
``consent`` (``agree``: true), ``demographics`` (``answers``: :mod:`.entry`), ``start`` (after
the instructions; ``comprehension``: the check's answers), ``device`` (the device check:
measured refresh rate, pointer type, screen, fullscreen), ``ready`` (serve the next round;
``round`` must be the next round's number), ``pointer`` (``x``, ``y`` in table metres; ``seq``
increasing; ``t`` the page's clock, echoed in frames for the latency figure), ``stats``
(``round``, ``fps`` and ``latency_ms`` so far in the round in flight), ``focus`` (``event``:
the page lost or regained focus or fullscreen), ``answers`` (the questionnaires). Anything
else, a binary frame, a message over :data:`MAX_MESSAGE_CHARS`, nested too deep or with
numbers too long, a malformed field, a stale ``seq`` or a ``ready`` for another round gets one
``error`` message and changes nothing; what it echoes of the input is cut short. To the page:
``status`` (the phase: ``consent``, ``demographics``, ``instructions``, ``device``, ``rest``,
``lesson``, ``playing``, ``questionnaire``, ``done``, ``paused``, ``aborted``, with that
phase's form; it carries the ``table``: its geometry, the robot's mallet's place
``coach_mallet`` and the hand's reach ``hand_max_x``), ``frame`` (puck, the participant's
mallet ``hand``, the robot's mallet ``coach`` (null where the table has none), time) and
``result`` (the round's outcome).

Each round is committed to the study database (``mjxcoach.teach.coach.store``) before the next
serve; on a restart the sessions are rebuilt from it (``Session.replay``) and a participant's
link resumes where they were, at the first round not committed, a rest in progress ending
when it would have. SIGTERM and SIGINT close the database.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import pathlib
import random
import re
import secrets
import signal
import time

import numpy as np

from mjxcoach.sim import mjcf
from mjxcoach.sim.live import LiveRound
from mjxcoach.skills import library as library_lib
from mjxcoach.teach import questionnaires
from mjxcoach.teach.coach import entry
from mjxcoach.teach.coach import store as store_lib
from mjxcoach.teach.coach.session import Plan, Session, Teaching, plan_from_config
from mjxcoach.teach.config import GROUPS
from mjxcoach.teach.mjx_rounds import learner_sim_config

log = logging.getLogger(__name__)

STATIC = pathlib.Path(__file__).with_name("static")
PARTICIPANT_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")
EXTERNAL_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")  # a recruitment platform's ID, as recorded
MAX_MESSAGE_CHARS = 65536  # a page's message, as text (the questionnaires' is the longest)
MAX_DIGITS = 20  # digits of a number in a message
FOCUS_EVENTS = ("blur", "focus", "hidden", "visible", "fullscreen_exit", "fullscreen_enter")
LOST_FOCUS = ("blur", "hidden", "fullscreen_exit")
MAX_EVENTS_PER_ROUND = 200  # focus events stored per round (a page cannot flood the database)


class MessageError(ValueError):
    """A message from a page that cannot be applied; sent back as an ``error``."""


def shown(value, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters: what an error message echoes of input."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _long_number(text: str):
    raise MessageError(f"a message's numbers may have at most {MAX_DIGITS} digits, got one of "
                       f"{len(text)} characters")


def _parse_int(text: str) -> int:
    return int(text) if len(text) <= MAX_DIGITS + 1 else _long_number(text)


def _parse_float(text: str) -> float:
    return float(text) if len(text) <= MAX_DIGITS + 8 else _long_number(text)


def _no_constant(name: str):
    raise MessageError(f"a message's numbers must be finite, got {name}")


def parse_message(text) -> dict:
    """A page's websocket message (text) as a JSON object, or the MessageError saying why not:
    binary (``text`` None), longer than :data:`MAX_MESSAGE_CHARS`, not JSON, nested deeper
    than Python's parser goes, numbers of more than :data:`MAX_DIGITS` digits, NaN."""
    if not isinstance(text, str):
        raise MessageError("a message must be JSON text, not a binary frame")
    if len(text) > MAX_MESSAGE_CHARS:
        raise MessageError(f"a message must be at most {MAX_MESSAGE_CHARS} characters, got "
                           f"{len(text)}")
    try:
        msg = json.loads(text, parse_int=_parse_int, parse_float=_parse_float,
                         parse_constant=_no_constant)
    except json.JSONDecodeError:
        raise MessageError("a message must be JSON") from None
    except RecursionError:
        raise MessageError("a message is nested too deep (a page's messages nest at most a "
                           "few levels)") from None
    if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
        raise MessageError("a message must be a JSON object with a 'type'")
    return msg


def _number(msg: dict, field: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    value = msg.get(field)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MessageError(f"{shown(msg.get('type'))}: field {field!r} must be a finite number, "
                           f"got {shown(value)}")
    if not lo <= value <= hi:
        raise MessageError(f"{shown(msg.get('type'))}: field {field!r} must be in [{lo}, {hi}], "
                           f"got {shown(value)}")
    return float(value)


def check_answers(answers, group: str) -> dict:
    """The questionnaires' answers (:func:`mjxcoach.teach.questionnaires.check_answers`), or
    a MessageError naming the item by its wording."""
    try:
        return questionnaires.check_answers(answers, group)
    except ValueError as e:
        raise MessageError(str(e)) from None


def _known(mine, saved):
    """``mine`` without the keys ``saved`` lacks (config keys added since a study was
    created, such as the entry steps': the study continues with their current values)."""
    if isinstance(mine, dict) and isinstance(saved, dict):
        return {k: _known(v, saved[k]) for k, v in mine.items() if k in saved}
    return mine


class Participant:
    """A participant's live state: the session, the phase, the connected page."""

    def __init__(self, info: dict, session: Session):
        self.id, self.secret, self.group = info["participant"], info["secret"], info["group"]
        self.status = info["status"]
        self.answers = info["answers"]
        self.session = session
        self.info = info  # the stored entry and exit: consent, demographics, device, ...
        self.started = session.played > 0 or any(
            a.get("passed") for a in info.get("comprehension") or [])
        self.paused = False
        self.rest_until = info.get("rest_until")  # time.time() when the current rest ends
        rest_done = info.get("rest_done_at")
        self.rest_done_at = -1 if rest_done is None else rest_done  # the index rested before
        self.store = None  # set by the Coach: where rest changes are written
        self.page = {}  # the page's fps and latency in the round in flight
        self.focus_lost = 0  # focus losses since the last committed round
        self.events_in_round = 0
        self.socket = None
        self.pointer = None  # latest (x, y, t)
        self.seq = -1
        self.task = None  # the round in flight
        self.live = None  # the participant's table (mjxcoach.sim.live.LiveRound)

    def phase(self) -> str:
        s = self.session
        if self.status == "aborted":
            return "aborted"
        if self.task is not None:
            return "playing"
        if s.finished:
            return "done" if self.answers else "questionnaire"
        if s.played == 0:
            if not self.info.get("consent"):
                return "consent"
            if not self.info.get("demographics"):
                return "demographics"
            if not self.started:
                return "instructions"
            if not self.info.get("device"):
                return "device"
        if self.paused:
            return "paused"
        if self.rest_remaining() > 0:
            return "rest"
        return "lesson"

    def rest_remaining(self) -> float:
        s = self.session
        if s.finished or s.index == self.rest_done_at:
            return 0.0
        rest = s.rest_before()
        if rest <= 0:
            return 0.0
        if self.rest_until is None:
            self.rest_until = time.time() + rest
            self._save_rest()
        left = self.rest_until - time.time()
        if left <= 0:
            self.rest_done_at, self.rest_until = s.index, None
            self._save_rest()
            return 0.0
        return left

    def skip_rest(self) -> None:
        self.rest_done_at, self.rest_until = self.session.index, None
        self._save_rest()

    def _save_rest(self) -> None:
        """The rest in progress, in the database: a restarted server ends it on time."""
        if self.store is not None:
            self.store.set_participant(self.id, rest_until=self.rest_until,
                                       rest_done_at=self.rest_done_at)

    def round_in_play(self) -> int:
        """The round an event belongs to: the one in flight, else the next."""
        return self.session.index + 1

    def summary(self) -> dict:
        s = self.session
        rates = {stage: k / n if n else None for stage, (k, n) in s.successes.items()}
        return {"participant": self.id, "group": self.group, "phase": self.phase(),
                "stage": s.stage, "round": s.index + 1 if not s.finished else None,
                "played": s.played, "num_rounds": s.plan.num_rounds,
                "success": rates, "link": f"/p/{self.secret}", "connected": self.socket
                is not None, "status": store_lib.EXPORT_STATUS.get(self.status, self.status),
                "external_id": self.info.get("external_id")}


class Coach:
    """The study: its database, the teacher, the participants and the physics."""

    def __init__(self, config, library, study_dir, library_source: str = "",
                 token: str | None = None):
        self.config = config
        self.store = store_lib.Store(study_dir)
        saved = self.store.meta("config")
        mine = json.loads(config.to_json_best_effort())
        if saved is None:
            self.store.set_meta("config", mine)
            self.store.set_meta("library", {"source": library_source,
                                            "s0": np.asarray(library.s0).tolist(),
                                            "skills": library_lib.skill_records(library)})
        else:
            for key in ("teach", "sim"):
                if saved.get(key) != _known(mine.get(key), saved.get(key)):
                    raise store_lib.StoreError(
                        f"{self.store.path}: this study was started with another {key} "
                        "section; run with its own config (--config "
                        f"{self.store.folder / 'config.json'}) or a new --study-dir")
            theirs = self.store.meta("library")["s0"]
            if not np.allclose(theirs, np.asarray(library.s0), atol=1e-6):
                raise store_lib.StoreError(
                    f"{self.store.path}: this study teaches another skill library "
                    f"({self.store.meta('library')['source']}); pass that one with --library")
        (self.store.folder / "config.json").write_text(config.to_json_best_effort(indent=2))
        self.plan: Plan = plan_from_config(config.teach)
        self.teaching = Teaching(config, library)
        self.sim = learner_sim_config(config.sim)
        self._set_token(token)
        self.consent, _ = entry.consent_text(self.store.folder,
                                              config.teach.coach.consent_file)
        self.participants: dict[str, Participant] = {}
        for info in self.store.participants():
            self._load(info)

    def _set_token(self, token: str | None) -> None:
        """The experimenter token: ``token`` if given (it replaces the study's), else the
        study's (kept as its SHA-256: ``self.token`` is then None, the experimenter has it),
        else a new random one."""
        saved = self.store.meta("token_sha256")
        if token is None and saved is None:
            token = secrets.token_urlsafe(18)
        if token is not None:
            digest = store_lib.token_digest(token)
            if saved is not None and saved != digest:
                log.warning("the experimenter token is replaced: pages opened with the old "
                            "one must be opened again with the new one")
            if saved != digest:
                self.store.set_meta("token_sha256", digest)
            saved = digest
        self.token, self.token_sha256 = token, saved

    def authorised(self, token) -> bool:
        """Whether ``token`` (any text) is the experimenter's."""
        if not isinstance(token, str) or not token:
            return False
        return secrets.compare_digest(store_lib.token_digest(token).encode(),
                                      self.token_sha256.encode())

    def _load(self, info: dict) -> Participant:
        session = Session(self.teaching, self.plan, info["group"], info["seed"])
        session.replay(self.store.rounds(info["participant"]))
        p = Participant(info, session)
        p.store = self.store
        self.participants[p.secret] = p
        return p

    def by_external_id(self, external_id: str) -> Participant | None:
        return next((p for p in self.participants.values()
                     if p.info.get("external_id") == external_id), None)

    def add(self, participant: str, group: str | None = None,
            external_id: str | None = None) -> Participant:
        if not isinstance(participant, str) or not PARTICIPANT_ID.fullmatch(participant):
            raise MessageError(f"participant: {shown(participant)} must be 1-32 letters, "
                               "digits, '_' or '-'")
        if group in (None, "", "balanced"):
            counts = {g: 0 for g in GROUPS}
            for p in self.participants.values():
                counts[p.group] += 1
            fewest = min(counts.values())
            group = random.SystemRandom().choice([g for g in GROUPS if counts[g] == fewest])
        if group not in GROUPS:
            raise MessageError(f"group: {shown(group)} must be balanced or one of "
                               f"{', '.join(GROUPS)}")
        try:
            self.store.add_participant(participant, group, secrets.randbits(31), external_id)
        except store_lib.StoreError as e:
            raise MessageError(str(e)) from None
        info = next(i for i in self.store.participants() if i["participant"] == participant)
        return self._load(info)

    def table(self) -> dict:
        c = self.sim
        return {"length": c.table.length, "width": c.table.width,
                "puck_radius": c.table.puck_radius, "mallet_radius": c.table.mallet_radius,
                "goal_center": list(c.goal.center), "goal_size": list(c.goal.size),
                "serve_x": c.table.length / 2 - c.serve.distance_from_coach_end,
                "hand_x": -c.table.length / 2 + c.hand.init_x_from_learner_end,
                "hand_max_x": c.hand.max_x,
                "coach_mallet": list(mjcf.coach_mallet_xy(c)) if c.coach.enabled else None,
                "max_speed": c.hand.max_speed,
                "serve_delay_s": self.config.teach.coach.serve_delay_s}

    # --- the participant's page ---------------------------------------------------------------
    def status(self, p: Participant) -> dict:
        s = p.session
        msg = {"type": "status", "phase": p.phase(), "participant": p.id,
               "played": s.played, "num_rounds": s.plan.num_rounds, "stage": s.stage,
               "table": self.table()}
        if msg["phase"] == "rest":
            msg["rest_s"] = round(p.rest_remaining(), 1)
        if msg["phase"] in ("lesson", "playing"):
            msg["lesson"] = s.lesson()._asdict()
        coach = self.config.teach.coach
        if msg["phase"] == "consent":
            msg["consent"] = entry.paragraphs(self.consent)
        elif msg["phase"] == "demographics":
            msg["demographics"] = list(entry.DEMOGRAPHICS)
        elif msg["phase"] == "instructions":
            msg["comprehension"] = entry.comprehension_form() if coach.comprehension else []
        elif msg["phase"] == "device":
            msg["device"] = {"min_refresh_hz": coach.min_refresh_hz,
                             "pointer_types": list(coach.pointer_types)}
        elif msg["phase"] == "questionnaire":
            msg["questionnaire"] = questionnaires.form(p.group)
        elif msg["phase"] == "done":
            code = p.info.get("completion_code") or ""
            msg["completion"] = {"code": code,
                                 "url": entry.completion_url(coach.completion_url, code)}
        if msg["phase"] in ("device", "lesson", "playing", "rest"):
            msg["fullscreen"] = coach.fullscreen
        return msg

    async def reply_error(self, ws, message: str) -> None:
        with contextlib.suppress(Exception):
            await ws.send_text(json.dumps({"type": "error", "message": message}))

    async def send(self, p: Participant, msg: dict) -> None:
        ws = p.socket
        if ws is not None:
            with contextlib.suppress(Exception):
                await ws.send_text(json.dumps(msg))

    async def handle(self, p: Participant, msg) -> None:
        """Apply one page message, or raise MessageError."""
        if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
            raise MessageError("a message must be a JSON object with a 'type'")
        kind = msg["type"]
        if kind == "stats":
            lesson = p.session.lesson() if p.task is not None else None
            if lesson is None or msg.get("round") != lesson.round:
                return  # a round that ended: its figures are committed already
            p.page = {"fps": round(_number(msg, "fps", 0, 1000), 2)}
            if msg.get("latency_ms") is not None:  # none: the pointer did not move
                p.page["latency_ms"] = round(_number(msg, "latency_ms", 0, 600_000), 2)
            return
        if kind == "focus":
            event = msg.get("event")
            if event not in FOCUS_EVENTS:
                raise MessageError(f"focus: field 'event' must be one of "
                                   f"{', '.join(FOCUS_EVENTS)}, got {shown(event)}")
            if event in LOST_FOCUS:
                p.focus_lost += 1
            if p.events_in_round < MAX_EVENTS_PER_ROUND:
                p.events_in_round += 1
                self.store.add_events(p.id, p.round_in_play(),
                                      [(time.time(), event, p.phase())])
            return
        if kind == "pointer":
            seq = msg.get("seq")
            if isinstance(seq, bool) or not isinstance(seq, int) or seq <= p.seq:
                raise MessageError(f"pointer: 'seq' must be an integer above {p.seq} (a "
                                   f"replayed or reordered message), got {seq!r}")
            c = self.sim.table
            x = _number(msg, "x", -c.length / 2 - 0.5, c.length / 2 + 0.5)
            y = _number(msg, "y", -c.width / 2 - 0.5, c.width / 2 + 0.5)
            t = _number(msg, "t")
            p.seq, p.pointer = seq, (x, y, t)
            return
        phase = p.phase()
        coach = self.config.teach.coach
        if kind == "consent":
            if phase != "consent":
                raise MessageError(f"consent: nothing to consent to now ({phase})")
            if msg.get("agree") is not True:
                raise MessageError("consent: field 'agree' must be true (to take part, agree "
                                   "to the consent text)")
            p.info["consent"] = time.time()
            self.store.set_participant(p.id, consent=p.info["consent"])
        elif kind == "demographics":
            if phase != "demographics":
                raise MessageError(f"demographics: not asked now ({phase})")
            try:
                answers = entry.check_demographics(msg.get("answers"))
            except ValueError as e:
                raise MessageError(str(e)) from None
            p.info["demographics"] = answers
            self.store.set_participant(p.id, demographics=answers)
        elif kind == "start":
            if phase != "instructions":
                raise MessageError(f"start: the session is past its instructions ({phase})")
            wrong = []
            if coach.comprehension:
                try:
                    wrong = entry.check_comprehension(msg.get("comprehension"))
                except ValueError as e:
                    raise MessageError(str(e)) from None
            attempts = [*(p.info.get("comprehension") or []),
                        {"time": time.time(), "passed": not wrong, "wrong": wrong}]
            p.info["comprehension"] = attempts
            self.store.set_participant(p.id, comprehension=attempts)
            if wrong:
                raise MessageError("Not quite: please read the instructions again. Check your "
                                   "answer to: " + " / ".join(wrong))
            p.started = True
        elif kind == "device":
            if phase != "device":
                raise MessageError(f"device: no device check now ({phase})")
            try:
                device, why = entry.check_device(msg, coach.min_refresh_hz, coach.pointer_types)
            except ValueError as e:
                raise MessageError(str(e)) from None
            if why:
                self.store.add_events(p.id, 0, [(time.time(), "device_refused", why)])
                raise MessageError(why)
            p.info["device"] = device
            self.store.set_participant(p.id, device=device)
        elif kind == "ready":
            lesson = p.session.lesson() if phase == "lesson" else None
            if lesson is None:
                raise MessageError(f"ready: no round to serve now (the session is {phase})")
            if msg.get("round") != lesson.round:
                raise MessageError(f"ready: 'round' must be {lesson.round}, the next round, got "
                                   f"{shown(msg.get('round'))}")
            p.page, p.events_in_round = {}, 0
            p.task = asyncio.create_task(self.play(p, lesson))
            return
        elif kind == "answers":
            if phase != "questionnaire":
                raise MessageError(f"answers: no questionnaire to answer now ({phase})")
            answers = check_answers(msg.get("answers"), p.group)
            code = entry.completion_code(coach.completion_code)
            self.store.set_answers(p.id, answers, code)
            p.answers, p.status = answers, "done"
            p.info["completion_code"] = code
        else:
            raise MessageError(f"unknown message type {shown(kind)}: consent, demographics, "
                               "start, device, ready, pointer, stats, focus or answers")
        await self.send(p, self.status(p))

    async def play(self, p: Participant, lesson) -> None:
        """One round in real time; committed when it ends (a round cut short is not)."""
        coach = self.config.teach.coach
        try:
            await self._play(p, lesson, coach)
        except Exception:  # a bug must not pass silently: the page hears of it, the log shows it
            log.exception("round %s of %s failed", lesson.round, p.id)
            await self.send(p, {"type": "error", "message": "the round failed on the server; "
                                "it was not recorded"})
        finally:
            p.task = None
        await self.send(p, self.status(p))

    async def _play(self, p: Participant, lesson, coach) -> None:
        if p.live is None:  # each participant plays on a table of their own
            p.live = LiveRound(self.sim)
        live = p.live
        live.reset(lesson.serve)
        await self.send(p, self.status(p))
        await self.send(p, self.frame(live, p))
        await asyncio.sleep(coach.serve_delay_s)
        loop = asyncio.get_running_loop()
        parts = int(coach.frames_per_control_step)
        sizes = np.diff(np.linspace(0, live.n_substeps, parts + 1).round().astype(int))
        tick = loop.time()
        echo = None
        while not live.done:
            if p.status == "aborted" or p.socket is None:
                return  # the round in flight is lost, nothing is written
            target = p.pointer[:2] if p.pointer else live.hand()[:2]
            echo = p.pointer[2] if p.pointer else echo
            action = live.toward(target)
            for n in sizes:
                live.step(action, int(n))
                await self.send(p, self.frame(live, p, echo))
                tick += live.control_dt / parts
                await asyncio.sleep(max(0.0, tick - loop.time()))
        s_h = live.hitting_state
        row = {"participant": p.id, "group": p.group, "stage": lesson.stage,
               "round": lesson.round, "serve_vx": lesson.serve[0],
               "serve_vy": lesson.serve[1], "skill": lesson.skill,
               "instruction": int(lesson.instruction), "outcome": int(live.goal),
               "strike_angle": None if s_h is None else math.atan2(s_h[3], s_h[2]),
               "strike_speed": None if s_h is None else math.hypot(s_h[2], s_h[3]),
               "arm": lesson.arm}
        await asyncio.to_thread(self.store.commit_round, row, live.samples,
                                self.page_record(p))
        p.session.record(lesson, live.goal)
        result = {"type": "result", "round": lesson.round, "goal": live.goal,
                  "hit": live.hit, "bank": live.bank}
        await self.send(p, result)

    def page_record(self, p: Participant) -> dict:
        """What the page measured in the round in flight, for its commit (focus losses since
        the last commit)."""
        out = {**p.page, "focus_lost": p.focus_lost}
        p.focus_lost = 0
        return out

    def frame(self, live: LiveRound, p: Participant, echo=None) -> dict:
        puck, hand, coach = live.puck(), live.hand(), live.coach_mallet()
        return {"type": "frame", "t": round(live.time, 4),
                "puck": [round(float(v), 5) for v in puck[:2]],
                "hand": [round(float(v), 5) for v in hand[:2]],
                "coach": None if coach is None else [round(float(v), 5) for v in coach],
                "echo": echo,
                "hit": live.hit, "goal": live.goal}


def make_app(coach: Coach):
    """The Starlette app of ``coach``."""
    from starlette.applications import Starlette  # noqa: PLC0415
    from starlette.responses import (  # noqa: PLC0415
        FileResponse,
        JSONResponse,
        PlainTextResponse,
        RedirectResponse,
    )
    from starlette.routing import Mount, Route, WebSocketRoute  # noqa: PLC0415
    from starlette.staticfiles import StaticFiles  # noqa: PLC0415

    def authorised(request) -> bool:
        token = request.query_params.get("token") or request.headers.get(
            "authorization", "").removeprefix("Bearer ")
        return coach.authorised(token)

    def denied(page: bool = False):
        why = ("this experimenter token is not the study's: open the experimenter link with the "
               "token printed when the study was created (or restart with --new-token)")
        if page:
            return PlainTextResponse(why, status_code=403)
        return JSONResponse({"error": why, "reason": "token"}, status_code=403)

    def record_external_id(p: Participant, request) -> None:
        if p.info.get("external_id"):
            return
        for name in coach.config.teach.coach.participant_id_params:
            value = request.query_params.get(name)
            if value and EXTERNAL_ID.fullmatch(value):  # (else not recorded: a typo'd link)
                p.info["external_id"] = value
                coach.store.set_participant(p.id, external_id=p.info["external_id"])
                return

    async def participant_page(request):
        p = coach.participants.get(request.path_params["secret"])
        if p is None:
            return PlainTextResponse("no such participant link", status_code=404)
        record_external_id(p, request)
        return FileResponse(STATIC / "participant.html")

    async def join(request):
        c = coach.config.teach.coach
        if not c.open_enrolment:
            return PlainTextResponse("this study takes no participants by link; ask the "
                                     "experimenter for yours", status_code=404)
        name, value = next(((n, request.query_params[n]) for n in c.participant_id_params
                            if request.query_params.get(n)), (None, None))
        if value is None:
            return PlainTextResponse("the link must carry your participant ID as one of the "
                                     f"URL parameters {', '.join(c.participant_id_params)}",
                                     status_code=400)
        if not PARTICIPANT_ID.fullmatch(value):
            return PlainTextResponse(f"URL parameter {name}: {shown(value)} must be 1-32 "
                                     "letters, digits, '_' or '-'", status_code=400)
        p = coach.by_external_id(value)
        if p is None:
            try:
                p = coach.add(value, external_id=value)
            except MessageError:
                return PlainTextResponse(f"URL parameter {name}: this ID is taken; ask the "
                                         "experimenter", status_code=409)
        return RedirectResponse(f"/p/{p.secret}", status_code=303)

    async def experimenter_page(request):
        return FileResponse(STATIC / "experimenter.html") if authorised(request) else denied(
            page=True)

    async def api_participants(request):
        if not authorised(request):
            return denied()
        if request.method == "POST":
            try:
                body = json.loads(await request.body())
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError, ValueError):
                return JSONResponse({"error": "the body must be JSON"}, status_code=400)
            if not isinstance(body, dict):
                return JSONResponse({"error": "the body must be a JSON object"}, status_code=400)
            extra = [k for k in body if k not in ("participant", "group")]
            if extra:
                return JSONResponse({"error": f"unknown field(s) {', '.join(map(shown, extra[:3]))}"
                                     "; expected participant and group"}, status_code=400)
            try:
                p = coach.add(body.get("participant"), body.get("group"))
            except MessageError as e:
                return JSONResponse({"error": str(e)}, status_code=400)
            return JSONResponse(p.summary())
        return JSONResponse([p.summary() for p in coach.participants.values()])

    async def api_action(request):
        if not authorised(request):
            return denied()
        p = next((q for q in coach.participants.values()
                  if q.id == request.path_params["participant"]), None)
        action = request.path_params["action"]
        if p is None:
            return JSONResponse({"error": "no such participant"}, status_code=404)
        if action == "pause":
            p.paused = True
        elif action == "resume":
            p.paused = False
        elif action == "skip_rest":
            p.skip_rest()
        elif action == "abort":
            p.status = "aborted"
            coach.store.set_status(p.id, "aborted")
        else:
            return JSONResponse({"error": f"unknown action {shown(action)}: pause, resume, "
                                          "skip_rest or abort"}, status_code=400)
        await coach.send(p, coach.status(p))
        return JSONResponse(p.summary())

    async def api_export(request):
        if not authorised(request):
            return denied()
        files = await asyncio.to_thread(store_lib.export, coach.store,
                                        coach.store.folder / "export", coach.plan.num_rounds)
        return JSONResponse({k: str(v) for k, v in files._asdict().items()})

    async def socket(ws):
        p = coach.participants.get(ws.path_params["secret"])
        if p is None:
            await ws.close(code=4404)
            return
        await ws.accept()
        if p.socket is not None:  # a newer page takes over
            with contextlib.suppress(Exception):
                await p.socket.close(code=4000)
        p.socket, p.seq = ws, -1
        await coach.send(p, coach.status(p))
        try:
            while True:
                message = await ws.receive()
                if message["type"] == "websocket.disconnect":
                    break
                try:
                    await coach.handle(p, parse_message(message.get("text")))
                except MessageError as e:
                    await coach.reply_error(ws, str(e))
                except Exception:  # a bug: logged once, the page told, the connection kept
                    log.exception("a message from %s could not be applied", p.id)
                    await coach.reply_error(ws, "the server could not apply this message")
        except Exception:  # the connection broke mid-reply
            pass
        finally:
            if p.socket is ws:
                p.socket = None

    async def rest_ticker():
        """Tell the pages when a rest ends (they count down on their own)."""
        while True:
            await asyncio.sleep(0.5)
            for p in coach.participants.values():
                if p.socket is not None and p.rest_until is not None and p.task is None:
                    if p.rest_remaining() <= 0:
                        await coach.send(p, coach.status(p))

    @contextlib.asynccontextmanager
    async def lifespan(app):
        task = asyncio.create_task(rest_ticker())
        yield
        task.cancel()
        for p in coach.participants.values():  # rounds in flight are not committed
            if p.task is not None:
                p.task.cancel()

    routes = [
        Route("/p/{secret}", participant_page),
        Route("/join", join),
        Route("/experimenter", experimenter_page),
        Route("/api/participants", api_participants, methods=["GET", "POST"]),
        Route("/api/participants/{participant}/{action}", api_action, methods=["POST"]),
        Route("/api/export", api_export, methods=["POST"]),
        WebSocketRoute("/ws/{secret}", socket),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    return Starlette(routes=routes, lifespan=lifespan)


class Stopped(Exception):
    """SIGTERM reached the server (after uvicorn's graceful shutdown)."""


def _stop(signum, frame):
    raise Stopped(signal.Signals(signum).name)


def serve(coach: Coach, host: str = "127.0.0.1", port: int = 8765) -> str | None:
    """Run the server until SIGINT or SIGTERM, then close the study database (its ``-wal``
    file is folded into ``study.sqlite``). Logs the experimenter's address with its token
    (the command line shows it). Returns the signal's name that stopped it (None: uvicorn
    stopped by itself)."""
    import uvicorn  # noqa: PLC0415

    app = make_app(coach)
    log.info("study folder: %s (%d participants)", coach.store.folder, len(coach.participants))
    if coach.token is not None:
        log.info("experimenter page: http://%s:%s/experimenter?token=%s", host, port, coach.token)
    else:
        log.info("experimenter page: http://%s:%s/experimenter?token=TOKEN with the token "
                 "printed when this study was created (kept in the study folder as a hash; "
                 "--new-token makes a new one)", host, port)
    # uvicorn shuts down gracefully on SIGINT and SIGTERM, then raises the signal again with
    # the handlers it found: these, so the database is closed, not left to the default action
    previous = {sig: signal.signal(sig, _stop) for sig in (signal.SIGTERM, signal.SIGINT)}
    stopped = None
    try:
        # (a frame over uvicorn's ws_max_size, 16 MiB, is closed with code 1009; a smaller
        # one over MAX_MESSAGE_CHARS gets an error reply)
        uvicorn.run(app, host=host, port=port, log_level="warning", ws="websockets-sansio")
    except Stopped as e:
        stopped = str(e)
    except KeyboardInterrupt:
        stopped = "SIGINT"
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        coach.store.close()
    return stopped
