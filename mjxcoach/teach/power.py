"""Power and sensitivity of the 2x2 teaching study: group sizes x learners x ZPDES settings.

One compiled call (:func:`make_sweep`) simulates the same replication keys for every learner
variant (``teach.power.learners``: a theory of ``learners.THEORIES``, optionally with a named
population, ``"strategy:fitted_to_paper"``) and every ZPDES setting (``teach.power.zpdes``,
besides the config's own); group sizes come from the same studies, the first ``n`` of every
group (participants are independent given their group), so sizes, learners and settings are
compared with common random numbers::

    sweep = run_sweep(config, library, replications=1000, per_group_max=20)
    table = power_table(sweep, per_group=(4, 7, 10, 20))      # power with Wilson intervals
    sizes = n_for_power(sweep, target=0.8)                     # group size for 80 % power
    conclusions = sensitivity(sweep, n=7)                      # which findings hold, per learner

Power is the fraction of replications whose test has p < alpha (the 2x2 ANOVA's three effects
on the improvement, and Table I's t test of skills mastered, Play-to-Coach vs Partition), with
its Wilson 95 % interval. The group size for 80 % power is read off the simulated sizes
(interpolated linearly between the two that bracket the target) and, where the simulated sizes
do not reach it, extrapolated with the noncentral F (noncentral t for Table I) from the
expected effect and error variance at the largest simulated size: that extrapolation assumes
normal errors of constant variance, which the simulated improvement only approximates. Skills
mastered are counts with a ceiling (every skill or bin): where one group masters them all, a
small group often has no variance and the t test then rejects whenever the other group's
counts differ at all, so its power need not grow with the group size.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pandas as pd
from scipy import stats as sps

from mjxcoach import sharding as sharding_lib
from mjxcoach.config import ConfigError, set_value
from mjxcoach.io.figures import plt, save_figure
from mjxcoach.teach import compare, learners, stats, study
from mjxcoach.teach import zpdes as zpdes_lib
from mjxcoach.teach.config import GROUPS

if TYPE_CHECKING:  # for annotations only
    from mjxcoach.skills.library import SkillLibrary

MEASURES = (*stats.EFFECTS, "mastered")  # the three ANOVA effects and Table I's t test


class Sweep(NamedTuple):
    """Replicated outcomes per learner variant and ZPDES setting."""

    learners: tuple[str, ...]  # (M,) variant names
    zpdes: tuple[str, ...]  # (Z,) setting labels, the config's first
    improvement: np.ndarray  # (M, Z, R, 4, n_max) in GROUPS order
    mastered: np.ndarray  # (M, Z, R, 4, n_max)
    alpha: float
    logs: study.StudyLogs | None = None  # replication 0 of the first learner and setting
    # learner variant -> mean success over every played round with its learning switched off
    # (run_sweep's no_learning_key; the config's ZPDES setting), None without it
    no_learning: dict[str, float] | None = None


def learner_config(config, name: str):
    """A copy of ``config`` whose ``teach.learner`` is the variant ``name`` (``"motor"``,
    ``"strategy:fitted_to_paper"``; checked by ``teach.config.validate``)."""
    model, _, population = name.partition(":")
    c = config.copy_and_resolve_references()
    set_value(c, "teach.learner.model", model)
    if population:
        set_value(c, f"teach.learner.{model}", population)
    return c


def zpdes_settings(teach) -> tuple[list[tuple], list[str]]:
    """The config's ZPDES setting (``teach.zpdes``) first, then ``teach.power.zpdes``; with their
    labels. ``teach`` is the teach section."""
    z = teach.zpdes
    settings = [(int(z.zone_size), int(z.window), int(z.tau), float(z.temperature))]
    for s in teach.power.zpdes:
        settings.append((int(s[0]), int(s[1]), int(s[2]), float(s[3])))
    labels = [f"Z{a} d{b} tau{c} T{d:g}" for a, b, c, d in settings]
    return settings, labels


def learner_names(teach) -> tuple[str, ...]:
    """The study's own learner (``teach.learner.model``) first, then ``teach.power.learners``;
    ``teach`` is the teach section."""
    own = teach.learner.model
    return (own, *(v for v in teach.power.learners if v != own))


def make_sweep(config, library, per_group_max: int, round_fn=None):
    """``(sweep, learner names, ZPDES labels)``: ``sweep(keys, learning_off) -> (improvement,
    mastered)`` (M, Z, R, 4, n) ``, logs`` (the StudyLogs of ``keys[0]`` for the first learner
    and setting) ``, (wins, played)`` (M, Z, R: successes and rounds played per study), one
    jitted function for every learner variant and ZPDES setting of ``config``.
    ``learning_off`` (a bool array): the learners' learning switched off
    (``difficulty.NO_LEARNING``, ``study.make_study``), in the same compiled program."""
    from mjxcoach.teach import difficulty  # noqa: PLC0415 - difficulty imports study

    names = learner_names(config.teach)
    settings, labels = zpdes_settings(config.teach)
    maxima = {k: max(s[i] for s in settings)
              for i, k in enumerate(("max_zone_size", "max_window", "max_tau"))}
    params = zpdes_lib.zpdes_params(*(jnp.asarray(col) for col in zip(*settings)))
    try:
        zpdes_lib.check_params(params, *maxima.values())
    except ValueError as e:
        raise ConfigError(f"teach.power.zpdes={tuple(config.teach.power.zpdes)!r} is invalid: "
                          f"{e}") from None
    protocol = study.protocol_from_config(config.teach, per_group_max)
    sims = []
    for name in names:
        c = learner_config(config, name)
        learner = learners.make_learner(c, protocol.num_rounds)
        sims.append(study.make_study(
            c, library, protocol, round_fn, learner=learner,
            learning_fields=difficulty.NO_LEARNING[c.teach.learner.model], **maxima))
    n = per_group_max

    def outcomes(simulate, key, setting, learning_off):
        logs = simulate(key, setting, learning_off=learning_off)
        out = study.outcomes(logs)
        played = logs.played.astype(jnp.float32)
        return (out.improvement.reshape(len(GROUPS), n),
                out.mastered.reshape(len(GROUPS), n).astype(jnp.float32), logs,
                (jnp.sum(logs.outcome * played), jnp.sum(played)))

    def sweep(keys, learning_off):
        per_learner = [jax.vmap(jax.vmap(lambda k, z, s=s: outcomes(s, k, z, learning_off),
                                         (0, None)), (None, 0))(keys, params) for s in sims]
        improvement, mastered = (jnp.stack([r[i] for r in per_learner]) for i in (0, 1))
        wins, played = (jnp.stack([r[3][i] for r in per_learner]) for i in (0, 1))
        return (improvement, mastered, jax.tree.map(lambda x: x[0, 0], per_learner[0][2]),
                (wins, played))

    return jax.jit(sweep), names, tuple(labels)


def run_sweep(config: ml_collections.ConfigDict, library: SkillLibrary,
              replications: int | None = None,
              per_group_max: int | None = None, round_fn: study.RoundFn | None = None,
              chunk: int | None = None,
              progress: bool = True, devices: int | None = None,
              no_learning_key: jax.Array | None = None) -> Sweep:
    """:class:`Sweep` over ``replications`` (default ``teach.power.replications``) studies of
    ``per_group_max`` per group (default the largest of ``teach.power.per_group`` and the
    protocol's), ``chunk`` replications per call (default ``teach.power.chunk``; 0 = one
    call). Replication r has the key ``split(PRNGKey(seed), R)[r]`` whatever the chunk. With
    several devices each call's replications are sharded over a 1-D mesh (``devices``: how
    many, default all; the chunk is rounded up to a multiple of them).

    ``no_learning_key``: one more call of the same compiled program, one chunk of studies
    keyed ``split(no_learning_key, chunk)`` with every learner's learning switched off, gives
    ``Sweep.no_learning`` (nothing compiled for it)."""
    p = config.teach.power
    replications = int(p.replications if replications is None else replications)
    n = per_group_max or max(config.teach.protocol.participants_per_group, *p.per_group)
    chunk = int(p.chunk if chunk is None else chunk)
    sweep, names, labels = make_sweep(config, library, n, round_fn)
    keys = jax.random.split(jax.random.PRNGKey(config.seed), replications)
    learning = jnp.asarray(False)
    parts = sharding_lib.map_chunks(lambda k: sweep(k, learning), keys, chunk, devices,
                                    progress, "power sweep")
    improvement, mastered = (np.concatenate([part[i] for part in parts], 2)[:, :, :replications]
                             for i in (0, 1))
    first = parts[0][2]
    no_learning = None
    if no_learning_key is not None:
        size = sharding_lib.chunk_size(replications, chunk, devices)  # the compiled shape
        (part,) = sharding_lib.map_chunks(lambda k: sweep(k, ~learning),
                                          jax.random.split(no_learning_key, size), size,
                                          devices, False)
        wins, played = part[3]
        no_learning = {name: float(wins[m, 0].sum() / max(played[m, 0].sum(), 1.0))
                       for m, name in enumerate(names)}
    return Sweep(names, labels, improvement, mastered, float(p.alpha), first, no_learning)


def wilson(successes, total) -> tuple[float, float]:
    ci = sps.binomtest(int(successes), int(total)).proportion_ci(0.95, method="wilson")
    return float(ci.low), float(ci.high)


def _tests(improvement, mastered, n: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """measure -> (p, signed difference) per replication, the first ``n`` of every group."""
    res = stats.anova_2x2_batch(improvement[..., :n])
    out = {e: (res["p"][..., i], res["difference"][..., i]) for i, e in enumerate(stats.EFFECTS)}
    t = stats.mastered_test_batch(mastered[..., :n])
    # equal counts in both groups (no variance) are no evidence of a difference
    out["mastered"] = (np.where(np.isfinite(t["p"]), t["p"], 1.0), t["difference"])
    return out


def _paper_sign(measure: str) -> int:
    if measure == "mastered":
        return 1
    return compare.PAPER_ANOVA[measure][3]


def power_table(sweep: Sweep, per_group: Sequence[int] | None = None) -> pd.DataFrame:
    """Rows ``learner, zpdes, measure, per_group, power, power_lo, power_hi, power_paper_sign,
    mean_difference, replications``: ``power`` = P(p < alpha) with its Wilson 95 % interval,
    ``power_paper_sign`` = P(p < alpha and the paper's sign) where the paper reports a sign."""
    n_max = sweep.improvement.shape[-1]
    per_group = (n_max,) if per_group is None else tuple(per_group)
    replications = sweep.improvement.shape[2]
    rows = []
    for m, name in enumerate(sweep.learners):
        for z, label in enumerate(sweep.zpdes):
            for n in per_group:
                if not 2 <= n <= n_max:
                    raise ValueError(f"per_group={n} is invalid: must be in [2, {n_max}]")
                for measure, (p, diff) in _tests(sweep.improvement[m, z],
                                                 sweep.mastered[m, z], n).items():
                    significant = p < sweep.alpha
                    sign = _paper_sign(measure)
                    k = int(significant.sum())
                    lo, hi = wilson(k, replications)
                    rows.append({
                        "learner": name, "zpdes": label, "measure": measure, "per_group": n,
                        "power": k / replications, "power_lo": lo, "power_hi": hi,
                        "power_paper_sign": float((significant & (np.sign(diff) == sign)).mean())
                        if sign else np.nan,
                        "mean_difference": float(np.mean(diff)), "replications": replications})
    return pd.DataFrame(rows)


def noncentral_power(measure: str, n, difference: float, variance: float,
                     alpha: float = 0.05) -> np.ndarray:
    """Power of the balanced 2x2 test of ``measure`` with ``n`` per group, for a true signed
    ``difference`` (as ``stats.anova_2x2_batch`` defines it) and error ``variance``: noncentral
    F(1, 4(n-1)) with lambda = n d^2 / var for a main effect, n d^2 / (4 var) for the
    interaction; Table I's two-sample t test of skills mastered: noncentral t(2(n-1)) with
    delta = d sqrt(n / (2 var)) (two-sided)."""
    n = np.asarray(n, np.float64)
    if measure == "mastered":
        df = 2 * (n - 1)
        delta = difference * np.sqrt(n / (2 * variance))
        crit = sps.t.isf(alpha / 2, df)
        return sps.nct.sf(crit, df, delta) + sps.nct.cdf(-crit, df, delta)
    df2 = 4 * (n - 1)
    scale = 0.25 if measure == "decomposition:bandit" else 1.0
    lam = n * difference**2 * scale / variance
    return sps.ncf.sf(sps.f.isf(alpha, 1, df2), 1, df2, lam)


def n_for_power(sweep: Sweep, target: float = 0.8, per_group: Sequence[int] | None = None,
                max_n: int = 1000) -> pd.DataFrame:
    """Rows ``learner, zpdes, measure, n_simulated, n_noncentral, difference, sd``: the group
    size for ``target`` power read off the simulated sizes ``per_group`` (default every size
    from 2 to n_max; linear interpolation, NaN when none reaches it) and from the noncentral
    distribution with the expected difference and variance at n_max (NaN beyond ``max_n`` or
    for no effect)."""
    n_max = sweep.improvement.shape[-1]
    sizes = tuple(range(2, n_max + 1)) if per_group is None else tuple(per_group)
    table = power_table(sweep, sizes)
    rows = []
    for (name, label, measure), part in table.groupby(["learner", "zpdes", "measure"],
                                                      sort=False):
        n, power = part["per_group"].to_numpy(float), part["power"].to_numpy()
        n_sim = np.nan
        above = np.flatnonzero(power >= target)
        if len(above):
            i = above[0]
            n_sim = n[0] if i == 0 else n[i - 1] + (target - power[i - 1]) * (
                n[i] - n[i - 1]) / (power[i] - power[i - 1])
        m, z = sweep.learners.index(name), sweep.zpdes.index(label)
        difference, variance = _effect_size(sweep.improvement[m, z], sweep.mastered[m, z],
                                            measure)
        n_nc = np.nan
        if variance > 0 and difference != 0:
            grid = np.arange(2, max_n + 1)
            ok = np.flatnonzero(noncentral_power(measure, grid, difference, variance,
                                                 sweep.alpha) >= target)
            n_nc = float(grid[ok[0]]) if len(ok) else np.nan
        rows.append({"learner": name, "zpdes": label, "measure": measure,
                     "n_simulated": n_sim, "n_noncentral": n_nc, "difference": difference,
                     "sd": float(np.sqrt(variance))})
    return pd.DataFrame(rows)


def _effect_size(improvement, mastered, measure: str) -> tuple[float, float]:
    """(expected signed difference, expected within-group variance) over the replications."""
    if measure == "mastered":
        t = stats.mastered_test_batch(mastered)
        x, y = t["partition"], t["play_to_coach"]
        return (float(t["difference"].mean()),
                float(0.5 * (x.var(-1, ddof=1) + y.var(-1, ddof=1)).mean()))
    res = stats.anova_2x2_batch(improvement)
    i = stats.EFFECTS.index(measure)
    variance = improvement.var(-1, ddof=1).mean()
    return float(np.mean(res["difference"][..., i])), float(variance)


CONCLUSIONS = {  # measure -> the paper's finding, as a sentence
    "decomposition": "skill decomposition improves the success rate more (significant)",
    "bandit": "the bandit (MAB) has no significant effect",
    "decomposition:bandit": "no significant interaction (p = 0.080)",
    "mastered": "Play-to-Coach masters more skills than Partition (significant)",
}


def sensitivity(sweep: Sweep, n: int = compare.PAPER_N) -> pd.DataFrame:
    """Which of the paper's conclusions hold under which learner (and ZPDES setting).

    Rows ``conclusion, learner, zpdes, difference, difference_lo, difference_hi, direction,
    reproduced, reproduced_lo, reproduced_hi, verdict``: the expected signed difference with
    its 95 % interval over the replications ("helps" / "hurts" where the interval excludes 0,
    else "unresolved"); ``reproduced`` = how often one study of ``n`` per group gives the
    paper's result (significant with its sign, or not significant), with its Wilson interval;
    ``verdict`` in words, by its power: for an effect the paper found, whether the expected
    direction is the paper's ("same sign", "opposite sign", "no resolved sign") and how often
    one study finds it significant with the paper's sign ("same sign; significant in 11 % of
    studies"); for one it did not find, how often one study agrees ("not significant in 94 %
    of studies").
    """
    replications = sweep.improvement.shape[2]
    rows = []
    for measure in MEASURES:
        sign = _paper_sign(measure)
        found = measure in ("decomposition", "mastered")
        for m, name in enumerate(sweep.learners):
            for z, label in enumerate(sweep.zpdes):
                p, diff = _tests(sweep.improvement[m, z], sweep.mastered[m, z], n)[measure]
                mean = float(diff.mean())
                half = 1.96 * float(diff.std(ddof=1)) / np.sqrt(replications)
                lo, hi = mean - half, mean + half
                direction = "helps" if lo > 0 else "hurts" if hi < 0 else "unresolved"
                if found:
                    same = (p < sweep.alpha) & (np.sign(diff) == sign)
                else:
                    same = p >= sweep.alpha
                k = int(same.sum())
                r_lo, r_hi = wilson(k, replications)
                if found:
                    expected = "helps" if sign > 0 else "hurts"
                    signed = ("same sign" if direction == expected else "no resolved sign"
                              if direction == "unresolved" else "opposite sign")
                    verdict = f"{signed}; significant in {k / replications:.0%} of studies"
                else:
                    verdict = f"not significant in {k / replications:.0%} of studies"
                rows.append({"conclusion": CONCLUSIONS[measure], "learner": name,
                             "zpdes": label, "difference": mean, "difference_lo": lo,
                             "difference_hi": hi, "direction": direction,
                             "reproduced": k / replications, "reproduced_lo": r_lo,
                             "reproduced_hi": r_hi, "verdict": verdict})
    return pd.DataFrame(rows)


def figure(table: pd.DataFrame, path, target: float = 0.8):
    """:func:`plot` saved to ``path``."""
    return save_figure(plot(table, target), path)


def plot(table: pd.DataFrame, target: float = 0.8):
    """Power vs group size per measure (one panel each), a line per learner (first ZPDES
    setting) with its Wilson band; the ``target`` line dotted. -> the figure."""
    first = table["zpdes"].iloc[0]
    table = table[table["zpdes"] == first]
    fig, axes = plt.subplots(1, len(MEASURES), figsize=(3.2 * len(MEASURES), 3.2),
                             sharey=True, squeeze=False)
    for ax, measure in zip(axes[0], MEASURES):
        for name, rows in table[table["measure"] == measure].groupby("learner", sort=False):
            line, = ax.plot(rows["per_group"], rows["power"], marker="o", ms=3, label=name)
            ax.fill_between(rows["per_group"], rows["power_lo"], rows["power_hi"],
                            color=line.get_color(), alpha=0.2, lw=0)
        ax.axhline(target, color="k", lw=0.5, ls=":")
        ax.set_title(measure if measure != "mastered" else "skills mastered (Table I)",
                     fontsize=9)
        ax.set_xlabel("participants per group")
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("power (p < alpha), Wilson 95 %")
    axes[0][-1].legend(fontsize=7)
    return fig
