"""A study's rounds as a table: the ``rounds.csv`` a simulated study writes and a real study is
read from (``train.py study --data``).

One row per played round::

    participant, group, stage, round, serve_vx, serve_vy, skill, instruction, outcome
    [, strike_angle, strike_speed]

``group`` in ``random, partition, random_skill, play_to_coach``; ``stage`` in ``practice,
trial, training, evaluation``; ``round`` the 1-based round number of the participant's session;
``skill`` the arm taught in a training round (``skill03`` for a skill of the library, ``bin07``
for a Partition bin), empty where none; ``instruction`` 1 when the red arrow was shown;
``outcome`` 1 for a success. Columns after ``outcome`` are optional; of them
``strike_angle`` and ``strike_speed`` are the puck's velocity direction (rad) and speed (m/s)
just after the participant's hit (empty when the puck was not hit; ``mjxcoach.teach.fit``
reads them: :func:`load_strikes`), and ``status`` is the
participant's (``complete``, ``aborted`` or ``incomplete``; the browser coach's export writes
it): :func:`load_study_rounds` leaves out the participants a study cannot analyse.
"""

from __future__ import annotations

import os
import re
from typing import NamedTuple

import numpy as np
import pandas as pd

from mjxcoach.io.tables import READ_ERRORS, DataError, csv_error, iter_csv_columns
from mjxcoach.teach import curricula, stats
from mjxcoach.teach.config import GROUPS, STAGES
from mjxcoach.teach.study import StudyLogs

__all__ = ["ARM_NAME", "DataError", "ROUND_COLUMNS", "STATUSES", "WHOLE", "StudyRounds",
           "arm_name", "load_rounds", "load_study_rounds", "logs_to_frame", "require_groups"]

ROUND_COLUMNS = ("participant", "group", "stage", "round", "serve_vx", "serve_vy", "skill",
                 "instruction", "outcome")
WHOLE = re.compile(r"\s*[+-]?\d+\s*")  # a round number
ARM_NAME = {"skill": re.compile(r"skill\d+"), "bin": re.compile(r"bin\d+")}  # a taught arm
STATUSES = ("complete", "aborted", "incomplete")  # the optional status column


class StudyRounds(NamedTuple):
    """A real study's rounds (:func:`load_study_rounds`)."""

    frame: pd.DataFrame  # the rounds of the participants analysed (ROUND_COLUMNS)
    left_out: dict  # participant -> why they were left out (in sorted order)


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
    strike = np.asarray(logs.strike).copy()
    if logs.missed is not None:  # a missed puck has no strike (as the coach records it)
        strike[np.asarray(logs.missed, bool)] = np.nan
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
    number = int(rec["round"]) if WHOLE.fullmatch(rec["round"]) else -1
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
    if skill and not ARM_NAME[prefix].fullmatch(skill):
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
    Every participant is kept (a ``status`` column is checked but not applied); one without
    trial or evaluation rounds is an error (:func:`load_study_rounds` leaves them out).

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
    return load_study_rounds(path, keep_incomplete=True).frame


def _read_status(path) -> dict:
    """participant -> status of the optional ``status`` column ({} without one)."""
    try:
        header = pd.read_csv(path, nrows=0)
    except READ_ERRORS as e:
        raise csv_error(path, e, ROUND_COLUMNS) from None
    if "status" not in {str(h).strip() for h in header.columns}:
        return {}
    parts = [f for f in iter_csv_columns(path, ("participant", "status"))]
    rows = pd.concat(parts) if parts else pd.DataFrame(columns=["participant", "status"])
    bad = ~rows["status"].isin(STATUSES)
    if bad.any():
        line, value = rows.index[bad.to_numpy()][0], rows["status"][bad].iloc[0]
        raise DataError(f"{path}: line {line}, column 'status': {value[:40]!r} is not one of "
                        f"{', '.join(STATUSES)}")
    distinct = rows.drop_duplicates()
    twice = distinct["participant"].duplicated()
    if twice.any():
        line, who = distinct.index[twice.to_numpy()][0], distinct["participant"][twice].iloc[0]
        raise DataError(f"{path}: line {line}, column 'status': participant {who[:40]!r} has "
                        "another status on an earlier line; one status per participant")
    status = dict(zip(distinct["participant"], distinct["status"]))
    return status


def load_study_rounds(path: os.PathLike, keep_incomplete: bool = False) -> StudyRounds:
    """Read and validate a real study's rounds CSV (:func:`load_rounds`'s checks) and leave
    out the participants it cannot analyse: those whose ``status`` is ``aborted`` or
    ``incomplete`` and those without trial or evaluation rounds (improvement = evaluation -
    trial). With ``keep_incomplete`` every status is kept, and a participant without trial or
    evaluation rounds is an error naming them. The groups are checked
    (:func:`require_groups`) on the participants kept."""
    frame = _load_all(path)
    status = _read_status(path)
    missing = {}
    for stage in ("trial", "evaluation"):
        has = (frame["stage"] == stage).groupby(frame["participant"]).any()
        for participant in has.index[~has.to_numpy()]:
            missing.setdefault(participant, stage)
    if keep_incomplete and missing:  # the first participant in sorted order, trial first
        participant = sorted(missing)[0]
        raise DataError(f"{path}: participant {participant!r} has no {missing[participant]} "
                        "rounds (improvement = evaluation - trial)")
    left_out = {}
    for participant in sorted(set(missing) | {p for p, s in status.items()
                                              if s != "complete" and not keep_incomplete}):
        why = [status[participant]] if status.get(participant, "complete") != "complete" \
            else []
        if participant in missing:
            why.append(f"no {missing[participant]} rounds")
        left_out[participant] = "; ".join(why)
    if left_out:
        frame = frame[~frame["participant"].isin(left_out)].reset_index(drop=True)
        if frame.empty:
            raise DataError(f"{path}: every participant is left out ({len(left_out)}: "
                            "aborted, incomplete or without trial or evaluation rounds)")
    require_groups(path, dict(zip(frame["participant"], frame["group"])))
    return StudyRounds(frame, left_out)


def _load_all(path: os.PathLike) -> pd.DataFrame:
    """Every row of a rounds CSV, each checked; the checks across a participant's rows
    (their stages, the groups' sizes) are the callers'."""
    parts, group_of, line_of = [], {}, {}
    decomposes = {g: curricula.FACTORS[g][0] for g in GROUPS}
    for frame in iter_csv_columns(path, ROUND_COLUMNS, numeric=("serve_vx", "serve_vy")):
        lines = frame.index.to_numpy()
        who, group, stage, skill = (frame[c] for c in ("participant", "group", "stage", "skill"))
        codes, distinct = pd.factorize(frame["round"])  # few distinct round numbers
        whole = [int(v) if WHOLE.fullmatch(v) else -1 for v in distinct]
        number = np.asarray(whole, np.int64)[codes] if len(whole) else np.zeros(0, np.int64)
        values = {c: np.array(pd.to_numeric(frame[c], errors="coerce"), dtype=float)
                  for c in ("serve_vx", "serve_vy")}
        ok = (who != "").to_numpy() & group.isin(GROUPS).to_numpy() & stage.isin(STAGES).to_numpy()
        ok &= np.isfinite(values["serve_vx"]) & np.isfinite(values["serve_vy"]) & (number >= 1)
        for c in ("instruction", "outcome"):
            ok &= frame[c].isin(("0", "1")).to_numpy()
            values[c] = (frame[c] == "1").to_numpy(int)
        decomposition = group.isin([g for g, d in decomposes.items() if d]).to_numpy()
        training = (stage == "training").to_numpy()
        taught = (skill != "").to_numpy()
        codes, distinct = pd.factorize(skill)  # few distinct skill names
        kind = np.asarray([2 if ARM_NAME["skill"].fullmatch(v) else int(bool(
            ARM_NAME["bin"].fullmatch(v))) for v in distinct] or [0])[codes]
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
    return result


def load_strikes(path: os.PathLike, frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` (from :func:`load_rounds` of ``path``) with the optional ``strike_angle`` and
    ``strike_speed`` columns of ``path`` (NaN where empty: a missed puck), or ``frame`` as it
    is when the file has none. A value that is neither empty nor a finite number is an error
    naming its line and column."""
    header = pd.read_csv(path, nrows=0).columns
    if "strike_angle" not in header:
        return frame
    if "strike_speed" not in header:
        raise DataError(f"{path}: column 'strike_angle' without 'strike_speed'; give both "
                        "(empty where the puck was missed) or neither")
    raw = pd.read_csv(path, usecols=["participant", "round", "strike_angle", "strike_speed"],
                      dtype=str, keep_default_na=False)
    out = {}
    for column in ("strike_angle", "strike_speed"):
        text = raw[column].str.strip()
        value = pd.to_numeric(text, errors="coerce")
        bad = (text != "") & ~np.isfinite(value.to_numpy(float))
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise DataError(f"{path}: line {i + 2}, column {column!r}: {raw[column].iloc[i]!r} "
                            "must be a number, or empty where the puck was missed")
        out[column] = value.to_numpy(float)
    keyed = pd.DataFrame({"participant": raw["participant"].str.strip(),
                          "round": pd.to_numeric(raw["round"], errors="coerce"), **out})
    return frame.merge(keyed, on=["participant", "round"], how="left")
