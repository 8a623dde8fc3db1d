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
  0-7, or ``does_not_fit`` (the form's "Does Not Fit" box); the score is the mean of the items
  rated (as the MDMT's authors score it); a participant with all four ``does_not_fit`` has no
  MDMT score and is left out of that measure's analysis.

SUS and MDMT items are whole numbers. Every answer must be present and in range, each
participant listed once, and each group must have at least ``stats.MIN_PER_GROUP``
participants; an error names the file, the line (the header is line 1) and the column. Extra
columns are ignored: the coach's export (``answers.csv``) adds the experience questionnaire
(:data:`EXPERIENCE`, 1-5, and the open questions :data:`OPEN`) after these.

The wording of every item is :data:`ITEMS` (the participant's page shows it; the server's
messages name an item by it). The paper's own experience questionnaire ("a 5-point Likert
scale questionnaire and open questions") is not published item by item: :data:`EXPERIENCE`
asks about what the paper reports from it (focused training, trust in and fit of the shown
skills, confidence), and :data:`OPEN` its two open questions (improvements to the system; why
a shown skill was not used in the evaluation, asked of the groups shown skills).
"""

from __future__ import annotations

import math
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
WHOLE_NUMBERS = (*SUS, *MDMT_CAPABILITY)  # Likert items: whole numbers only
DOES_NOT_FIT = "does_not_fit"  # an MDMT item's "Does Not Fit" box
TLX_STEP = 5  # the TLX's 21 gradations: 0, 5, ..., 100
EXPERIENCE = ("exp_improved", "exp_focused", "exp_confident", "exp_trust", "exp_fit",
              "exp_again")
OPEN = ("open_improve", "open_not_used")
OPEN_MAX_CHARS = 2000
# the open questions asked of some groups only (the others are not shown them)
OPEN_GROUPS = {"open_not_used": ("random_skill", "play_to_coach")}
EXPORT_COLUMNS = (*COLUMNS, *EXPERIENCE, *OPEN)  # the coach's answers.csv

_TLX_TEXT = {
    "tlx_mental": ("Mental demand", "How mentally demanding was the task?"),
    "tlx_physical": ("Physical demand", "How physically demanding was the task?"),
    "tlx_temporal": ("Temporal demand", "How hurried or rushed was the pace of the task?"),
    "tlx_performance": ("Performance", "How successful were you in accomplishing what you "
                        "were asked to do?"),
    "tlx_effort": ("Effort", "How hard did you have to work to accomplish your level of "
                   "performance?"),
    "tlx_frustration": ("Frustration", "How insecure, discouraged, irritated, stressed, and "
                        "annoyed were you?"),
}
_SUS_TEXT = (
    "I think that I would like to use this system frequently.",
    "I found the system unnecessarily complex.",
    "I thought the system was easy to use.",
    "I think that I would need the support of a technical person to be able to use this "
    "system.",
    "I found the various functions in this system were well integrated.",
    "I thought there was too much inconsistency in this system.",
    "I would imagine that most people would learn to use this system very quickly.",
    "I found the system very cumbersome to use.",
    "I felt very confident using the system.",
    "I needed to learn a lot of things before I could get going with this system.",
)
_EXPERIENCE_TEXT = {
    "exp_improved": "I got better at repelling the puck into the goal during the session.",
    "exp_focused": "The training focused on the shots I needed to practise.",
    "exp_confident": "I am confident that I can hit the puck into the goal the way I practised.",
    "exp_trust": "I trusted the way the robot coach asked me to play.",
    "exp_fit": "What the robot coach asked me to do fit the way I like to play.",
    "exp_again": "I would like to train with this robot coach again.",
}
_OPEN_TEXT = {
    "open_improve": "What improvements could be made to the current system?",
    "open_not_used": "In the last rounds, if you did not use the skills the coach showed you, "
                     "why not?",
}


def _items() -> dict:
    items = {}
    for key, (name, question) in _TLX_TEXT.items():
        anchors = ("perfect", "failure") if key == "tlx_performance" else ("very low",
                                                                           "very high")
        items[key] = {"section": "tlx", "name": name, "text": f"{name}: {question}",
                      "kind": "tlx", "lo": 0, "hi": 100, "step": TLX_STEP, "anchors": anchors}
    for i, text in enumerate(_SUS_TEXT):
        items[SUS[i]] = {"section": "sus", "name": f"usability statement {i + 1} ('{text}')",
                         "text": text, "kind": "likert", "lo": 1, "hi": 5,
                         "anchors": ("strongly disagree", "strongly agree")}
    for key in MDMT_CAPABILITY:
        word = key.removeprefix("mdmt_")
        items[key] = {"section": "mdmt", "name": f"'{word}'", "text": word, "kind": "likert",
                      "lo": 0, "hi": 7, "anchors": ("not at all", "very"),
                      "does_not_fit": True}
    for key, text in _EXPERIENCE_TEXT.items():
        items[key] = {"section": "experience", "name": f"'{text}'", "text": text,
                      "kind": "likert", "lo": 1, "hi": 5,
                      "anchors": ("strongly disagree", "strongly agree")}
    for key, text in _OPEN_TEXT.items():
        items[key] = {"section": "open", "name": f"'{text}'", "text": text, "kind": "open",
                      "max_chars": OPEN_MAX_CHARS}
    return items


# item -> its wording and its answers: section, name (how a message names it), text (what
# the page shows), kind (tlx | likert | open), lo, hi, step, anchors, does_not_fit
ITEMS = _items()
SECTIONS = {
    "tlx": "NASA Task Load Index: move each slider to the point that matches your experience "
           "of the task",
    "sus": "System Usability Scale: how much do you agree with each statement?",
    "mdmt": "How well does each word describe the robot coach? (0 = not at all, 7 = very; "
            "tick 'does not fit' where the word does not fit the robot)",
    "experience": "Your experience with the robot coach: how much do you agree with each "
                  "statement?",
    "open": "Open questions (optional)",
}


def items_for(group: str) -> list[str]:
    """The items a participant of ``group`` is asked, in order."""
    return [k for k in ITEMS if group in OPEN_GROUPS.get(k, (group,))]


def form(group: str) -> list[dict]:
    """The questionnaire as the participant's page draws it: sections of items."""
    out = []
    for key in items_for(group):
        item = ITEMS[key]
        if not out or out[-1]["section"] != item["section"]:
            out.append({"section": item["section"], "title": SECTIONS[item["section"]],
                        "items": []})
        out[-1]["items"].append({"key": key, **item})
    return out


def _shown(value, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def check_answers(answers, group: str) -> dict:
    """A page's answers checked against :data:`ITEMS` (the items of ``group``): every rated
    item answered, with a whole number in range (TLX: a multiple of 5; MDMT also
    ``does_not_fit``), open answers text of at most :data:`OPEN_MAX_CHARS` (may be empty),
    nothing else. Returns the answers; a ValueError names the items by their wording."""
    if not isinstance(answers, dict):
        raise ValueError("answers must be an object of item -> answer")
    keys = items_for(group)
    extra = [k for k in answers if k not in keys]
    if extra:
        listed = ", ".join(_shown(k) for k in extra[:3])
        more = f" and {len(extra) - 3} more" if len(extra) > 3 else ""
        raise ValueError(f"answers: unknown field(s) {listed}{more}; this questionnaire has "
                         f"only its {len(keys)} items")
    missing = [k for k in keys if ITEMS[k]["kind"] != "open" and answers.get(k) is None]
    if missing:
        names = "; ".join(ITEMS[k]["name"] for k in missing[:3])
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise ValueError(f"please answer every question: {names}{more} "
                         f"{'is' if len(missing) == 1 else 'are'} not answered")
    out = {}
    for key in keys:
        item, value = ITEMS[key], answers.get(key)
        if item["kind"] == "open":
            value = "" if value is None else value
            if not isinstance(value, str) or len(value) > item["max_chars"]:
                raise ValueError(f"{item['name']}: the answer must be text of at most "
                                 f"{item['max_chars']} characters")
            out[key] = value.strip()
            continue
        if item.get("does_not_fit") and value == DOES_NOT_FIT:
            out[key] = DOES_NOT_FIT
            continue
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        step = item.get("step", 1)
        if isinstance(value, bool) or not isinstance(value, int) or not (
                item["lo"] <= value <= item["hi"]) or value % step:
            allowed = (f"a multiple of {step} from {item['lo']} to {item['hi']}" if step > 1
                       else f"a whole number from {item['lo']} to {item['hi']}")
            if item.get("does_not_fit"):
                allowed += " or 'does not fit'"
            raise ValueError(f"{item['name']}: the answer must be {allowed}, got "
                             f"{_shown(value)}")
        out[key] = value
    return out


def export_row(participant: str, group: str, answers: dict) -> list:
    """One row of the coach's ``answers.csv`` (:data:`EXPORT_COLUMNS`)."""
    return [participant, group, *("" if answers.get(c) is None else answers[c]
                                  for c in EXPORT_COLUMNS[2:])]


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
        if raw == DOES_NOT_FIT and column in MDMT_CAPABILITY:
            values[column] = math.nan
            continue
        try:
            x = float(raw)
        except ValueError:
            fail(column, f"{_shown(raw)} is not a number" + (
                f" (or {DOES_NOT_FIT})" if column in MDMT_CAPABILITY else ""))
        if not lo <= x <= hi:  # also rejects nan
            fail(column, f"{_shown(raw)} is out of range [{lo}, {hi}]")
        if column in WHOLE_NUMBERS and not x.is_integer():
            fail(column, f"{raw} is not a whole number (the item is rated {lo}, {lo + 1}, "
                         f"..., {hi})")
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
            if column in WHOLE_NUMBERS:
                ok &= x == np.floor(x)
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
    rated = np.isfinite(out[list(MDMT_CAPABILITY)].to_numpy(float)).any(1)
    if not rated.all():  # those with every MDMT item 'does not fit' have no MDMT score
        require_groups(f"{path} (the MDMT score, of those who rated an item)",
                       dict(zip(out["participant"][rated], out["group"][rated])))
    return out


def score(answers: pd.DataFrame) -> pd.DataFrame:
    """participant, group, nasa_tlx (0-100), sus (0-100), mdmt_capability (0-7)."""
    tlx = answers[list(TLX)].to_numpy(float).mean(1)
    sus_items = answers[list(SUS)].to_numpy(float)
    sus = 2.5 * ((sus_items[:, 0::2] - 1).sum(1) + (5 - sus_items[:, 1::2]).sum(1))
    items = answers[list(MDMT_CAPABILITY)].to_numpy(float)  # NaN: does not fit
    rated = np.isfinite(items).sum(1)
    mdmt = np.where(rated > 0, np.nansum(items, 1) / np.maximum(rated, 1), np.nan)
    return pd.DataFrame({"participant": answers["participant"], "group": answers["group"],
                         "nasa_tlx": tlx, "sus": sus, "mdmt_capability": mdmt})


def _per_measure(test, scores: pd.DataFrame) -> pd.DataFrame:
    """``test(values, groups)`` of each score, stacked with a leading ``measure`` column."""
    frames = []
    for measure in SCORES:  # a participant without a score of it (MDMT: no item fit) left out
        values = scores[measure].to_numpy(float)
        kept = np.isfinite(values)
        table = test(values[kept], scores["group"].to_numpy()[kept])
        table.insert(0, "measure", measure)
        frames.append(table)
    return pd.concat(frames, ignore_index=True)


def tukey(scores: pd.DataFrame) -> pd.DataFrame:
    """Tukey HSD with Cohen's d of each score: tukey.csv columns with a leading ``measure``."""
    return _per_measure(stats.tukey_hsd, scores)


def analyse(scores: pd.DataFrame) -> pd.DataFrame:
    """The 2x2 ANOVA of each score: anova.csv columns with a leading ``measure`` column."""
    return _per_measure(stats.anova_2x2, scores)
