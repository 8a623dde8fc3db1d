"""The study protocol as one batched rollout: every participant, round, variant (and replication).

Protocol (paper section VI-D; ``teach.protocol``): ``practice`` (5) and ``trial`` (30) rounds
with random serves, ``training`` (100) rounds with the group's variant, ``evaluation`` (50)
rounds with random serves; ``participants_per_group`` (7) in each of the four groups
(``random, partition, random_skill, play_to_coach``). Participant ``p`` is in group
``p // participants_per_group``.

:func:`make_study` returns ``simulate(key, zpdes=None, learner_population=None) -> StudyLogs``
for one study: a ``lax.scan`` over the rounds inside a ``vmap`` over participants;
``jax.vmap(simulate)`` over keys replicates it (one compiled call for R studies). ``zpdes`` (a
``ZPDESParams``, default ``teach.zpdes``) may be traced, so
``jax.vmap(simulate, in_axes=(None, 0))(key, params)`` sweeps the zone size, d, tau and the
temperature in one compiled call (within the maxima given to :func:`make_study`; default the
config values); ``learner_population`` (a ``learners.Population``, default ``teach.learner``)
may be traced too (``teach.calibration``). A round's outcome comes from
``round_fn(serve, strike_velocity)``: the analytic model by default, or the MJX one. The table
is read from the config once, into the analytic round model (``sim.analytic.RoundModel``) that
the default round model and the learner both play on.

Outcomes: improvement = evaluation success rate - trial success rate; skills mastered = arms
(skills, or Partition bins) with 3 consecutive successes among the training rounds that taught
that arm (the paper's Table I; 0 for the Random group, which is taught no arm); learning
curves = success per round.

Round logs are written and read as ``rounds.csv`` by :mod:`mjxcoach.teach.data`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pandas as pd

from mjxcoach.config import require
from mjxcoach.sim import analytic
from mjxcoach.teach import curricula, learners
from mjxcoach.teach import zpdes as zpdes_lib
from mjxcoach.teach.config import GROUPS, STAGES

if TYPE_CHECKING:  # for annotations only
    from mjxcoach.skills.library import SkillLibrary

MASTERY_STREAK = 3  # Table I: three consecutive successes when trained with that skill
# a learning field switched off (make_study's learning_off): tiny rather than 0, as in
# teach.difficulty
LEARNING_OFF = 1e-6


# ``round_fn(serve (2,), strike_velocity (2,)) -> outcome``: the round model a study plays
RoundFn = Callable[[jax.Array, jax.Array], Any]


class Protocol(NamedTuple):
    """Rounds per phase (practice, trial, training, evaluation) and participants per group."""

    practice: int = 5
    trial: int = 30
    training: int = 100
    evaluation: int = 50
    participants_per_group: int = 7

    @property
    def num_rounds(self) -> int:
        return self.practice + self.trial + self.training + self.evaluation

    @property
    def num_participants(self) -> int:
        return len(GROUPS) * self.participants_per_group

    def stages(self) -> np.ndarray:
        """(T,) stage index per round (0 practice, 1 trial, 2 training, 3 evaluation)."""
        counts = (self.practice, self.trial, self.training, self.evaluation)
        return np.repeat(np.arange(len(STAGES)), counts).astype(np.int32)

    def groups(self) -> np.ndarray:
        return np.repeat(np.arange(len(GROUPS)), self.participants_per_group).astype(np.int32)


class StudyLogs(NamedTuple):
    """One study (leading replication axes allowed): P participants x T rounds."""

    group: jax.Array  # (P,) int32 index into GROUPS
    stage: jax.Array  # (T,) int32 index into STAGES
    serve: jax.Array  # (P, T, 2) serve velocity
    arm: jax.Array  # (P, T) int32 skill/bin taught, -1 where none
    skill: jax.Array  # (P, T) int32 skill taught, -1 where none
    instruction: jax.Array  # (P, T) bool
    outcome: jax.Array  # (P, T) bool
    strike: jax.Array  # (P, T, 2) angle (rad), speed (m/s)
    played: jax.Array  # (P, T) bool: False for training rounds after ZPDES ran out of arms
    mastered: jax.Array  # (P, A) bool per arm
    missed: jax.Array | None = None  # (P, T) bool: the learner missed the puck


class StudyOutcomes(NamedTuple):
    trial_rate: jax.Array  # (..., P)
    evaluation_rate: jax.Array  # (..., P)
    improvement: jax.Array  # (..., P)
    mastered: jax.Array  # (..., P) number of arms mastered
    trained_arms: jax.Array  # (..., P) number of distinct arms trained


def protocol_from_config(teach_config: ml_collections.ConfigDict,
                         participants_per_group: int | None = None) -> Protocol:
    """The ``teach.protocol`` rounds per phase, with ``participants_per_group`` (default the
    config's) novices in each of the four groups."""
    p = teach_config.protocol
    n = p.participants_per_group if participants_per_group is None else participants_per_group
    return Protocol(p.practice, p.trial, p.training, p.evaluation, n)


def _at(tree, index):
    return jax.tree.map(lambda v: v[index], tree)


def speculative_scan(propose, commit, play, carry, xs, lookahead: int = 1):
    """``lax.scan`` of ``commit(carry, pending, play(query))`` over ``xs``, where
    ``query, pending = propose(carry, x)`` and ``play`` maps a batch of queries to a batch of
    bools (the round model, vmapped). Returns (final carry, stacked logs), as the scan would.

    With ``lookahead`` L > 1 the rounds go in blocks of L: every carry that the first j
    outcomes of the block can lead to proposes round j (2^j of them), ``play`` runs all
    2^L - 1 queries in one call, and the realised outcomes pick the path. The path is the
    sequential computation itself (same ``xs``), so the result is the same for every L up to
    float rounding, and ``play`` is called L times less often in sequence: for a round model
    whose time is latency, not work (MJX on a GPU), a study is up to L times faster. The rest
    (``propose``, ``commit``) is traced 2^L - 1 times per block: keep L small.
    """

    def block(carry, xs):
        nodes = jax.tree.map(lambda x: x[None], carry)  # level j holds 2^j carries
        levels = []
        for j in range(jax.tree.leaves(xs)[0].shape[0]):
            query, pending = jax.vmap(propose, (0, None))(nodes, _at(xs, j))
            # outcome o of node n leads to child 2 n + o
            children, logs = jax.vmap(jax.vmap(commit, (None, None, 0)), (0, 0, None))(
                nodes, pending, jnp.array([False, True]))
            levels.append((query, logs))
            nodes = jax.tree.map(lambda v: v.reshape(-1, *v.shape[2:]), children)
        hits = play(jax.tree.map(lambda *q: jnp.concatenate(q), *(q for q, _ in levels)))
        node, start, path = 0, 0, []
        for j, (_, logs) in enumerate(levels):
            hit = hits[start + node].astype(jnp.int32)
            path.append(_at(logs, (node, hit)))
            node, start = 2 * node + hit, start + 2 ** j
        return _at(nodes, node), jax.tree.map(lambda *v: jnp.stack(v), *path)

    num_rounds = jax.tree.leaves(xs)[0].shape[0]
    num_blocks, rest = divmod(num_rounds, int(lookahead))
    parts = []
    if num_blocks:
        head = jax.tree.map(lambda v: v[:num_blocks * lookahead].reshape(
            num_blocks, lookahead, *v.shape[1:]), xs)
        carry, logs = jax.lax.scan(block, carry, head)
        parts.append(jax.tree.map(lambda v: v.reshape(-1, *v.shape[2:]), logs))
    if rest:
        carry, logs = block(carry, jax.tree.map(lambda v: v[num_blocks * lookahead:], xs))
        parts.append(logs)
    return carry, jax.tree.map(lambda *v: jnp.concatenate(v), *parts)


def make_study(config: ml_collections.ConfigDict, library: SkillLibrary,
               protocol: Protocol | None = None, round_fn: RoundFn | None = None, *,
               max_zone_size: int | None = None, max_window: int | None = None,
               max_tau: int | None = None,
               learner: learners.Learner | None = None,
               learning_fields: tuple[str, ...] = ()) -> Callable[..., StudyLogs]:
    """``simulate(key, zpdes=None, learner_population=None, learning_off=None) -> StudyLogs``
    for the config ``config`` and skill ``library``.

    ``learner``: a :class:`~mjxcoach.teach.learners.Learner` (``init``, ``act``, ``update``,
    ``sample``; see that module), default the theory ``teach.learner.model`` names. A strike
    it reports as ``missed`` fails whatever the round model says.

    ``zpdes``: :class:`~mjxcoach.teach.zpdes.ZPDESParams` (may be traced; default the config's
    ``teach.zpdes``), each within the static maxima ``max_zone_size``, ``max_window`` and
    ``max_tau`` (default the config's ``zone_size``, ``window`` and ``tau``). Traced values out
    of range are clipped (see :mod:`~mjxcoach.teach.zpdes`); check a concrete sweep first with
    ``zpdes.check_params``. Logs depend on ``max_zone_size`` (it shapes the random draws).

    ``learning_off`` (a bool, may be traced): where true, every participant's
    ``learning_fields`` (fields of the learner's parameters) are set to :data:`LEARNING_OFF`:
    the same people, who no longer learn (:mod:`~mjxcoach.teach.difficulty`); where false,
    the study simulated without it. One compiled program serves both.
    """
    teach = config.teach
    protocol = protocol_from_config(teach) if protocol is None else protocol
    table = analytic.RoundModel.from_config(config.sim, teach.rounds.max_bounces)
    serves = curricula.serve_range(config.sim)
    num_bins = int(config.sim.serve.num_bins)
    z = teach.zpdes
    maxima = {}
    for name, given in (("zone_size", max_zone_size), ("window", max_window), ("tau", max_tau)):
        maxima[name] = int(z[name]) if given is None else int(given)
        require(z[name] <= maxima[name], f"teach.zpdes.{name}", z[name],
                f"must be <= max_{name}={maxima[name]} given to make_study")
    teacher = curricula.make_factorial_teacher(library, serves, num_bins, maxima["zone_size"],
                                               maxima["window"], maxima["tau"])
    default_zpdes = zpdes_lib.zpdes_params(z.zone_size, z.window, z.tau, z.temperature)
    if learner is None:
        learner = learners.make_learner(config, protocol.num_rounds, table=table)
    missing = [f for f in ("init", "act", "update", "sample") if getattr(learner, f, None) is None]
    require(not missing, "learner", type(learner).__name__,
            f"must be a learners.Learner with init, act, update and sample; "
            f"{', '.join(missing)} missing")
    num_arms = max(library.num_skills, num_bins)
    if round_fn is None:
        round_fn = table.outcome
    play = jax.vmap(lambda query: round_fn(*query))
    lookahead = int(teach.rounds.lookahead)
    stages = jnp.asarray(protocol.stages())
    groups = jnp.asarray(protocol.groups())
    factors = jnp.asarray([curricula.FACTORS[g] for g in GROUPS])  # (4, 2)
    def participant(key, group, params, zpdes):
        k_teacher, k_learner, k_rounds = jax.random.split(key, 3)
        decomposition, bandit = factors[group, 0], factors[group, 1]
        t_state = teacher.init(k_teacher, decomposition, bandit, zpdes)
        l_state = learner.init(params, k_learner)
        streak = jnp.zeros(num_arms, jnp.int32)
        mastered = jnp.zeros(num_arms, bool)

        def propose(carry, xs):
            """What the round ``xs`` plays from ``carry``: (serve, strike velocity) for the
            round model, and what :func:`commit` needs."""
            t_state, l_state, _, _ = carry
            stage, key = xs
            k_select, k_serve, k_act, k_update = jax.random.split(key, 4)
            training = stage == 2
            lesson = teacher.select(t_state, k_select)
            serve = jnp.where(training, lesson.serve, curricula.random_serve(k_serve, serves))
            shown = training & lesson.instruction
            instruction = learners.Instruction(shown, lesson.hitting_state, lesson.family)
            played = ~training | lesson.played
            strike = learner.act(l_state, serve, instruction, k_act)
            return (serve, strike.velocity), (serve, strike, training, lesson, shown,
                                              instruction, played, k_update)

        def commit(carry, pending, hit):
            """The carry after the round, given the round model's outcome ``hit``; its log."""
            t_state, l_state, streak, mastered = carry
            serve, strike, training, lesson, shown, instruction, played, k_update = pending
            outcome = hit & played & ~jnp.asarray(strike.missed, bool)
            new_l = learner.update(l_state, serve, strike, outcome, instruction)
            l_state = jax.tree.map(lambda n, o: jnp.where(played, n, o), new_l, l_state)
            new_t = teacher.update(t_state, lesson, outcome, k_update)
            t_state = jax.tree.map(lambda n, o: jnp.where(training, n, o), new_t, t_state)
            arm = jnp.where(training, lesson.arm, -1)
            counted = training & played & (arm >= 0)
            a = jnp.maximum(arm, 0)
            new_streak = jnp.where(outcome, streak[a] + 1, 0)
            streak = jnp.where(counted, streak.at[a].set(new_streak), streak)
            mastered = jnp.where(counted, mastered.at[a].max(new_streak >= MASTERY_STREAK),
                                 mastered)
            log = (serve, arm, jnp.where(training, lesson.skill, -1), shown, outcome,
                   jnp.stack([strike.angle, strike.speed]), played,
                   jnp.asarray(strike.missed, bool))
            return (t_state, l_state, streak, mastered), log

        keys = jax.random.split(k_rounds, protocol.num_rounds)
        carry, logs = speculative_scan(propose, commit, play, (t_state, l_state, streak, mastered),
                                       (stages, keys), lookahead)
        return logs, carry[3]

    def simulate(key, zpdes: zpdes_lib.ZPDESParams | None = None,
                 learner_population: learners.Population | None = None,
                 learning_off: jax.Array | None = None) -> StudyLogs:
        """One study; ``zpdes`` and ``learner_population`` (arrays, may be traced: vmapped
        sweeps) replace ``teach.zpdes`` and the learner's own population."""
        zpdes = default_zpdes if zpdes is None else zpdes
        k_params, k_people = jax.random.split(key)
        params = learner.sample(k_params, protocol.num_participants, learner_population)
        if learning_off is not None and learning_fields:
            params = params._replace(**{f: jnp.where(learning_off, LEARNING_OFF, getattr(
                params, f)) for f in learning_fields})
        keys = jax.random.split(k_people, protocol.num_participants)
        logs, mastered = jax.vmap(participant, (0, 0, 0, None))(keys, groups, params, zpdes)
        serve, arm, skill, shown, outcome, strike, played, missed = logs
        return StudyLogs(groups, stages, serve, arm, skill, shown, outcome, strike, played,
                         mastered, missed)

    return simulate


def outcomes(logs: StudyLogs) -> StudyOutcomes:
    """Per-participant outcomes (works on batched logs with leading replication axes)."""
    stage = logs.stage[..., None, :] if logs.stage.ndim == logs.outcome.ndim - 1 else logs.stage
    success = logs.outcome.astype(jnp.float32)

    def rate(index):
        mask = ((stage == index) & logs.played).astype(jnp.float32)
        return (success * mask).sum(-1) / jnp.maximum(mask.sum(-1), 1.0)

    trial, evaluation = rate(1), rate(3)
    trained = ((stage == 2) & logs.played & (logs.arm >= 0))[..., None] & (
        logs.arm[..., None] == jnp.arange(logs.mastered.shape[-1]))
    return StudyOutcomes(trial, evaluation, evaluation - trial, logs.mastered.sum(-1),
                         trained.any(-2).sum(-1))


def learning_curves(logs: StudyLogs) -> np.ndarray:
    """(4, T) mean success per group and round (played rounds only; NaN where none)."""
    success = np.asarray(logs.outcome, np.float64)
    played = np.asarray(logs.played, bool)
    group = np.asarray(logs.group)
    out = np.full((len(GROUPS), success.shape[-1]), np.nan)
    for g in range(len(GROUPS)):
        s, m = success[group == g], played[group == g]
        count = m.sum(0)
        out[g] = np.where(count > 0, (s * m).sum(0) / np.maximum(count, 1), np.nan)
    return out


def _mastered(rows: pd.DataFrame) -> tuple[int, int]:
    training = rows[(rows["stage"] == "training") & (rows["skill"] != "")].sort_values("round")
    mastered = 0
    for _, taught in training.groupby("skill"):
        streak, done = 0, False
        for c in taught["outcome"]:
            streak = streak + 1 if c else 0
            done |= streak >= MASTERY_STREAK
        mastered += done
    return mastered, training["skill"].nunique()


def participant_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Per participant: group, trial_rate, evaluation_rate, improvement, mastered, trained_arms."""
    rows = []
    for participant, r in frame.groupby("participant", sort=False):
        trial = r.loc[r["stage"] == "trial", "outcome"].mean()
        evaluation = r.loc[r["stage"] == "evaluation", "outcome"].mean()
        mastered, trained = _mastered(r)
        rows.append({"participant": participant, "group": r["group"].iloc[0],
                     "trial_rate": trial, "evaluation_rate": evaluation,
                     "improvement": evaluation - trial, "mastered": mastered,
                     "trained_arms": trained})
    return pd.DataFrame(rows)
