"""Calibrating the learner population: batched expected effects, the search, named populations."""

import jax
import numpy as np
import pytest

from mjxcoach.config import get_config
from mjxcoach.skills.library import synthetic_library
from mjxcoach.teach import calibration, learners, stats, study
from mjxcoach.teach.config import GROUPS

TINY = {"teach.protocol.practice": 2, "teach.protocol.trial": 8, "teach.protocol.training": 24,
        "teach.protocol.evaluation": 8, "teach.protocol.participants_per_group": 3,
        "teach.library.num_synthetic": 4}
REPLICATIONS = 3


@pytest.fixture(scope="module")
def setup():
    config = get_config("quick", TINY)
    library = synthetic_library(config.sim, 4, jax.random.PRNGKey(config.seed + 1),
                                config.teach.library.bank_fraction)
    estimate = calibration.make_estimate(config, library, chunk=2)  # one compile for all tests
    base = learners.population_from_config(config.teach.learner.strategy)
    return config, library, estimate, base


def test_array_population_draws_the_config_population():
    config = get_config("quick")
    key = jax.random.PRNGKey(3)
    from_config = learners.sample_params(key, config.teach.learner.strategy, 20)
    from_arrays = jax.jit(learners.sample_population, static_argnums=2)(
        key, learners.population_from_config(config.teach.learner.strategy), 20)
    for a, b in zip(from_config, from_arrays):
        np.testing.assert_allclose(a, b, rtol=1e-5)


def test_batched_estimate_equals_a_loop_of_studies_and_the_reference_anova(setup):
    config, library, estimate, base = setup
    key = jax.random.PRNGKey(5)
    # the config's own population next to another one: the batch must not mix them
    candidates = jax.tree.map(lambda *x: np.concatenate(x), calibration.grid(base),
                              calibration.grid(base, learning_rate=(0.1,)))
    expected = estimate(key, candidates, REPLICATIONS)

    simulate = jax.jit(study.make_study(config, library))
    n = config.teach.protocol.participants_per_group
    eta2, f, p, d, improvement = [], [], [], [], []
    for k in jax.random.split(key, REPLICATIONS):
        logs = simulate(k)
        y = np.asarray(study.outcomes(logs).improvement, np.float64)
        anova = stats.anova_2x2(y, np.asarray(logs.group)).set_index("effect")
        cell = y.reshape(len(GROUPS), n).mean(-1)
        contrast = np.array([cell[2:].mean() - cell[:2].mean(), cell[[1, 3]].mean()
                             - cell[[0, 2]].mean(), cell[[0, 3]].mean() - cell[[1, 2]].mean()])
        F = anova.loc[list(stats.EFFECTS), "F"].to_numpy()
        eta2.append(anova.loc[list(stats.EFFECTS), "eta2"].to_numpy())
        f.append(F)
        p.append(anova.loc[list(stats.EFFECTS), "p"].to_numpy())
        # balanced: d = 2 sqrt(F / N) (F may come out a rounding error below 0)
        d.append(np.sign(contrast) * 2 * np.sqrt(np.maximum(F, 0) / len(y)))
        improvement.append(cell)
    np.testing.assert_allclose(expected.eta2[0], np.mean(eta2, 0), atol=1e-5)
    np.testing.assert_allclose(expected.F[0], np.mean(f, 0), rtol=1e-4)
    np.testing.assert_allclose(expected.cohens_d[0], np.mean(d, 0), atol=1e-4)
    np.testing.assert_array_equal(expected.power[0], (np.array(p) < 0.05).mean(0))
    np.testing.assert_allclose(expected.improvement[0], np.mean(improvement, 0), atol=1e-6)
    assert not np.allclose(expected.improvement[1], expected.improvement[0])


def test_search_returns_the_argmin_of_its_loss(setup):
    _, _, estimate, base = setup
    key = jax.random.PRNGKey(6)
    candidates = calibration.grid(base, learning_rate=(0.1, 0.35, 0.7))  # 3: pads a chunk of 2
    result = calibration.search(estimate, key, candidates, REPLICATIONS, reference=base,
                                prior_weight=1e-3)
    brute = []
    for i in range(3):
        alone = jax.tree.map(lambda x, i=i: x[i:i + 1], candidates)
        e = estimate(key, alone, REPLICATIONS)
        lr = float(candidates.median.learning_rate[i])
        prior = (np.log(lr / (1 - lr)) - np.log(0.35 / 0.65)) ** 2  # only learning_rate moved
        helps = e.improvement[0, 2:].mean() > e.improvement[0, :2].mean()
        fit = ((e.eta2[0] - calibration.PAPER_ETA2) ** 2).sum() + 1e-3 * prior
        brute.append(fit if helps else np.inf)
    np.testing.assert_allclose(result.loss, brute, rtol=1e-6)
    assert result.best == int(np.argmin(brute))
    # logit(0.1) - logit(0.35) = -2.1972 + 0.6190 = -1.5782; squared 2.4908
    np.testing.assert_allclose(calibration.distance(candidates, base)[0], 2.4908, atol=1e-3)


def test_without_trust_or_imitation_instructions_stop_helping(setup):
    _, _, estimate, base = setup
    ignore = dict(trust=(1e-4,), imitation=(1e-4,), trust_gain=(1e-4,))
    follow = dict(trust=(0.97,), imitation=(0.9,), trust_gain=(0.1,))
    candidates = jax.tree.map(lambda *x: np.concatenate(x), calibration.grid(base, **ignore),
                              calibration.grid(base, **follow))
    e = estimate(jax.random.PRNGKey(7), candidates, REPLICATIONS)
    # the same people, serves and noise: only what they make of the red arrow differs
    np.testing.assert_allclose(e.improvement[0, :2], e.improvement[1, :2], atol=1e-6)
    # Signed: the unsigned eta^2 of 3 per group is not ordered robustly (ignored arrows leave a
    # decomposition contrast of about 0 whose eta^2 is often as large); over keys 0-11 the
    # followed arrow added 0.10-0.26 to the decomposition groups' improvement every time.
    assert e.improvement[1, 2:].mean() > e.improvement[0, 2:].mean() + 0.05
    assert e.cohens_d[1, 0] > e.cohens_d[0, 0]


def test_population_fitted_to_the_paper_is_a_named_alternative():
    config = get_config("quick", ["teach.learner.strategy=fitted_to_paper"])
    default = get_config("quick")
    fitted, base = config.teach.learner.strategy, default.teach.learner.strategy
    assert fitted.learning_rate == (0.35, 0.5) and fitted.generalisation == (0.14, 0.3)
    changed = [k for k in base if fitted[k] != base[k]]
    # the search is over both medians; where it lands on the default learning rate, only the
    # generalisation differs
    assert changed and set(changed) <= {"generalisation", "learning_rate"}
