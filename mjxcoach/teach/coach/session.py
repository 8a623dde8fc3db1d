"""One participant's session in the browser coach: the paper's protocol and the teacher.

The teacher is the simulated study's (``mjxcoach.teach.curricula.make_teacher``: ZPDES over
skills or serve bins, or random), updated with the participant's real outcomes. Its random
streams come from the participant's seed the way ``mjxcoach.teach.study`` draws them (a key per
round, split into the selection, the serve and the update), so a session is a pure function of
the seed and the outcomes: a restarted server rebuilds every session by replaying the committed
rounds through the teacher, and checks that each replayed lesson is the one that was played.

Protocol (``teach.coach``): ``rounds`` = practice, trial, training and evaluation rounds; random
serves outside training; in training the group's lesson (the skill's serve and the red arrow
``s_h`` with its expected path for ``random_skill`` and ``play_to_coach``, a bin's centre for
``partition``, a random serve for ``random``). Rests: ``rest_between_stages_s`` between
stages, ``rest_in_training_s`` once within training after ``rest_in_training_after`` rounds
(0: half way; -1: none). ZPDES may run out of arms (every skill mastered): training then ends
early, as in the simulated study, and the evaluation rounds keep their protocol numbers.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.sim import analytic
from mjxcoach.skills.library import skill_paths
from mjxcoach.teach import curricula
from mjxcoach.teach.config import GROUPS, STAGES
from mjxcoach.teach.data import arm_name
from mjxcoach.teach.zpdes import zpdes_params


class Plan(NamedTuple):
    """The rounds of a session: stage per round (0-based index) and where the rests are."""

    stages: tuple  # (T,) stage name per round
    rests: dict  # round index -> seconds of rest before it

    @property
    def num_rounds(self) -> int:
        return len(self.stages)


def plan_from_config(teach) -> Plan:
    c = teach.coach
    counts = tuple(int(n) for n in c.rounds)
    stages = tuple(s for s, n in zip(STAGES, counts) for _ in range(n))
    rests, start = {}, 0
    for n in counts[:-1]:
        start += n
        if n and start < len(stages):
            rests[start] = float(c.rest_between_stages_s)
    after = int(c.rest_in_training_after)
    training = counts[2]
    if after >= 0 and training > 1:
        at = counts[0] + counts[1] + (training // 2 if after == 0 else after)
        rests[at] = float(c.rest_in_training_s)
    rests = {k: v for k, v in rests.items() if v > 0}
    return Plan(stages, rests)


class Lesson(NamedTuple):
    """What the coach plays in a round (plain Python values: the page's and the database's)."""

    round: int  # 1-based protocol round
    stage: str
    serve: tuple  # (vx, vy)
    arm: int  # skill or bin taught, -1 none
    skill: str  # rounds.csv name of the taught arm ("" none)
    instruction: bool  # the red arrow is shown
    hitting_state: tuple | None  # s_h shown
    path: list | None  # the expected path from s_h (points)


class Teaching:
    """The teacher of one group over the library, jitted once and shared by the sessions."""

    def __init__(self, config, library):
        self.config = config
        self.library = library
        self.serves = curricula.serve_range(config.sim)
        z = config.teach.zpdes
        # one factorial teacher: the groups differ only in its two factors at init
        self.teacher = curricula.make_factorial_teacher(
            library, self.serves, int(config.sim.serve.num_bins), int(z.zone_size),
            int(z.window), int(z.tau))
        self._params = zpdes_params(z.zone_size, z.window, z.tau, z.temperature)
        self._select = jax.jit(self.teacher.select)
        self._update = jax.jit(self.teacher.update)
        self._random_serve = jax.jit(lambda k: curricula.random_serve(k, self.serves))
        spec = analytic.table_spec(config.sim, config.teach.rounds.max_bounces)
        self.paths = skill_paths(spec, library)
        # compile now, not while the first participant waits
        key = jax.random.PRNGKey(0)
        state = self.init(GROUPS[-1], key)
        self._update(state, self._select(state, key), jnp.asarray(True), key)
        self._random_serve(key)

    def init(self, group: str, key):
        return self.teacher.init(key, *curricula.FACTORS[group], self._params)


class Session:
    """One participant's protocol state: ``lesson()`` is the next round to play,
    ``record(lesson, outcome)`` moves on. Rebuild a session by :meth:`replay` of its rows."""

    def __init__(self, teaching: Teaching, plan: Plan, group: str, seed: int):
        if group not in GROUPS:
            raise ValueError(f"group={group!r} is invalid: must be one of {', '.join(GROUPS)}")
        self.teaching, self.plan, self.group = teaching, plan, group
        self.decomposition = curricula.FACTORS[group][0]
        key = jax.random.PRNGKey(int(seed))
        k_teacher, k_rounds = jax.random.split(key)
        self._keys = jax.random.split(k_rounds, max(plan.num_rounds, 1))
        self.state = teaching.init(group, k_teacher)
        self.index = 0  # next protocol round (0-based)
        self.played = 0
        self.successes = {s: [0, 0] for s in STAGES}  # stage -> [successes, rounds]
        self._pending = None

    @property
    def finished(self) -> bool:
        return self.index >= self.plan.num_rounds

    @property
    def stage(self) -> str | None:
        return None if self.finished else self.plan.stages[self.index]

    def rest_before(self) -> float:
        """Seconds of rest before the next round (0 for none)."""
        return 0.0 if self.finished else self.plan.rests.get(self.index, 0.0)

    def lesson(self) -> Lesson | None:
        """The next round's lesson (the same until :meth:`record`), or None when the
        protocol is over. Training rounds ZPDES can no longer teach are skipped."""
        if self._pending is not None:
            return self._pending[0]
        t = self.teaching
        while not self.finished:
            stage = self.plan.stages[self.index]
            k_select, k_serve, k_update = jax.random.split(self._keys[self.index], 3)
            if stage == "training":
                lesson = t._select(self.state, k_select)
                if not bool(lesson.played):  # Algorithm 1 breaks: training is over
                    self.index = self.plan.stages.index("evaluation")
                    continue
                serve = np.asarray(lesson.serve, float)
                arm = int(lesson.arm)
                shown = bool(lesson.instruction)
                s_h = tuple(float(v) for v in np.asarray(lesson.hitting_state)) if shown else None
                path = t.paths[int(lesson.skill)] if shown else None
            else:
                lesson, serve = None, np.asarray(t._random_serve(k_serve), float)
                arm, shown, s_h, path = -1, False, None, None
            out = Lesson(self.index + 1, stage, (float(serve[0]), float(serve[1])), arm,
                         arm_name(arm, self.decomposition), shown, s_h, path)
            self._pending = (out, lesson, k_update)
            return out
        return None

    def record(self, lesson: Lesson, outcome: bool) -> None:
        """The participant played ``lesson`` with ``outcome``: update the teacher, move on."""
        if self._pending is None or self._pending[0] != lesson:
            raise ValueError(f"round {lesson.round} is not the session's next round")
        _, raw, k_update = self._pending
        if raw is not None:
            self.state = self.teaching._update(self.state, raw, jnp.asarray(bool(outcome)),
                                               k_update)
        tally = self.successes[lesson.stage]
        tally[0] += int(bool(outcome))
        tally[1] += 1
        self.index = lesson.round
        self.played += 1
        self._pending = None

    def replay(self, rows: list[dict]) -> None:
        """Re-run the committed rounds ``rows`` (in round order) through the teacher; each must
        be the lesson this session would play there, else ValueError."""
        for row in rows:
            lesson = self.lesson()
            if lesson is None or lesson.round != row["round"] or lesson.skill != row["skill"] or \
                    not all(math.isclose(a, b, abs_tol=1e-6) for a, b in zip(
                        lesson.serve, (row["serve_vx"], row["serve_vy"]))):
                raise ValueError(f"participant {row['participant']}: committed round "
                                 f"{row['round']} is not the lesson the teacher replays "
                                 f"({lesson}); the study's config or library has changed")
            self.record(lesson, bool(row["outcome"]))
