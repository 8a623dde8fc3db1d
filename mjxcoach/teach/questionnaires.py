"""Questionnaire scoring for a real study (NASA-TLX raw, SUS, MDMT capability), its 2x2 ANOVA
(:func:`analyse`) and Tukey HSD with Cohen's d (:func:`tukey`).

CSV format (``train.py study --questionnaires answers.csv``), one row per participant::

    participant, group, tlx_mental, tlx_physical, tlx_temporal, tlx_performance, tlx_effort,
    tlx_frustration, sus_1, ..., sus_10, mdmt_capable, mdmt_skilled, mdmt_competent,
    mdmt_meticulous

* ``group``: one of ``random, partition, random_skill, play_to_coach``.
* NASA-TLX: each of the six scales 0-100 (performance as on the official form: 0 = perfect,
  100 = failure); the raw TLX is their mean, as the paper does (no pairwise weighting).
* SUS: ten items 1-5 (strongly disagree .. strongly agree); standard score
  ``2.5 * (sum over odd items of (x - 1) + sum over even items of (5 - x))``, 0-100.
* MDMT capability subscale (Ullman & Malle): capable, skilled, competent, meticulous rated
  0-7; the score is their mean.

Every answer must be present and in range, each participant listed once, and each group must
have at least ``stats.MIN_PER_GROUP`` participants; an error names the file, the line (the
header is line 1) and the column. Extra columns are ignored.
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from mjxcoach.io.tables import DataError, iter_csv_columns
from mjxcoach.teach import stats
from mjxcoach.teach.config import GROUPS
from mjxcoach.teach.data import require_groups

TLX = ("tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance", "tlx_effort",
       "tlx_frustration")
SUS = tuple(f"sus_{i}" for i in range(1, 11))
MDMT_CAPABILITY = ("mdmt_capable", "mdmt_skilled", "mdmt_competent", "mdmt_meticulous")
RANGES = {**{c: (0, 100) for c in TLX}, **{c: (1, 5) for c in SUS},
          **{c: (0, 7) for c in MDMT_CAPABILITY}}
COLUMNS = ("participant", "group", *TLX, *SUS, *MDMT_CAPABILITY)
SCORES = ("nasa_tlx", "sus", "mdmt_capability")


def _check_row(path, line: int, rec: dict, first_line: int) -> dict:
    """One row's answers as numbers, or the DataError naming its line and first bad column.
    ``first_line``: where this participant was first listed (``line``: here)."""
    def fail(column, why):
        raise DataError(f"{path}: line {line}, column {column!r}: {why}")

    participant = str(rec["participant"]).strip()
    if not participant:
        fail("participant", "missing")
    if first_line != line:
        fail("participant", f"{participant!r} is listed twice (lines {first_line} and {line}); "
                            "one row per participant")
    group = str(rec["group"]).strip()
    if group not in GROUPS:
        fail("group", f"{group!r} is not one of {', '.join(GROUPS)}")
    values = {}
    for column, (lo, hi) in RANGES.items():
        raw = str(rec[column]).strip()
        if raw == "":
            fail(column, "missing answer")
        try:
            x = float(raw)
        except ValueError:
            fail(column, f"{raw!r} is not a number")
        if not lo <= x <= hi:  # also rejects nan
            fail(column, f"{raw} is out of range [{lo}, {hi}]")
        values[column] = x
    return values


def load(path: os.PathLike) -> pd.DataFrame:
    """Read and validate the answers CSV; returns it with numeric answer columns.

    Each chunk of rows is checked column by column (numbers parsed by the CSV reader where a
    column is clean); only the rows that fail are checked one by one, to name the first
    problem, so a large file costs time and memory linear in its size."""
    parts, line_of = [], {}  # participant -> the line it is first listed on
    for frame in iter_csv_columns(path, COLUMNS, numeric=tuple(RANGES)):
        lines = frame.index.to_numpy()
        who, group = frame["participant"], frame["group"]
        first = np.fromiter((line_of.setdefault(p, n) for p, n in
                             zip(who.to_numpy(object).tolist(), lines.tolist())), np.int64,
                            len(who))
        ok = (who != "").to_numpy() & group.isin(GROUPS).to_numpy() & (first == lines)
        answers = {}
        for column, (lo, hi) in RANGES.items():
            x = frame[column]
            if not pd.api.types.is_numeric_dtype(x) or pd.api.types.is_bool_dtype(x):
                x = pd.to_numeric(x.astype(str), errors="coerce")  # stripped already
            x = np.array(x, dtype=float)  # a copy: the slow path writes into it
            ok &= (x >= lo) & (x <= hi)  # NaN (not a number, missing) fails
            answers[column] = x
        for i in np.flatnonzero(~ok):  # the slow path: name the problem, or accept the row
            rec = frame.iloc[i].to_dict()
            for column, x in _check_row(path, int(lines[i]), rec, int(first[i])).items():
                answers[column][i] = x
        parts.append(pd.DataFrame({"participant": who.to_numpy(object),
                                   "group": group.to_numpy(object), **answers}))
    if not sum(len(p) for p in parts):
        raise DataError(f"{path}: no data rows")
    out = pd.concat(parts, ignore_index=True)
    require_groups(path, dict(zip(out["participant"], out["group"])))
    return out


def score(answers: pd.DataFrame) -> pd.DataFrame:
    """participant, group, nasa_tlx (0-100), sus (0-100), mdmt_capability (0-7)."""
    tlx = answers[list(TLX)].to_numpy(float).mean(1)
    sus_items = answers[list(SUS)].to_numpy(float)
    sus = 2.5 * ((sus_items[:, 0::2] - 1).sum(1) + (5 - sus_items[:, 1::2]).sum(1))
    mdmt = answers[list(MDMT_CAPABILITY)].to_numpy(float).mean(1)
    return pd.DataFrame({"participant": answers["participant"], "group": answers["group"],
                         "nasa_tlx": tlx, "sus": sus, "mdmt_capability": mdmt})


def _per_measure(test, scores: pd.DataFrame) -> pd.DataFrame:
    """``test(values, groups)`` of each score, stacked with a leading ``measure`` column."""
    frames = []
    for measure in SCORES:
        table = test(scores[measure].to_numpy(), scores["group"].to_numpy())
        table.insert(0, "measure", measure)
        frames.append(table)
    return pd.concat(frames, ignore_index=True)


def tukey(scores: pd.DataFrame) -> pd.DataFrame:
    """Tukey HSD with Cohen's d of each score: tukey.csv columns with a leading ``measure``."""
    return _per_measure(stats.tukey_hsd, scores)


def analyse(scores: pd.DataFrame) -> pd.DataFrame:
    """The 2x2 ANOVA of each score: anova.csv columns with a leading ``measure`` column."""
    return _per_measure(stats.anova_2x2, scores)
