"""The study protocol as one batched rollout: every participant, round, variant (and replication).

Protocol (paper section VI-D; ``teach.protocol``): ``practice`` (5) and ``trial`` (30) rounds
with random serves, ``training`` (100) rounds with the group's variant, ``evaluation`` (50)
rounds with random serves; ``participants_per_group`` (7) in each of the four groups
(``random, partition, random_skill, play_to_coach``). Participant ``p`` is in group
``p // participants_per_group``.

:func:`make_study` returns ``simulate(key) -> StudyLogs`` for one study: a ``lax.scan`` over the
rounds inside a ``vmap`` over participants; ``jax.vmap(simulate)`` over keys replicates it (one
compiled call for R studies). A round's outcome comes from ``round_fn(serve, strike_velocity)``:
the analytic model by default, or the MJX one.

Outcomes: improvement = evaluation success rate - trial success rate; skills mastered = arms
(skills, or Partition bins) with 3 consecutive successes among the training rounds that taught
that arm (the paper's Table I; for the Random group the bins of its random serves); learning
curves = success per round.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.teach import curricula, learners, rounds
from mjxcoach.teach.config import GROUPS, STAGES

MASTERY_STREAK = 3  # Table I: three consecutive successes when trained with that skill


class Protocol(NamedTuple):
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


class StudyOutcomes(NamedTuple):
    trial_rate: jax.Array  # (..., P)
    evaluation_rate: jax.Array  # (..., P)
    improvement: jax.Array  # (..., P)
    mastered: jax.Array  # (..., P) number of arms mastered
    trained_arms: jax.Array  # (..., P) number of distinct arms trained


def protocol_from_config(teach_config, participants_per_group: int | None = None) -> Protocol:
    p = teach_config.protocol
    n = p.participants_per_group if participants_per_group is None else participants_per_group
    return Protocol(p.practice, p.trial, p.training, p.evaluation, n)


def make_study(config, library, protocol: Protocol | None = None, round_fn=None):
    """``simulate(key) -> StudyLogs`` for the whole config ``config`` and skill ``library``."""
    teach = config.teach
    protocol = protocol_from_config(teach) if protocol is None else protocol
    spec = rounds.table_spec(config.sim, teach.rounds.max_bounces)
    serves = curricula.serve_range(config.sim)
    num_bins = int(config.sim.serve.num_bins)
    z = teach.zpdes
    teacher = curricula.make_factorial_teacher(library, serves, num_bins, z.zone_size, z.window,
                                               z.tau)
    learner = learners.make_learner(spec, serves, teach.learner.kernel_grid, protocol.num_rounds)
    num_arms = max(library.num_skills, num_bins)
    if round_fn is None:
        round_fn = lambda serve, velocity: rounds.round_outcome(spec, serve, velocity)
    stages = jnp.asarray(protocol.stages())
    groups = jnp.asarray(protocol.groups())
    factors = jnp.asarray([curricula.FACTORS[g] for g in GROUPS])  # (4, 2)
    population = teach.learner
    temperature = float(z.temperature)

    def participant(key, group, params):
        k_teacher, k_learner, k_rounds = jax.random.split(key, 3)
        decomposition, bandit = factors[group, 0], factors[group, 1]
        t_state = teacher.init(k_teacher, decomposition, bandit, temperature)
        l_state = learner.init(params, k_learner)
        streak = jnp.zeros(num_arms, jnp.int32)
        mastered = jnp.zeros(num_arms, bool)

        def round_step(carry, xs):
            t_state, l_state, streak, mastered = carry
            stage, key = xs
            k_select, k_serve, k_act, k_update = jax.random.split(key, 4)
            training = stage == 2
            lesson = teacher.select(t_state, k_select)
            serve = jnp.where(training, lesson.serve, curricula.random_serve(k_serve, serves))
            shown = training & lesson.instruction
            instruction = learners.Instruction(shown, lesson.hitting_state)
            played = ~training | lesson.played
            strike = learner.act(l_state, serve, instruction, k_act)
            outcome = round_fn(serve, strike.velocity) & played
            new_l = learner.update(l_state, serve, strike, outcome, instruction)
            l_state = jax.tree.map(lambda n, o: jnp.where(played, n, o), new_l, l_state)
            new_t = teacher.update(t_state, lesson, outcome, k_update)
            t_state = jax.tree.map(lambda n, o: jnp.where(training, n, o), new_t, t_state)
            arm = jnp.where(training, lesson.arm, -1)
            mastery_arm = jnp.where(arm >= 0, arm, curricula.serve_bin(serve, serves, num_bins))
            counted = training & played
            a = mastery_arm
            new_streak = jnp.where(outcome, streak[a] + 1, 0)
            streak = jnp.where(counted, streak.at[a].set(new_streak), streak)
            mastered = jnp.where(counted, mastered.at[a].max(new_streak >= MASTERY_STREAK),
                                 mastered)
            log = (serve, arm, jnp.where(training, lesson.skill, -1), shown, outcome,
                   jnp.stack([strike.angle, strike.speed]), played)
            return (t_state, l_state, streak, mastered), log

        keys = jax.random.split(k_rounds, protocol.num_rounds)
        carry, logs = jax.lax.scan(round_step, (t_state, l_state, streak, mastered),
                                   (stages, keys))
        return logs, carry[3]

    def simulate(key) -> StudyLogs:
        k_params, k_people = jax.random.split(key)
        params = learners.sample_params(k_params, population, protocol.num_participants)
        keys = jax.random.split(k_people, protocol.num_participants)
        logs, mastered = jax.vmap(participant)(keys, groups, params)
        serve, arm, skill, shown, outcome, strike, played = logs
        return StudyLogs(groups, stages, serve, arm, skill, shown, outcome, strike, played,
                         mastered)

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
