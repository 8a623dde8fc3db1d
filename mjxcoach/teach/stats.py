"""Statistics of a teaching study: 2x2 factorial ANOVA, Tukey HSD, Cohen's d, power.

The design is the paper's: factor ``decomposition`` (skills + instruction: random_skill,
play_to_coach) x factor ``bandit`` (ZPDES: partition, play_to_coach), one value per participant
(the success-rate improvement, or a questionnaire score).

* :func:`anova_2x2` - Type II sums of squares (equal to Types I and III for the balanced
  design of a simulated study; Type II for an unbalanced real one), F, p and the paper's
  eta^2 = SS_effect / SS_total, with the signed effect and its Cohen's d (``anova.csv``:
  ``effect, F, df1, df2, p, eta2, difference, cohens_d``): ``difference`` is the mean of the
  factor's "yes" cells minus the mean of its "no" cells (unweighted cell means; for the
  interaction, the same contrast of its two diagonals, (random + play_to_coach) - (partition +
  random_skill), halved: half the decomposition effect with the bandit minus without it), so
  every effect's ``cohens_d``, the difference over the full model's residual sd, is on one
  scale, |d| = 2 sqrt(F / N) in a balanced study (as ``teach.calibration`` computes it).
  Every group must be present and N > 4 (else the design is rank-deficient or has no error
  df: a ValueError); the loaders of real data ask for ``MIN_PER_GROUP`` per group.
* :func:`anova_2x2_batch` - the same (signed effects too) for a batch of balanced studies at
  once (power analysis, ``mjxcoach.teach.compare``): arrays ``(R, 4, n)``, vectorised.
* :func:`tukey_hsd` - Tukey-Kramer HSD between the 4 groups, plus the two factor-level
  comparisons the paper reports (decomposition yes vs no, bandit yes vs no), all with the error
  term of the full 2x2 model (df N - 4: the paper's F_{1,24} for 28 people) and Cohen's d =
  mean difference / that model's residual sd. This is the reading the paper's numbers support:
  its post hoc p equals its ANOVA p for each factor (decomposition 0.037 and 0.037, MDMT 0.021
  and 0.021), which holds for a two-level Tukey test on the full model's error (q = sqrt(2) t,
  t^2 = F in a balanced design), and its d follows from its F as d = sqrt(F (1/14 + 1/14))
  (4.858 -> 0.833, 6.149 -> 0.937). ``error="levels"`` gives the other reading: each
  comparison with the error of its own levels only (df N - 2 for a factor) and the pooled sd
  of the two sides.
* :func:`mastered_test` - Table I: skills mastered, Partition vs Play-to-Coach (Student's t
  test; the paper reports mean +- sd and "differs significantly").
* :func:`power` - the fraction of replications with p < alpha per effect.

**Undefined, not infinite.** Where the groups do not vary within (every participant of a cell
scores the same, e.g. a floor effect), the error variance is zero and F, p, q and d have no
value: they are NaN, never inf or p = 0, and the row's ``note`` says why
(:data:`NO_VARIANCE`); such a study never counts as significant in :func:`power`. "Zero" is
relative to the data's scale (a residual sd below 1e-9 of the values' root mean square, the
size of float64 rounding in the cell means).
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy import stats

from mjxcoach.teach.config import GROUPS

EFFECTS = ("decomposition", "bandit", "decomposition:bandit")
ANOVA_COLUMNS = ["effect", "F", "df1", "df2", "p", "eta2", "difference", "cohens_d", "note"]
TUKEY_COLUMNS = ["comparison", "group1", "group2", "meandiff", "p_adj", "lower", "upper",
                 "reject", "cohens_d", "note"]
NO_VARIANCE = "undefined: no variance within the groups (every participant of a group the same)"


def _no_variance(mse, values):
    """The error variance is zero up to rounding, relative to the values' scale."""
    scale = np.mean(np.square(values), axis=-1) if np.ndim(values) else values**2
    return np.asarray(mse) <= 1e-18 * np.maximum(scale, 1e-300)
# Participants per group that real data must have: 1 per cell and N > 4 make the ANOVA
# estimable, but a group of 1 has no sd (Cohen's d, error bars), so 2.
MIN_PER_GROUP = 2


def factors(groups) -> tuple[np.ndarray, np.ndarray]:
    """(decomposition, bandit) 0/1 arrays for group names or indices into GROUPS."""
    idx = np.array([GROUPS.index(g) if isinstance(g, str) else int(g) for g in groups])
    return (idx >= 2).astype(float), (idx % 2 == 1).astype(float)


def _rss(y, *columns):
    x = np.column_stack([np.ones_like(y), *columns])
    beta, *_ = np.linalg.lstsq(x, y, rcond=None)
    r = y - x @ beta
    return float(r @ r), x.shape[1]


def anova_2x2(values: ArrayLike, groups: ArrayLike) -> pd.DataFrame:
    """Type II 2x2 ANOVA of ``values`` (N,) by ``groups`` (N,) names/indices: anova.csv rows."""
    y = np.asarray(values, np.float64)
    a, b = factors(groups)
    if len(y) != len(a):
        raise ValueError(f"values ({len(y)}) and groups ({len(a)}) differ in length")
    cells = np.bincount((2 * a + b).astype(int), minlength=4)  # in GROUPS order
    if (cells == 0).any() or len(y) <= 4:
        counts = ", ".join(f"{g}: {n}" for g, n in zip(GROUPS, cells))
        raise ValueError(f"the 2x2 ANOVA needs every group present and more than 4 values in "
                         f"all (got {counts})")
    ca, cb = a - 0.5, b - 0.5  # centred codes: A and B are not confounded with AB
    rss_a, _ = _rss(y, ca)
    rss_b, _ = _rss(y, cb)
    rss_ab, _ = _rss(y, ca, cb)
    rss_full, k = _rss(y, ca, cb, ca * cb)
    df2 = len(y) - k
    ss = {"decomposition": rss_b - rss_ab, "bandit": rss_a - rss_ab,
          "decomposition:bandit": rss_ab - rss_full}
    ss_total = float(((y - y.mean()) ** 2).sum())
    mse = rss_full / df2
    cell = np.array([y[(2 * a + b) == i].mean() for i in range(4)])  # GROUPS order
    difference = {"decomposition": (cell[2] + cell[3] - cell[0] - cell[1]) / 2,
                  "bandit": (cell[1] + cell[3] - cell[0] - cell[2]) / 2,
                  "decomposition:bandit": (cell[0] + cell[3] - cell[1] - cell[2]) / 2}
    undefined = bool(_no_variance(mse, y))
    rows = []
    for effect in EFFECTS:
        f = np.nan if undefined else ss[effect] / mse
        rows.append({"effect": effect, "F": f, "df1": 1, "df2": df2,
                     "p": np.nan if undefined else float(stats.f.sf(f, 1, df2)),
                     "eta2": ss[effect] / ss_total if ss_total > 0 else np.nan,
                     "difference": float(difference[effect]),
                     "cohens_d": np.nan if undefined else float(difference[effect] / np.sqrt(mse)),
                     "note": NO_VARIANCE if undefined else ""})
    return pd.DataFrame(rows, columns=ANOVA_COLUMNS)


def anova_2x2_batch(values) -> dict[str, np.ndarray]:
    """Balanced batch: ``values`` (..., 4, n) in GROUPS order -> {"F", "p", "eta2",
    "difference", "cohens_d"} (..., 3) and "df2".

    Balanced closed form: SS_A = 2n sum_a (mean_a - mean)^2, SS_B likewise,
    SS_AB = n sum_cells (cell - mean)^2 - SS_A - SS_B, SS_error = within-cell squares.
    """
    y = np.asarray(values, np.float64)
    n = y.shape[-1]
    cell = y.mean(-1)  # (..., 4) in GROUPS order: (d, b) = (0,0) (0,1) (1,0) (1,1)
    grand = cell.mean(-1, keepdims=True)
    cell2 = cell.reshape(cell.shape[:-1] + (2, 2))  # [decomposition, bandit]
    a_means, b_means = cell2.mean(-1), cell2.mean(-2)
    ss_a = 2 * n * ((a_means - grand) ** 2).sum(-1)
    ss_b = 2 * n * ((b_means - grand) ** 2).sum(-1)
    ss_ab = n * ((cell - grand) ** 2).sum(-1) - ss_a - ss_b
    ss_e = ((y - cell[..., None]) ** 2).sum((-1, -2))
    ss_t = ss_a + ss_b + ss_ab + ss_e
    df2 = 4 * (n - 1)
    ss = np.stack([ss_a, ss_b, ss_ab], -1)
    c = cell
    difference = np.stack([(c[..., 2] + c[..., 3] - c[..., 0] - c[..., 1]) / 2,
                           (c[..., 1] + c[..., 3] - c[..., 0] - c[..., 2]) / 2,
                           (c[..., 0] + c[..., 3] - c[..., 1] - c[..., 2]) / 2], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        mse = ss_e / df2
        undefined = _no_variance(mse, y.reshape(y.shape[:-2] + (-1,)))[..., None]
        f = np.where(undefined, np.nan, ss / mse[..., None])
        eta2 = ss / ss_t[..., None]
        d = np.where(undefined, np.nan, difference / np.sqrt(mse)[..., None])
    return {"F": f, "p": stats.f.sf(f, 1, df2), "eta2": eta2, "df2": df2,
            "difference": difference, "cohens_d": d}


def cohens_d(x, y) -> float:
    """(mean(y) - mean(x)) / pooled sd."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    nx, ny = len(x), len(y)
    pooled = ((nx - 1) * x.var(ddof=1) + (ny - 1) * y.var(ddof=1)) / (nx + ny - 2)
    if _no_variance(pooled, np.concatenate([x, y])):
        return np.nan
    return float((y.mean() - x.mean()) / np.sqrt(pooled))


def _tukey_rows(values, labels, order, comparison, alpha, error=None):
    """Tukey-Kramer rows between the levels of ``labels``; ``error`` = (mse, df) of another
    model (the full 2x2 one), else the one-way error of these levels; Cohen's d over sqrt(mse)
    with ``error``, else over the pooled sd of each pair."""
    values = np.asarray(values, np.float64)
    labels = np.asarray(labels)
    present = [g for g in order if (labels == g).any()]
    groups = {g: values[labels == g] for g in present}
    k = len(present)
    if error is None:
        df = len(values) - k
        mse = sum(((v - v.mean()) ** 2).sum() for v in groups.values()) / df
    else:
        mse, df = error
    q_crit = stats.studentized_range.ppf(1 - alpha, k, df) if k > 1 else np.nan
    undefined = bool(_no_variance(mse, values))
    rows = []
    for g1, g2 in itertools.combinations(present, 2):
        x, y = groups[g1], groups[g2]
        diff = y.mean() - x.mean()
        se = np.sqrt(mse / 2 * (1 / len(x) + 1 / len(y)))
        q = np.nan if undefined else abs(diff) / se
        p = float(stats.studentized_range.sf(q, k, df)) if k > 1 and not undefined else np.nan
        half = q_crit * se
        d = diff / np.sqrt(mse) if error is not None and not undefined else cohens_d(x, y)
        rows.append({"comparison": comparison, "group1": g1, "group2": g2, "meandiff": diff,
                     "p_adj": min(p, 1.0), "lower": diff - half, "upper": diff + half,
                     "reject": bool(p < alpha), "cohens_d": float(d),
                     "note": NO_VARIANCE if undefined else ""})
    return rows


def full_model_error(values, groups) -> tuple[float, int]:
    """(MSE, df) of the full 2x2 model (the 4-cell one-way model: the same residuals)."""
    values = np.asarray(values, np.float64)
    names = np.asarray([g if isinstance(g, str) else GROUPS[int(g)] for g in groups])
    present = [g for g in GROUPS if (names == g).any()]
    df = len(values) - len(present)
    sse = sum(((values[names == g] - values[names == g].mean()) ** 2).sum() for g in present)
    return float(sse / df), int(df)


def tukey_hsd(values: ArrayLike, groups: ArrayLike, alpha: float = 0.05,
              error: str = "full") -> pd.DataFrame:
    """Tukey HSD between the groups, then decomposition and bandit (yes vs no): tukey.csv.

    ``error="full"`` (default): every comparison with the full 2x2 model's error term and
    Cohen's d over its residual sd (the paper's reading, module docstring); ``"levels"``: each
    comparison with the error of its own levels and the pooled sd of each pair.
    """
    if error not in ("full", "levels"):
        raise ValueError(f"error={error!r} is invalid: must be 'full' or 'levels'")
    names = np.array([g if isinstance(g, str) else GROUPS[int(g)] for g in groups])
    full = full_model_error(values, names) if error == "full" else None
    rows = _tukey_rows(values, names, GROUPS, "groups", alpha, full)
    a, b = factors(names)
    rows += _tukey_rows(values, np.where(a > 0, "yes", "no"), ("no", "yes"), "decomposition",
                        alpha, full)
    rows += _tukey_rows(values, np.where(b > 0, "yes", "no"), ("no", "yes"), "bandit", alpha,
                        full)
    return pd.DataFrame(rows, columns=TUKEY_COLUMNS)


MASTERED_COLUMNS = ["group1", "group2", "mean1", "sd1", "mean2", "sd2", "difference", "t", "df",
                    "p", "cohens_d", "note"]


def mastered_test(mastered, groups, group1: str = "partition",
                  group2: str = "play_to_coach") -> pd.DataFrame:
    """Table I: skills mastered in ``group1`` vs ``group2`` (mean, sd, Student's t test, d with
    the pooled sd); one row (``MASTERED_COLUMNS``)."""
    values = np.asarray(mastered, np.float64)
    names = np.asarray([g if isinstance(g, str) else GROUPS[int(g)] for g in groups])
    x, y = values[names == group1], values[names == group2]
    if len(x) < 2 or len(y) < 2:
        raise ValueError(f"the Table I test needs >= 2 participants in {group1} and {group2} "
                         f"(got {len(x)} and {len(y)})")
    undefined = np.isnan(cohens_d(x, y))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no variance: undefined, below
        res = stats.ttest_ind(y, x)
    return pd.DataFrame([{
        "group1": group1, "group2": group2, "mean1": x.mean(), "sd1": x.std(ddof=1),
        "mean2": y.mean(), "sd2": y.std(ddof=1), "difference": y.mean() - x.mean(),
        "t": np.nan if undefined else float(res.statistic), "df": len(x) + len(y) - 2,
        "p": np.nan if undefined else float(res.pvalue), "cohens_d": cohens_d(x, y),
        "note": NO_VARIANCE if undefined else ""}], columns=MASTERED_COLUMNS)


def mastered_test_batch(mastered) -> dict[str, np.ndarray]:
    """Balanced batch of Table I: ``mastered`` (..., 4, n) in GROUPS order -> {"partition",
    "play_to_coach"} (..., n) and "difference", "t", "p" (...): Student's t test of
    Play-to-Coach vs Partition per study, as :func:`mastered_test` (t and p NaN where
    neither group varies)."""
    values = np.asarray(mastered, np.float64)
    x = values[..., GROUPS.index("partition"), :]
    y = values[..., GROUPS.index("play_to_coach"), :]
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # equal counts: no variance
        res = stats.ttest_ind(y, x, axis=-1)
    n = x.shape[-1]
    pooled = (x.var(-1, ddof=1) + y.var(-1, ddof=1)) / 2 if n > 1 else np.zeros(x.shape[:-1])
    undefined = _no_variance(pooled, np.concatenate([x, y], -1))
    return {"partition": x, "play_to_coach": y, "difference": y.mean(-1) - x.mean(-1),
            "t": np.where(undefined, np.nan, res.statistic),
            "p": np.where(undefined, np.nan, res.pvalue)}


def power(values, per_group=None, alpha: float = 0.05) -> pd.DataFrame:
    """Power per effect from replicated studies ``values`` (R, 4, n_max).

    For each ``n`` in ``per_group`` (default: n_max) the first n participants of every group
    form a study of 4n; returns rows ``per_group, effect, power, mean_F, median_p``.
    """
    values = np.asarray(values, np.float64)
    n_max = values.shape[-1]
    per_group = (n_max,) if per_group is None else tuple(per_group)
    rows = []
    for n in per_group:
        if not 2 <= n <= n_max:
            raise ValueError(f"per_group={n} is invalid: must be in [2, {n_max}]")
        res = anova_2x2_batch(values[..., :n])
        for i, effect in enumerate(EFFECTS):
            f, p = res["F"][..., i], res["p"][..., i]
            defined = ~np.isnan(p)  # a study with no variance has no F or p (never significant)
            rows.append({"per_group": n, "effect": effect,
                         "power": float((p < alpha).mean()),
                         "mean_F": float(f[defined].mean()) if defined.any() else np.nan,
                         "median_p": float(np.median(p[defined])) if defined.any() else np.nan})
    return pd.DataFrame(rows)


def group_summary(values: ArrayLike, groups: ArrayLike,
                  name: str = "improvement") -> pd.DataFrame:
    """Mean, sd, sem, n per group (Fig. 6's bars and error bars): ``values`` (n,) and their
    ``groups`` (n,) -> one row per group."""
    names = np.array([g if isinstance(g, str) else GROUPS[int(g)] for g in groups])
    values = np.asarray(values, np.float64)
    rows = []
    for g in GROUPS:
        v = values[names == g]
        sd = float(v.std(ddof=1)) if len(v) > 1 else np.nan
        rows.append({"group": g, "n": len(v), f"{name}_mean": float(v.mean()) if len(v) else
                     np.nan, f"{name}_sd": sd, f"{name}_sem": sd / np.sqrt(len(v)) if len(v)
                     else np.nan})
    return pd.DataFrame(rows)
