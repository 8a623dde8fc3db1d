"""The browser coach's web server (Starlette on uvicorn): Play-to-Coach with real people.

* ``/p/{secret}``: the participant's page. It draws the table to scale and the pointer moves the
  participant's mallet (the MJCF's hand mallet, which stops at the centre line: ``sim.hand.max_x``);
  the physics is the project's MJCF in C MuJoCo (``mjxcoach.sim.live``), stepped here at the
  sim's dt in real time, one control period per pointer command; the page receives
  ``frames_per_control_step`` frames per control period. The robot's mallet is drawn where the
  simulation has it (``sim.coach``: a body the puck bounces off, clear of the goal).
* ``/experimenter?token=...``: each participant's stage, round and success rates, live; add a
  participant (group balanced at random, or set), pause, resume, skip a rest, abort, export.
  The token is printed when the server starts; participant links are unguessable.

Messages (JSON over one websocket per participant page, ``/ws/{secret}``). From the page:
``start`` (after the instructions), ``ready`` (serve the next round; ``round`` must be the
next round's number), ``pointer`` (``x``, ``y`` in table metres; ``seq`` increasing; ``t`` the
page's clock, echoed in frames for the latency figure), ``answers`` (the questionnaires).
Anything else, a malformed field, a stale ``seq`` or a ``ready`` for another round gets an
``error`` message and changes nothing. To the page: ``status`` (the phase: ``instructions``,
``rest``, ``lesson``, ``playing``, ``questionnaire``, ``done``, ``paused``, ``aborted``),
``frame`` (puck, the participant's mallet ``hand``, the robot's mallet ``coach`` (null where the
table has none), time) and ``result`` (the round's outcome). ``status`` carries the ``table``
(its geometry, the robot's mallet's place ``coach_mallet`` and the hand's reach ``hand_max_x``).

Each round is committed to the study database (``mjxcoach.teach.coach.store``) before the next
serve; on a restart the sessions are rebuilt from it (``Session.replay``) and a participant's
link resumes where they were, at the first round not committed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import pathlib
import random
import re
import secrets
import time

import numpy as np

from mjxcoach.sim import mjcf
from mjxcoach.sim.live import LiveRound
from mjxcoach.teach import questionnaires
from mjxcoach.teach.coach import store as store_lib
from mjxcoach.teach.coach.session import Plan, Session, Teaching, plan_from_config
from mjxcoach.teach.config import GROUPS
from mjxcoach.teach.mjx_rounds import learner_sim_config

STATIC = pathlib.Path(__file__).with_name("static")
PARTICIPANT_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")
ANSWER_RANGES = questionnaires.RANGES


class MessageError(ValueError):
    """A message from a page that cannot be applied; sent back as an ``error``."""


def _number(msg: dict, field: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    value = msg.get(field)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MessageError(f"{msg.get('type')}: field {field!r} must be a finite number, got "
                           f"{value!r}")
    if not lo <= value <= hi:
        raise MessageError(f"{msg.get('type')}: field {field!r} must be in [{lo}, {hi}], got "
                           f"{value!r}")
    return float(value)


def check_answers(answers) -> dict:
    """The questionnaire answers as numbers, every item present and in range, else a
    MessageError naming the item."""
    if not isinstance(answers, dict):
        raise MessageError("answers: must be an object of item -> number")
    out = {}
    for item, (lo, hi) in ANSWER_RANGES.items():
        value = answers.get(item)
        if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
            raise MessageError(f"answers: item {item!r} must be a number in [{lo}, {hi}], got "
                               f"{value!r}")
        out[item] = value
    return out


class Participant:
    """A participant's live state: the session, the phase, the connected page."""

    def __init__(self, info: dict, session: Session):
        self.id, self.secret, self.group = info["participant"], info["secret"], info["group"]
        self.status = info["status"]
        self.answers = info["answers"]
        self.session = session
        self.started = session.played > 0
        self.paused = False
        self.rest_until = None  # time.time() when the current rest ends
        self.rest_done_at = -1  # the protocol index whose rest has been taken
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
        if not self.started:
            return "instructions"
        if s.finished:
            return "done" if self.answers else "questionnaire"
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
        left = self.rest_until - time.time()
        if left <= 0:
            self.rest_done_at, self.rest_until = s.index, None
            return 0.0
        return left

    def skip_rest(self) -> None:
        self.rest_done_at, self.rest_until = self.session.index, None

    def summary(self) -> dict:
        s = self.session
        rates = {stage: k / n if n else None for stage, (k, n) in s.successes.items()}
        return {"participant": self.id, "group": self.group, "phase": self.phase(),
                "stage": s.stage, "round": s.index + 1 if not s.finished else None,
                "played": s.played, "num_rounds": s.plan.num_rounds,
                "success": rates, "link": f"/p/{self.secret}", "connected": self.socket
                is not None}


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
                                            "s0": np.asarray(library.s0).tolist()})
        else:
            for key in ("teach", "sim"):
                if saved.get(key) != mine.get(key):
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
        self.token = token or secrets.token_urlsafe(18)
        self.participants: dict[str, Participant] = {}
        for info in self.store.participants():
            self._load(info)

    def _load(self, info: dict) -> Participant:
        session = Session(self.teaching, self.plan, info["group"], info["seed"])
        session.replay(self.store.rounds(info["participant"]))
        p = Participant(info, session)
        self.participants[p.secret] = p
        return p

    def add(self, participant: str, group: str | None = None) -> Participant:
        if not isinstance(participant, str) or not PARTICIPANT_ID.fullmatch(participant):
            raise MessageError(f"participant: {participant!r} must be 1-32 letters, digits, "
                               "'_' or '-'")
        if group in (None, "", "balanced"):
            counts = {g: 0 for g in GROUPS}
            for p in self.participants.values():
                counts[p.group] += 1
            fewest = min(counts.values())
            group = random.SystemRandom().choice([g for g in GROUPS if counts[g] == fewest])
        if group not in GROUPS:
            raise MessageError(f"group: {group!r} must be balanced or one of {', '.join(GROUPS)}")
        try:
            self.store.add_participant(participant, group, secrets.randbits(31))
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
        return msg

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
        if kind == "start":
            if phase != "instructions":
                raise MessageError(f"start: the session is past its instructions ({phase})")
            p.started = True
        elif kind == "ready":
            lesson = p.session.lesson() if phase == "lesson" else None
            if lesson is None:
                raise MessageError(f"ready: no round to serve now (the session is {phase})")
            if msg.get("round") != lesson.round:
                raise MessageError(f"ready: 'round' must be {lesson.round}, the next round, got "
                                   f"{msg.get('round')!r}")
            p.task = asyncio.create_task(self.play(p, lesson))
            return
        elif kind == "answers":
            if phase != "questionnaire":
                raise MessageError(f"answers: no questionnaire to answer now ({phase})")
            answers = check_answers(msg.get("answers"))
            self.store.set_answers(p.id, answers)
            p.answers, p.status = answers, "done"
        else:
            raise MessageError(f"unknown message type {kind!r}: start, ready, pointer or answers")
        await self.send(p, self.status(p))

    async def play(self, p: Participant, lesson) -> None:
        """One round in real time; committed when it ends (a round cut short is not)."""
        coach = self.config.teach.coach
        try:
            await self._play(p, lesson, coach)
        except Exception:  # a bug must not pass silently: the page hears of it, the log shows it
            import traceback  # noqa: PLC0415

            traceback.print_exc()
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
        await asyncio.to_thread(self.store.commit_round, row, live.samples)
        p.session.record(lesson, live.goal)
        result = {"type": "result", "round": lesson.round, "goal": live.goal,
                  "hit": live.hit, "bank": live.bank}
        await self.send(p, result)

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
    from starlette.responses import FileResponse, JSONResponse, PlainTextResponse  # noqa: PLC0415
    from starlette.routing import Mount, Route, WebSocketRoute  # noqa: PLC0415
    from starlette.staticfiles import StaticFiles  # noqa: PLC0415
    from starlette.websockets import WebSocketDisconnect  # noqa: PLC0415

    def authorised(request) -> bool:
        token = request.query_params.get("token") or request.headers.get(
            "authorization", "").removeprefix("Bearer ")
        return secrets.compare_digest(str(token), coach.token)

    def denied():
        return PlainTextResponse("a valid experimenter token is needed (printed when the "
                                 "server started)", status_code=403)

    async def participant_page(request):
        if request.path_params["secret"] not in coach.participants:
            return PlainTextResponse("no such participant link", status_code=404)
        return FileResponse(STATIC / "participant.html")

    async def experimenter_page(request):
        return FileResponse(STATIC / "experimenter.html") if authorised(request) else denied()

    async def api_participants(request):
        if not authorised(request):
            return denied()
        if request.method == "POST":
            try:
                body = await request.json()
            except json.JSONDecodeError:
                return JSONResponse({"error": "the body must be JSON"}, status_code=400)
            if not isinstance(body, dict):
                return JSONResponse({"error": "the body must be a JSON object"}, status_code=400)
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
            return JSONResponse({"error": f"unknown action {action!r}: pause, resume, "
                                          "skip_rest or abort"}, status_code=400)
        await coach.send(p, coach.status(p))
        return JSONResponse(p.summary())

    async def api_export(request):
        if not authorised(request):
            return denied()
        rounds, answers = store_lib.export(coach.store, coach.store.folder / "export")
        return JSONResponse({"rounds": str(rounds), "answers": str(answers)})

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
                text = await ws.receive_text()
                try:
                    try:
                        msg = json.loads(text)
                    except json.JSONDecodeError:
                        raise MessageError("a message must be JSON") from None
                    await coach.handle(p, msg)
                except MessageError as e:
                    await ws.send_text(json.dumps({"type": "error", "message": str(e)}))
        except WebSocketDisconnect:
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

    routes = [
        Route("/p/{secret}", participant_page),
        Route("/experimenter", experimenter_page),
        Route("/api/participants", api_participants, methods=["GET", "POST"]),
        Route("/api/participants/{participant}/{action}", api_action, methods=["POST"]),
        Route("/api/export", api_export, methods=["POST"]),
        WebSocketRoute("/ws/{secret}", socket),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    return Starlette(routes=routes, lifespan=lifespan)


def serve(coach: Coach, host: str = "127.0.0.1", port: int = 8765) -> None:
    """Run the server until interrupted; prints the experimenter's address with its token."""
    import uvicorn  # noqa: PLC0415

    app = make_app(coach)
    print(f"study folder: {coach.store.folder} ({len(coach.participants)} participants)")
    print(f"experimenter page: http://{host}:{port}/experimenter?token={coach.token}",
          flush=True)
    uvicorn.run(app, host=host, port=port, log_level="warning", ws="websockets-sansio")
