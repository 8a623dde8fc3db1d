"""Fit the strategy learner's population to the paper's measured effects (a named, labelled
alternative: what is fitted to the paper's numbers cannot then be checked against them).

The paper (section VII-A; 28 people, 4 groups of 7) reports a 2x2 ANOVA on the success-rate
improvement: skill decomposition F(1,24) = 4.858, p = 0.037, eta^2 = 0.146 (Tukey, yes vs no:
Cohen's d = 0.833); bandit (MAB) F = 1.151, p = 0.294, eta^2 = 0.035; interaction F = 3.338,
p = 0.080, eta^2 = 0.100. Those are one study's draws; here a candidate population's *expected*
results are estimated over R replications of the whole simulated study::

    estimate = make_estimate(config, library)                  # compiles lazily, once per shape
    base = learners.population_from_config(config.teach.learner.strategy)
    candidates = grid(base, learning_rate=(0.2, 0.3, 0.4),
                      generalisation=(0.15, 0.2, 0.25))           # Population, leaves (9,)
    expected = estimate(key, candidates, replications=50)    # Expected, leaves (9, ...)
    result = search(estimate, key, candidates, 50, reference=base, prior_weight=1e-3)
    result.best, result.loss, medians_of(candidates, result.best, ("learning_rate",))

One call vmaps the study over replications inside a vmap over candidate populations (the
population medians are traced arrays, ``learners.Population``), in chunks of candidates. Every
candidate sees the same R replication keys, so the same people (the same standard-normal draws,
see ``learners.sample_population``), serves and noise: candidates are compared with common
random numbers.

Per effect (``stats.EFFECTS``: decomposition, bandit, decomposition:bandit) and candidate:
mean eta^2 = SS_effect / SS_total (the paper's), mean F, power (fraction of replications with
p < alpha) and mean Cohen's d = (mean of one half of the cells - mean of the other half) /
sqrt(MSE), with MSE the ANOVA's within-cell mean square and the halves decomposition yes/no,
bandit yes/no, and (random, play_to_coach) / (partition, random_skill) for the interaction (the
interaction contrast). With that sd, d = 2 sqrt(F / N) in a balanced study, which reproduces the
paper's d = 0.833 from its F = 4.858 (so the paper's other effects have |d| = 0.405 and 0.691).

:func:`loss` (documented there) is the squared error of the mean eta^2 against the paper's,
infinite where the decomposition groups do not improve more on average, optionally plus a
weighted :func:`distance` from a reference population to break ties. The ``fitted_to_paper``
strategy population of ``teach.config.NAMED`` is ``search`` over
``grid(base, learning_rate=(0.2, 0.25, ..., 0.55), generalisation=(0.12, 0.14, 0.16, 0.18,
0.2, 0.22, 0.25, 0.28))`` with ``PRNGKey(3)``, 150 replications, ``reference=base``,
``prior_weight=1e-3``, on the quick config's synthetic library
(``skills.library.find_library`` without a skills.json). ``python scripts/fit_to_paper.py --out
FILE`` reruns that search and the check on fresh replications (default population vs the best,
synthetic and shipped library) and writes them as JSON (the last run:
``scripts/fit_to_paper.json``).
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.teach import learners, stats, study
from mjxcoach.teach.config import GROUPS, STRATEGY_FIELDS

# Section VII-A, in stats.EFFECTS order (decomposition, bandit, decomposition:bandit); F(1, 24).
PAPER_ETA2 = np.array([0.146, 0.035, 0.100])
PAPER_F = np.array([4.858, 1.151, 3.338])
PAPER_PARTICIPANTS = 28

# Which cells (GROUPS order: random, partition, random_skill, play_to_coach) form the "+" half
# of each effect's contrast; the other two form the "-" half.
_PLUS = np.array([[0, 0, 1, 1], [0, 1, 0, 1], [1, 0, 0, 1]], bool)


class Expected(NamedTuple):
    """Expected results of a study per candidate population (leading axis C)."""

    eta2: np.ndarray  # (C, 3) mean eta^2 per effect (stats.EFFECTS order)
    eta2_sem: np.ndarray  # (C, 3) its standard error over the replications
    F: np.ndarray  # (C, 3) mean F
    power: np.ndarray  # (C, 3) fraction of replications with p < alpha
    cohens_d: np.ndarray  # (C, 3) mean signed d (contrast / within-cell sd)
    improvement: np.ndarray  # (C, 4) mean improvement per group (GROUPS order)
    trial_rate: np.ndarray  # (C, 4) mean trial success rate per group (before any teaching)
    mastered: np.ndarray  # (C, 4) mean number of arms mastered per group (Table I)


class SearchResult(NamedTuple):
    candidates: learners.Population  # leaves (C,)
    expected: Expected
    loss: np.ndarray  # (C,)
    best: int  # argmin of loss


def effects(improvement, alpha: float = 0.05, trial_rate=None, mastered=None) -> Expected:
    """:class:`Expected` from replicated balanced studies: ``improvement`` (C, R, 4, n), and
    optionally ``trial_rate`` and ``mastered`` of the same shape (NaN where not given)."""
    y = np.asarray(improvement, np.float64)
    res = stats.anova_2x2_batch(y)  # leaves (C, R, 3)
    cell = y.mean(-1)  # (C, R, 4)
    mse = y.var(-1, ddof=1).mean(-1)  # (C, R) within-cell mean square, df = 4 (n - 1)
    contrast = np.stack([cell[..., p].mean(-1) - cell[..., ~p].mean(-1) for p in _PLUS], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = contrast / np.sqrt(mse)[..., None]
    replications = y.shape[1]
    sem = (np.nanstd(res["eta2"], 1, ddof=1) / np.sqrt(replications) if replications > 1
           else np.full(res["eta2"].shape[:1] + res["eta2"].shape[2:], np.nan))

    def per_group(x):
        return np.full(y.shape[:1] + y.shape[2:3], np.nan) if x is None else np.asarray(
            x, np.float64).mean((1, 3))

    return Expected(np.nanmean(res["eta2"], 1), sem, np.nanmean(res["F"], 1),
                    (res["p"] < alpha).mean(1), np.nanmean(d, 1), y.mean((1, 3)),
                    per_group(trial_rate), per_group(mastered))


def distance(candidates: learners.Population, reference: learners.Population) -> np.ndarray:
    """(C,) squared distance of the candidates' medians from ``reference``'s (scalar leaves), on
    the scale each field is drawn on: log for positive fields, logit for fractions, raw for
    ``bias`` (so doubling a median costs the same whatever its size)."""
    scale = {"positive": np.log, "unit": lambda p: np.log(p / (1 - p)), "normal": lambda x: x}
    total = 0.0
    for name, kind in STRATEGY_FIELDS.items():
        f = scale[kind]
        c = np.asarray(getattr(candidates.median, name), np.float64)
        r = np.asarray(getattr(reference.median, name), np.float64)
        total = total + (f(c) - f(r)) ** 2
    return np.asarray(total)


def loss(expected: Expected, target_eta2=PAPER_ETA2, prior=None,
         prior_weight: float = 0.0) -> tuple[np.ndarray, dict]:
    """Distance of each candidate's expected effects from the paper's: ``(loss (C,), metrics)``.

    loss = sum over the 3 effects of (mean eta^2 - paper eta^2)^2 [+ prior_weight * prior],
    and +inf where the mean decomposition contrast (mean improvement of random_skill and
    play_to_coach minus that of random and partition) is not positive: the paper's direction is
    required, as the unsigned eta^2 alone would also match a population that instructions hurt.
    The bandit's and the interaction's directions are not constrained (the paper does not give
    them). ``prior`` (C,), e.g. :func:`distance` from the hand-set population, breaks ties: the
    eta^2 targets pin down one combination of the medians, not each (a ridge of candidates
    match equally well; see ``teach.config.NAMED``).
    """
    target = np.asarray(target_eta2, np.float64)
    squared = (expected.eta2 - target) ** 2
    contrast = expected.improvement[:, 2:].mean(-1) - expected.improvement[:, :2].mean(-1)
    decomposition_helps = contrast > 0
    fit = squared.sum(-1)
    if prior is not None:
        fit = fit + prior_weight * np.asarray(prior, np.float64)
    value = np.where(decomposition_helps, fit, np.inf)
    return value, {"squared_error": squared, "decomposition_helps": decomposition_helps}


def make_estimate(config, library, per_group: int | None = None, round_fn=None,
                  chunk: int = 8):
    """``estimate(key, candidates, replications) -> Expected`` for ``config`` and ``library``.

    ``candidates``: a :class:`~mjxcoach.teach.learners.Population` with leaves (C,). The study
    is ``config``'s protocol with ``per_group`` participants per group (default the config's),
    analytic rounds unless ``round_fn``. Candidates are simulated ``chunk`` at a time (the last
    chunk padded), each chunk one compiled call of ``chunk x replications`` studies.
    """
    protocol = study.protocol_from_config(config.teach, per_group)
    n = protocol.participants_per_group
    alpha = float(config.teach.power.alpha)

    strategy = learners.make_learner(config, protocol.num_rounds, "strategy")
    simulate = study.make_study(config, library, protocol, round_fn, learner=strategy)

    def one_study(key, population):
        out = study.outcomes(simulate(key, learner_population=population))
        return tuple(x.reshape(len(GROUPS), n).astype(jnp.float32)
                     for x in (out.improvement, out.trial_rate, out.mastered))

    batched = jax.jit(jax.vmap(jax.vmap(one_study, (0, None)), (None, 0)))

    def estimate(key, candidates: learners.Population, replications: int) -> Expected:
        keys = jax.random.split(key, replications)
        size = jax.tree.leaves(candidates)[0].shape[0]
        parts = []
        for start in range(0, size, chunk):
            index = np.minimum(np.arange(start, start + chunk), size - 1)  # pad: repeat last
            part = jax.tree.map(lambda x, i=index: x[i], candidates)
            parts.append(jax.device_get(batched(keys, part)))
        improvement, trial_rate, mastered = (np.concatenate(x)[:size] for x in zip(*parts))
        return effects(improvement, alpha, trial_rate, mastered)

    return estimate


def candidates_from(base: learners.Population, size: int,
                    medians: dict) -> learners.Population:
    """``size`` candidate populations: ``base`` with the given medians (each a scalar or a
    ``(size,)`` array), every other leaf broadcast to ``(size,)``."""
    unknown = set(medians) - set(STRATEGY_FIELDS)
    if unknown:
        raise ValueError(f"unknown learner field(s) {sorted(unknown)}: expected some of "
                         f"{', '.join(STRATEGY_FIELDS)}")
    median = base.median._replace(**{k: jnp.asarray(v, jnp.float32) for k, v in medians.items()})
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (size,)),
                        learners.Population(median, base.spread))


def grid(base: learners.Population, **values) -> learners.Population:
    """Every combination of the given medians (``trust=(0.6, 0.9), ...``), the rest from
    ``base`` (scalar leaves): a Population with leaves (C,), C = the product of the lengths,
    the last field varying fastest."""
    names = list(values)
    combos = np.array(list(itertools.product(*(values[k] for k in names))), np.float32)
    return candidates_from(base, len(combos), {k: combos[:, i] for i, k in enumerate(names)})


def search(estimate, key, candidates: learners.Population, replications: int,
           target_eta2=PAPER_ETA2, reference: learners.Population | None = None,
           prior_weight: float = 0.0) -> SearchResult:
    """The candidate whose expected effects are closest to the paper's (:func:`loss`; with a
    ``reference`` population, ``prior_weight`` times the :func:`distance` from it is added)."""
    expected = estimate(key, candidates, replications)
    prior = None if reference is None else distance(candidates, reference)
    value, _ = loss(expected, target_eta2, prior, prior_weight)
    return SearchResult(candidates, expected, value, int(np.argmin(value)))


def medians_of(candidates: learners.Population, index: int, names) -> dict[str, float]:
    """Candidate ``index``'s medians of the fields ``names`` as Python floats."""
    return {k: float(getattr(candidates.median, k)[index]) for k in names}


# The search behind teach.config.NAMED["learner.strategy"]["fitted_to_paper"] (module docstring).
PAPER_GRID = {"learning_rate": (0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55),
              "generalisation": (0.12, 0.14, 0.16, 0.18, 0.2, 0.22, 0.25, 0.28)}
