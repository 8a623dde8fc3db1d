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
``round_fn(serve, strike_velocity)``: the analytic model by default, or the MJX one.

Outcomes: improvement = evaluation success rate - trial success rate; skills mastered = arms
(skills, or Partition bins) with 3 consecutive successes among the training rounds that taught
that arm (the paper's Table I; 0 for the Random group, which is taught no arm); learning
curves = success per round.

Round logs (``rounds.csv``, also the format of a real study for ``train.py study --data``), one
row per played round::

    participant, group, stage, round, serve_vx, serve_vy, skill, instruction, outcome
    [, strike_angle, strike_speed]

``group`` in ``random, partition, random_skill, play_to_coach``; ``stage`` in ``practice,
trial, training, evaluation``; ``round`` the 1-based round number of the participant's session;
``skill`` the arm taught in a training round (``skill03`` for a skill of the library, ``bin07``
for a Partition bin), empty where none; ``instruction`` 1 when the red arrow was shown;
``outcome`` 1 for a success. Columns after ``outcome`` are optional.
"""

from __future__ import annotations

import os
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjxcoach.config import require
from mjxcoach.io.tables import DataError, iter_csv_columns
from mjxcoach.sim import analytic
from mjxcoach.teach import curricula, learners, stats
from mjxcoach.teach import zpdes as zpdes_lib
from mjxcoach.teach.config import GROUPS, STAGES

MASTERY_STREAK = 3  # Table I: three consecutive successes when trained with that skill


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


class StudyOutcomes(NamedTuple):
    trial_rate: jax.Array  # (..., P)
    evaluation_rate: jax.Array  # (..., P)
    improvement: jax.Array  # (..., P)
    mastered: jax.Array  # (..., P) number of arms mastered
    trained_arms: jax.Array  # (..., P) number of distinct arms trained


def protocol_from_config(teach_config, participants_per_group: int | None = None) -> Protocol:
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


def make_study(config, library, protocol: Protocol | None = None, round_fn=None, *,
               max_zone_size: int | None = None, max_window: int | None = None,
               max_tau: int | None = None, learner: learners.Learner | None = None):
    """``simulate(key, zpdes=None, learner_population=None) -> StudyLogs`` for the config
    ``config`` and skill ``library``.

    ``learner``: a :class:`~mjxcoach.teach.learners.Learner` (``init``, ``act``, ``update``,
    ``sample``; see that module), default the theory ``teach.learner.model`` names. A strike
    it reports as ``missed`` fails whatever the round model says.

    ``zpdes``: :class:`~mjxcoach.teach.zpdes.ZPDESParams` (may be traced; default the config's
    ``teach.zpdes``), each within the static maxima ``max_zone_size``, ``max_window`` and
    ``max_tau`` (default the config's ``zone_size``, ``window`` and ``tau``). Traced values out
    of range are clipped (see :mod:`~mjxcoach.teach.zpdes`); check a concrete sweep first with
    ``zpdes.check_params``. Logs depend on ``max_zone_size`` (it shapes the random draws).
    """
    teach = config.teach
    protocol = protocol_from_config(teach) if protocol is None else protocol
    spec = analytic.table_spec(config.sim, teach.rounds.max_bounces)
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
        learner = learners.make_learner(config, protocol.num_rounds)
    missing = [f for f in learners.Learner._fields if getattr(learner, f, None) is None]
    require(not missing, "learner", type(learner).__name__,
            f"must be a learners.Learner with init, act, update and sample; "
            f"{', '.join(missing)} missing")
    num_arms = max(library.num_skills, num_bins)
    if round_fn is None:
        round_fn = lambda serve, velocity: analytic.round_outcome(spec, serve, velocity)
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
                   jnp.stack([strike.angle, strike.speed]), played)
            return (t_state, l_state, streak, mastered), log

        keys = jax.random.split(k_rounds, protocol.num_rounds)
        carry, logs = speculative_scan(propose, commit, play, (t_state, l_state, streak, mastered),
                                       (stages, keys), lookahead)
        return logs, carry[3]

    def simulate(key, zpdes: zpdes_lib.ZPDESParams | None = None,
                 learner_population: learners.Population | None = None) -> StudyLogs:
        """One study; ``zpdes`` and ``learner_population`` (arrays, may be traced: vmapped
        sweeps) replace ``teach.zpdes`` and the learner's own population."""
        zpdes = default_zpdes if zpdes is None else zpdes
        k_params, k_people = jax.random.split(key)
        params = learner.sample(k_params, protocol.num_participants, learner_population)
        keys = jax.random.split(k_people, protocol.num_participants)
        logs, mastered = jax.vmap(participant, (0, 0, 0, None))(keys, groups, params, zpdes)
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


ROUND_COLUMNS = ("participant", "group", "stage", "round", "serve_vx", "serve_vy", "skill",
                 "instruction", "outcome")


def arm_name(arm: int, decomposition: bool) -> str:
    return "" if arm < 0 else (f"skill{arm:02d}" if decomposition else f"bin{arm:02d}")


def logs_to_frame(logs: StudyLogs) -> pd.DataFrame:
    """One (unbatched) study's logs as the rounds.csv table (played rounds only)."""
    group = np.asarray(logs.group)
    stage = np.asarray(logs.stage)
    num_p, num_t = np.asarray(logs.outcome).shape
    played = np.asarray(logs.played)
    arm = np.asarray(logs.arm)
    decomposition = group >= 2
    names = np.array([[arm_name(int(a), bool(d)) for a in row]
                      for row, d in zip(arm, decomposition)], dtype=object)
    serve = np.asarray(logs.serve)
    strike = np.asarray(logs.strike)
    width = len(str(num_p))
    frame = pd.DataFrame({
        "participant": np.repeat([f"p{i + 1:0{width}d}" for i in range(num_p)], num_t),
        "group": np.repeat([GROUPS[g] for g in group], num_t),
        "stage": np.tile([STAGES[s] for s in stage], num_p),
        "round": np.tile(np.arange(1, num_t + 1), num_p),
        "serve_vx": serve[..., 0].ravel(), "serve_vy": serve[..., 1].ravel(),
        "skill": names.ravel(),
        "instruction": np.asarray(logs.instruction).astype(int).ravel(),
        "outcome": np.asarray(logs.outcome).astype(int).ravel(),
        "strike_angle": strike[..., 0].ravel(), "strike_speed": strike[..., 1].ravel(),
    })
    return frame[played.ravel()].reset_index(drop=True)


def require_groups(path: os.PathLike, group_of: dict[str, str]) -> None:
    """The 2x2 analysis needs ``stats.MIN_PER_GROUP`` participants in each of the 4 groups.

    ``group_of``: participant -> group. With a group missing the design is rank-deficient (the
    interaction is not estimable) and with one participant a group has no sd (Cohen's d and
    the error bars are NaN), so both are errors naming the groups that fall short.
    """
    counts = {g: 0 for g in GROUPS}
    for group in group_of.values():
        counts[group] += 1
    short = [f"{g} has {n}" for g, n in counts.items() if n < stats.MIN_PER_GROUP]
    if short:
        raise DataError(f"{path}: column 'group': the 2x2 analysis needs at least "
                        f"{stats.MIN_PER_GROUP} participants in each of the groups "
                        f"{', '.join(GROUPS)}; {', '.join(short)}")


def _check_round(path, line: int, rec: dict, group_of: dict, line_of: dict) -> dict:
    """One rounds row as values, or the DataError naming its line and first bad column.
    ``group_of``: participant -> group and ``line_of``: (participant, round) -> line, of the
    rows so far (this one's entries are added)."""
    rec = {k: str(v) for k, v in rec.items()}

    def fail(column, why, line=line):
        raise DataError(f"{path}: line {line}, column {column!r}: {why}")

    participant = rec["participant"].strip()
    if not participant:
        fail("participant", "missing")
    group = rec["group"].strip()
    if group not in GROUPS:
        fail("group", f"{group!r} is not one of {', '.join(GROUPS)}")
    if group_of.setdefault(participant, group) != group:
        fail("group", f"participant {participant!r} is already in group "
                      f"{group_of[participant]!r}")
    stage = rec["stage"].strip()
    if stage not in STAGES:
        fail("stage", f"{stage!r} is not one of {', '.join(STAGES)}")
    number = int(rec["round"]) if re.fullmatch(r"\s*[+-]?\d+\s*", rec["round"]) else -1
    if number < 1:
        fail("round", f"{rec['round']!r} must be an integer >= 1")
    first = line_of.setdefault((participant, number), line)
    if first != line:
        fail("round", f"participant {participant!r} has round {number} twice (lines "
                      f"{first} and {line}); each round number once per participant")
    values = {}
    for column in ("serve_vx", "serve_vy"):
        try:
            values[column] = float(rec[column])
        except ValueError:
            fail(column, f"{rec[column]!r} is not a number")
        if not np.isfinite(values[column]):
            fail(column, "must be finite")
    for column in ("instruction", "outcome"):
        if rec[column].strip() not in ("0", "1"):
            fail(column, f"{rec[column]!r} must be 0 or 1")
        values[column] = int(rec[column])
    decomposition, _ = curricula.FACTORS[group]
    skill = rec["skill"].strip()
    if skill and stage != "training":
        fail("skill", f"{skill!r} given in the {stage} stage (only training rounds teach)")
    if skill and group == "random":
        fail("skill", f"{skill!r} given in the random group, which is taught no skill or "
                      "bin; must be empty")
    prefix = "skill" if decomposition else "bin"
    if skill and not re.fullmatch(prefix + r"\d+", skill):
        fail("skill", f"{skill!r} in the {group} group: must be empty or {prefix} + a "
                      f"number, like {prefix}03")
    if values["instruction"] and not decomposition:
        fail("instruction", f"1 in the {group} group, which shows no hitting state; "
                            "must be 0 (only random_skill and play_to_coach instruct)")
    if values["instruction"] and stage != "training":
        fail("instruction", f"1 in the {stage} stage; must be 0 (instructions are shown "
                            "in training rounds only)")
    return {"participant": participant, "group": group, "stage": stage, "round": number,
            "skill": skill, **values}


def load_rounds(path: os.PathLike) -> pd.DataFrame:
    """Read and validate a rounds CSV (format above); errors name the line and column.

    Beyond the format of each value, the rows must agree with the group's variant
    (``curricula.FACTORS``): a ``skill`` only in training rounds, never in the ``random``
    group, named ``binNN`` in the ``partition`` group and ``skillNN`` in ``random_skill`` and
    ``play_to_coach``; ``instruction`` 1 only in training rounds of ``random_skill`` and
    ``play_to_coach`` (the other variants show no hitting state). Each participant is in one
    group, has each round number once, has trial and evaluation rounds, and each group has at
    least ``stats.MIN_PER_GROUP`` participants (:func:`require_groups`).

    Each chunk of rows is checked column by column; only the rows that fail are checked one by
    one (:func:`_check_round`), to name the first problem, so a large file costs time and
    memory linear in its size.
    """
    parts, group_of, line_of = [], {}, {}
    decomposes = {g: curricula.FACTORS[g][0] for g in GROUPS}
    for frame in iter_csv_columns(path, ROUND_COLUMNS, numeric=("serve_vx", "serve_vy")):
        lines = frame.index.to_numpy()
        who, group, stage, skill = (frame[c] for c in ("participant", "group", "stage", "skill"))
        codes, distinct = pd.factorize(frame["round"])  # few distinct round numbers
        whole = [int(v) if re.fullmatch(r"[+-]?\d+", v) else -1 for v in distinct]
        number = np.asarray(whole, np.int64)[codes] if len(whole) else np.zeros(0, np.int64)
        values = {c: np.array(pd.to_numeric(frame[c], errors="coerce"), dtype=float)
                  for c in ("serve_vx", "serve_vy")}
        ok = (who != "").to_numpy() & group.isin(GROUPS).to_numpy() & stage.isin(STAGES).to_numpy()
        ok &= np.isfinite(values["serve_vx"]) & np.isfinite(values["serve_vy"]) & (number >= 1)
        for c in ("instruction", "outcome"):
            ok &= frame[c].isin(("0", "1")).to_numpy()
            values[c] = (frame[c] == "1").to_numpy(int)
        decomposition = group.map(decomposes).fillna(False).to_numpy(bool)
        training = (stage == "training").to_numpy()
        taught = (skill != "").to_numpy()
        codes, distinct = pd.factorize(skill)  # few distinct skill names
        kind = np.asarray([2 if re.fullmatch(r"skill\d+", v) else int(bool(
            re.fullmatch(r"bin\d+", v))) for v in distinct] or [0])[codes]
        named = np.where(decomposition, kind == 2, kind == 1)
        ok &= ~taught | (training & (group != "random").to_numpy() & named)
        ok &= (values["instruction"] == 0) | (decomposition & training)
        # across rows: one group per participant, each round number once per participant
        names, groups = who.to_numpy(object).tolist(), group.to_numpy(object).tolist()
        ok &= np.fromiter((group_of.setdefault(p, g) == g for p, g in zip(names, groups)), bool,
                          len(names))
        ok &= np.fromiter((line_of.setdefault((p, r), n) == n
                           for p, r, n in zip(names, number.tolist(), lines.tolist())), bool,
                          len(names))
        columns = {"participant": who.to_numpy(object), "group": group.to_numpy(object),
                   "stage": stage.to_numpy(object), "round": number,
                   "serve_vx": values["serve_vx"], "serve_vy": values["serve_vy"],
                   "skill": skill.to_numpy(object), "instruction": values["instruction"],
                   "outcome": values["outcome"]}
        for i in np.flatnonzero(~ok):  # the slow path: name the problem, or accept the row
            # (the dicts hold each key's first row, so they read as they did before row i)
            row = _check_round(path, int(lines[i]), frame.iloc[i].to_dict(), group_of, line_of)
            for c, v in row.items():
                columns[c][i] = v
        parts.append(pd.DataFrame(columns)[list(ROUND_COLUMNS)])
    result = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    if result.empty:
        raise DataError(f"{path}: no data rows")
    missing = {}
    for stage in ("trial", "evaluation"):
        has = (result["stage"] == stage).groupby(result["participant"]).any()
        for participant in has.index[~has.to_numpy()]:
            missing.setdefault(participant, stage)
    if missing:  # the first participant in sorted order, trial before evaluation
        participant = sorted(missing)[0]
        raise DataError(f"{path}: participant {participant!r} has no {missing[participant]} "
                        "rounds (improvement = evaluation - trial)")
    require_groups(path, group_of)
    return result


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
