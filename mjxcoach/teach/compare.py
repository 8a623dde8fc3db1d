"""The paper's findings as held-out predictions: paper vs simulated, with intervals.

The simulated study is never fitted to these numbers; they are what its learner model is checked
against (a simulated result is evidence only for its model). For each effect of the 2x2 ANOVA on
the success-rate improvement (``stats.EFFECTS``) and for Table I (skills mastered, Partition vs
Play-to-Coach), :func:`paper_vs_simulated` gives, over the replicated studies of ``n`` people
per group (the paper's 7):

* the expected value of F, p, eta^2, the signed difference and Cohen's d, with the 95 %
  interval of that expectation (mean +- 1.96 sem over replications), and the 95 % range of one
  study's value (2.5th to 97.5th percentile);
* how often one study finds the effect significant (p < alpha) and with the paper's sign, with
  the Wilson 95 % interval of that rate.

The paper's values (section VI-D, Table I): decomposition F(1,24) = 4.858, p = 0.037,
eta^2 = 0.146, d = 0.833, helping; bandit F = 1.151, p = 0.294, eta^2 = 0.035; interaction
F = 3.338, p = 0.080, eta^2 = 0.100 (the signs of these two are not reported); skills mastered
5.00 +- 1.51 (Partition) and 8.00 +- 2.51 (Play-to-Coach), "significantly" different (no test
statistic reported). Where the paper gives no value the table says so (NaN).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats as sps

from mjxcoach.teach import stats

# effect -> (F, p, eta2, sign of the difference (+1 helps, 0 not reported), d)
PAPER_ANOVA = {
    "decomposition": (4.858, 0.037, 0.146, 1, 0.833),
    "bandit": (1.151, 0.294, 0.035, 0, np.nan),
    "decomposition:bandit": (3.338, 0.080, 0.100, 0, np.nan),
}
PAPER_MASTERED = {"partition": (5.00, 1.51), "play_to_coach": (8.00, 2.51)}
PAPER_N = 7  # participants per group

COLUMNS = ["measure", "statistic", "paper", "expected", "expected_lo", "expected_hi",
           "one_study_lo", "one_study_hi", "replications"]


def _summary(values) -> tuple[float, float, float, float, float]:
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return (np.nan,) * 5
    mean = v.mean()
    half = 1.96 * v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else np.nan
    lo, hi = np.percentile(v, [2.5, 97.5])
    return mean, mean - half, mean + half, lo, hi


def _row(measure, statistic, paper, values, proportion: bool = False):
    """One table row; a ``proportion`` (0/1 values) gets the Wilson interval of its rate."""
    mean, lo, hi, one_lo, one_hi = _summary(values)
    if proportion:
        v = np.asarray(values)[np.isfinite(values)]
        ci = sps.binomtest(int(v.sum()), len(v)).proportion_ci(0.95, method="wilson")
        lo, hi = ci.low, ci.high
    return {"measure": measure, "statistic": statistic, "paper": paper, "expected": mean,
            "expected_lo": lo, "expected_hi": hi, "one_study_lo": one_lo,
            "one_study_hi": one_hi, "replications": int(np.isfinite(values).sum())}


def paper_vs_simulated(improvement, mastered, n: int = PAPER_N,
                       alpha: float = 0.05) -> pd.DataFrame:
    """The table above from replicated studies: ``improvement`` and ``mastered`` (R, 4, n_max)
    in GROUPS order; each replication's first ``n`` per group form one study."""
    improvement = np.asarray(improvement, np.float64)[..., :n]
    mastered = np.asarray(mastered, np.float64)[..., :n]
    res = stats.anova_2x2_batch(improvement)
    rows = []
    for i, effect in enumerate(stats.EFFECTS):
        f, p, eta2, sign, d = PAPER_ANOVA[effect]
        diff = res["difference"][..., i]
        rows += [_row(effect, "F", f, res["F"][..., i]),
                 _row(effect, "p", p, res["p"][..., i]),
                 _row(effect, "eta2", eta2, res["eta2"][..., i]),
                 _row(effect, "difference", np.nan if sign == 0 else float(sign), diff),
                 _row(effect, "cohens_d", d, res["cohens_d"][..., i])]
        significant = res["p"][..., i] < alpha
        same_sign = significant & ((np.sign(diff) == sign) if sign else True)
        rows.append(_row(effect, f"P(p < {alpha}" + (", paper's sign)" if sign else ")"),
                         float(p < alpha), same_sign.astype(float), proportion=True))
    t = stats.mastered_test_batch(mastered)
    x, y = t["partition"], t["play_to_coach"]
    rows += [_row("mastered", "partition mean", PAPER_MASTERED["partition"][0], x.mean(-1)),
             _row("mastered", "play_to_coach mean", PAPER_MASTERED["play_to_coach"][0],
                  y.mean(-1)),
             _row("mastered", "difference", PAPER_MASTERED["play_to_coach"][0]
                  - PAPER_MASTERED["partition"][0], y.mean(-1) - x.mean(-1)),
             _row("mastered", "t test p", np.nan, t["p"]),
             _row("mastered", f"P(p < {alpha}, paper's sign)", 1.0,
                  ((t["p"] < alpha) & (t["t"] > 0)).astype(float), proportion=True)]
    return pd.DataFrame(rows, columns=COLUMNS)
