"""Coded teacher-child sessions: the schema of the RUBI paper's Fig. 3, the 5 actions, the loader.

One CSV row per second: ``child_id, session_id, t`` and the 9 binary channels of Fig. 3::

    teacher_repeat     1) teacher repeats the name of the object
    teacher_ask        2) teacher asks a question
    teacher_hint       3) teacher gives a hint
    teacher_feedback   4) teacher gives feedback
    child_right        5) child touches the right object
    child_wrong        6) child touches the wrong object
    child_after_right  7) child touches the screen after giving the right answer
    child_far          8) child is far away, out of reach of the computer
    robot_name         9) RUBI says the name of the object

Actions (section V of the paper): ``repeat, ask, hint, feedback, none``, performed by either the
teacher or the robot. The *joint* action of a second merges the "teacher or robot" channels as the
paper does: repeat = ``teacher_repeat OR robot_name``; a teacher action wins over the robot's name
in the same second. The *teacher* action (Omega of eq. 2) is the teacher's own channel only.

More than one teacher action in one second is resolved, by default, by keeping the most specific
one in the order feedback > hint > ask > repeat; every such second is counted in
:class:`LoadInfo` (``strict=True`` raises instead, naming the row and columns). Every other
problem (missing column, a value that is not 0/1, a duplicated or missing second) is an error
naming the CSV line and column.
"""

from __future__ import annotations

import math
import os
import pathlib
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from mjxcoach.io.tables import DataError, read_csv, strip_text

TEACHER_CHANNELS = ("teacher_repeat", "teacher_ask", "teacher_hint", "teacher_feedback")
OBSERVATIONS = ("child_right", "child_wrong", "child_after_right", "child_far")
CHANNELS = TEACHER_CHANNELS + OBSERVATIONS + ("robot_name",)
COLUMNS = ("child_id", "session_id", "t") + CHANNELS

ACTIONS = ("repeat", "ask", "hint", "feedback", "none")
ACTION_LABELS = ("Repeat object name", "Ask a question", "Give a hint", "Give feedback",
                 "No action")
REPEAT, ASK, HINT, FEEDBACK, NONE = range(5)
NUM_ACTIONS = 5
NUM_OBSERVATIONS = 4
# the kept action when a teacher codes several in one second (most specific first)
TEACHER_PRIORITY = (FEEDBACK, HINT, ASK, REPEAT)
PAD_MULTIPLE = 60  # sessions are padded to a multiple of this many seconds (fixed jit shapes)


class Sessions(NamedTuple):
    """A cohort of coded sessions, padded to a common length T (``mask`` marks real seconds).

    observations: [N, T, 4] float32, the child channels (OBSERVATIONS order)
    action: [N, T] int32 in 0..4, the joint (teacher or robot) action (ACTIONS order)
    teacher_action: [N, T] int32, the teacher's own action (Omega of eq. 2; 4 = none)
    robot_action: [N, T] int32, the robot's action (robot_name -> repeat, else none)
    mask: [N, T] bool
    child: [N] int32, index of the session's child in 0..C-1 (the leave-one-child-out folds)
    """

    observations: np.ndarray
    action: np.ndarray
    teacher_action: np.ndarray
    robot_action: np.ndarray
    mask: np.ndarray
    child: np.ndarray


class LoadInfo(NamedTuple):
    child_ids: tuple  # child id (as in the CSV) of each child index
    session_ids: tuple  # (child_id, session_id) of each session row of Sessions
    num_rows: int
    num_teacher_conflicts: int  # seconds with >1 teacher action, resolved by TEACHER_PRIORITY
    conflict_rows: tuple  # their CSV line numbers (first 20)
    num_robot_overlaps: int  # seconds where the robot's name and another teacher action coincide


def padded_length(seconds: int) -> int:
    return int(math.ceil(seconds / PAD_MULTIPLE) * PAD_MULTIPLE)


def joint_action(teacher_action, robot_action):
    """The teacher's action where she acts, else the robot's (numpy or jax arrays)."""
    xp = np if isinstance(teacher_action, np.ndarray) else jnp
    return xp.where(teacher_action != NONE, teacher_action, robot_action)


def teacher_action_from_channels(channels: np.ndarray) -> np.ndarray:
    """[..., 4] 0/1 teacher channels (TEACHER_CHANNELS order) -> action index, by priority."""
    out = np.full(channels.shape[:-1], NONE, dtype=np.int32)
    for a in reversed(TEACHER_PRIORITY):  # highest priority written last
        out = np.where(channels[..., a] > 0, a, out)
    return out


def _numeric(column, whole: bool = False) -> bool:
    """The CSV parser read the column as numbers (integers if ``whole``), not as text."""
    import pandas as pd

    kind = column.dtype
    if pd.api.types.is_bool_dtype(kind):  # "True"/"False" are not 0/1
        return False
    return pd.api.types.is_integer_dtype(kind) or (not whole and pd.api.types.is_float_dtype(kind))


def _sessions_in_order(child, session, t):
    """The (child, session) keys in order of first appearance and, for each, its row indices
    sorted by t (stable): one sort of all rows, linear in the file but for that sort."""
    import pandas as pd

    c_codes, c_names = pd.factorize(child)
    s_codes, s_names = pd.factorize(session)
    code = c_codes.astype(np.int64) * len(s_names) + s_codes
    unique, first, inverse = np.unique(code, return_index=True, return_inverse=True)
    order = np.argsort(first)  # the keys in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    row_rank = rank[inverse.reshape(-1)]
    perm = np.lexsort((t, row_rank))  # by key, then by t; stable on equal t
    groups = np.split(perm, np.flatnonzero(np.diff(row_rank[perm])) + 1)
    keys = [(c_names[u // len(s_names)], s_names[u % len(s_names)]) for u in unique[order]]
    return keys, groups


def load_sessions(path: os.PathLike, strict: bool = False, pad_to: int | None = None):
    """Read and validate a coded-sessions CSV -> ``(Sessions, LoadInfo)``.

    ``strict``: more than one teacher action in a second is an error instead of a counted fix.
    ``pad_to``: the padded length T (default: the longest session rounded up to 60 s).
    """
    import pandas as pd

    path = pathlib.Path(path)
    # numbers parse in C; a column with anything else stays text and is checked as text
    df = read_csv(path, COLUMNS, keep_default_na=False, dtype={"child_id": str, "session_id": str})
    df.columns = [c.strip() for c in df.columns]
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)}; the coded-sessions "
                        f"schema is {', '.join(COLUMNS)}")
    if len(df) == 0:
        raise DataError(f"{path}: no rows")
    line = np.arange(len(df)) + 2  # CSV line numbers (the header is line 1)

    values = {}
    for col in CHANNELS:
        if _numeric(df[col]):
            raw = df[col].to_numpy()
            ok, on = np.isin(raw, (0, 1)), raw == 1
        else:
            text = strip_text(df[col].astype(str))
            ok, on = text.isin(("0", "1", "0.0", "1.0")).to_numpy(), text.isin(("1", "1.0"))
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise DataError(f"{path}: line {line[i]}, column {col}: value "
                            f"{str(df[col].iloc[i])!r} is not 0 or 1")
        values[col] = np.asarray(on, bool)
    if _numeric(df["t"]):
        t_num = df["t"].to_numpy(np.float64)
    else:
        t_num = pd.to_numeric(strip_text(df["t"].astype(str)), errors="coerce").to_numpy()
    with np.errstate(invalid="ignore"):  # beyond 2**53 a float has no whole seconds to tell
        bad = ~np.isfinite(t_num) | (np.round(t_num) != t_num) | (np.abs(t_num) > 2.0**53)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataError(f"{path}: line {line[i]}, column t: value {str(df['t'].iloc[i])!r} is "
                        "not a whole number of seconds")
    t = df["t"].to_numpy(np.int64) if _numeric(df["t"], whole=True) else t_num.astype(np.int64)
    for col in ("child_id", "session_id"):
        empty = (strip_text(df[col]) == "").to_numpy()
        if empty.any():
            raise DataError(f"{path}: line {line[int(np.flatnonzero(empty)[0])]}, column {col}: "
                            "empty")
    child = strip_text(df["child_id"]).to_numpy()
    session = strip_text(df["session_id"]).to_numpy()

    teacher = np.stack([values[c] for c in TEACHER_CHANNELS], -1)
    n_teacher = teacher.sum(-1)
    conflicts = np.flatnonzero(n_teacher > 1)
    if strict and len(conflicts):
        i = int(conflicts[0])
        cols = [c for c in TEACHER_CHANNELS if values[c][i]]
        raise DataError(f"{path}: line {line[i]}, columns {', '.join(cols)}: more than one "
                        "teacher action in one second")
    if len(conflicts):
        warnings.warn(f"{path}: {len(conflicts)} second(s) with more than one teacher action "
                      "(first at line {}); kept the most specific (feedback > hint > ask > "
                      "repeat)".format(line[conflicts[0]]), stacklevel=2)
    overlaps = int(np.sum(values["robot_name"] & (n_teacher > 0) & ~values["teacher_repeat"]))

    keys, groups = _sessions_in_order(child, session, t)
    child_ids = tuple(dict.fromkeys(child))
    lengths, rows = [], []
    for key, idx in zip(keys, groups):
        ts = t[idx]
        dup = np.flatnonzero(np.diff(ts) == 0)
        if len(dup):
            a, b = idx[dup[0]], idx[dup[0] + 1]
            raise DataError(f"{path}: lines {line[a]} and {line[b]}, column t: second {ts[dup[0]]}"
                            f" of child {key[0]} session {key[1]} is coded twice")
        gap = np.flatnonzero(np.diff(ts) > 1)
        if len(gap):
            a = idx[gap[0] + 1]
            raise DataError(f"{path}: line {line[a]}, column t: child {key[0]} session {key[1]} "
                            f"jumps from second {ts[gap[0]]} to {ts[gap[0] + 1]} (missing "
                            "seconds)")
        lengths.append(len(idx))
        rows.append(idx)
    T = pad_to if pad_to is not None else padded_length(max(lengths))
    if T < max(lengths):
        raise ValueError(f"pad_to={T} is shorter than the longest session ({max(lengths)} s)")
    N = len(keys)
    obs = np.zeros((N, T, NUM_OBSERVATIONS), np.float32)
    t_act = np.full((N, T), NONE, np.int32)
    r_act = np.full((N, T), NONE, np.int32)
    mask = np.zeros((N, T), bool)
    for n, idx in enumerate(rows):
        L = len(idx)
        obs[n, :L] = np.stack([values[c][idx] for c in OBSERVATIONS], -1)
        t_act[n, :L] = teacher_action_from_channels(teacher[idx])
        r_act[n, :L] = np.where(values["robot_name"][idx], REPEAT, NONE)
        mask[n, :L] = True
    position = {c: i for i, c in enumerate(child_ids)}  # not child_ids.index: O(children)
    child_index = np.array([position[k[0]] for k in keys], np.int32)
    sessions = Sessions(obs, joint_action(t_act, r_act).astype(np.int32), t_act, r_act, mask,
                        child_index)
    info = LoadInfo(child_ids, tuple(keys), len(df), len(conflicts),
                    tuple(int(line[i]) for i in conflicts[:20]), overlaps)
    return sessions, info


def write_sessions(path: os.PathLike, sessions: Sessions,
                   child_ids: Sequence[str] | None = None) -> pathlib.Path:
    """Write sessions in the coded-sessions CSV schema (only the robot's name is a robot channel:
    a robot action other than repeat, as a deployed learned policy may take, is not coded)."""
    import pandas as pd

    s = Sessions(*map(np.asarray, sessions))
    frames = []
    seen: dict[int, int] = {}
    for n in range(s.mask.shape[0]):
        c = int(s.child[n])
        seen[c] = seen.get(c, 0) + 1
        L = int(s.mask[n].sum())
        cols = {"child_id": child_ids[c] if child_ids else f"child{c}",
                "session_id": seen[c], "t": np.arange(L)}
        for a, name in enumerate(TEACHER_CHANNELS):
            cols[name] = (s.teacher_action[n, :L] == a).astype(int)
        for k, name in enumerate(OBSERVATIONS):
            cols[name] = s.observations[n, :L, k].astype(int)
        cols["robot_name"] = (s.robot_action[n, :L] == REPEAT).astype(int)
        frames.append(pd.DataFrame(cols)[list(COLUMNS)])
    path = pathlib.Path(path)
    pd.concat(frames).to_csv(path, index=False)
    return path
