"""Power and sensitivity of the study: intervals, the noncentral extrapolation, the sweep."""

import jax
import numpy as np
import pytest
from statsmodels.stats.proportion import proportion_confint

from mjxcoach.config import get_config
from mjxcoach.skills.library import synthetic_library
from mjxcoach.teach import difficulty, learners, power, study
from mjxcoach.teach import zpdes as zpdes_lib

CELLS = {  # GROUPS order: random, partition, random_skill, play_to_coach
    "decomposition": np.array([0.0, 0.0, 0.5, 0.5]),  # signed difference 0.5
    "decomposition:bandit": np.array([0.4, 0.0, 0.0, 0.4]),  # (0.4 - 0) - (0 - 0.4) = 0.8
}


def _sweep(cells, mastered_shift=0.0, replications=3000, n=8, seed=0):
    rng = np.random.default_rng(seed)
    improvement = cells[:, None] + rng.standard_normal((replications, 4, n))
    mastered = rng.poisson(5.0, (replications, 4, n)).astype(float)
    mastered[:, 3] += mastered_shift
    return power.Sweep(("model",), ("setting",), improvement[None, None],
                       mastered[None, None], 0.05)


@pytest.mark.parametrize("measure", list(CELLS))
def test_simulated_power_matches_the_noncentral_f_on_normal_data(measure):
    sweep = _sweep(CELLS[measure])
    table = power.power_table(sweep, (4, 8)).query("measure == @measure")
    difference = 0.5 if measure == "decomposition" else 0.8
    for n, simulated in zip(table["per_group"], table["power"]):
        exact = float(power.noncentral_power(measure, n, difference, 1.0))
        assert simulated == pytest.approx(exact, abs=4 * np.sqrt(exact * (1 - exact) / 3000))
    # the Wilson interval is statsmodels'
    row = table.iloc[-1]
    lo, hi = proportion_confint(round(row["power"] * 3000), 3000, method="wilson")
    assert (row["power_lo"], row["power_hi"]) == pytest.approx((lo, hi), abs=1e-9)


def test_table_one_power_and_the_group_size_for_80_percent():
    sweep = _sweep(np.zeros(4), mastered_shift=1.5)
    sizes = power.n_for_power(sweep).set_index("measure")
    # Poisson(5) counts: difference 1.5, variance 5 (noncentral t two-sided)
    grid = np.arange(2, 200)
    exact = grid[np.argmax(power.noncentral_power("mastered", grid, 1.5, 5.0) >= 0.8)]
    assert abs(sizes.loc["mastered", "n_noncentral"] - exact) <= 2
    table = power.power_table(sweep, range(2, 9)).query("measure == 'mastered'")
    reached = table[table["power"] >= 0.8]["per_group"]
    n_sim = sizes.loc["mastered", "n_simulated"]
    if len(reached):
        assert reached.min() - 1 <= n_sim <= reached.min()
    else:
        assert np.isnan(n_sim)
    # no effect: no size reaches 80 % (the null's power is alpha)
    assert np.isnan(sizes.loc["bandit", "n_simulated"])
    assert sizes.loc["bandit", "n_noncentral"] > 100 or np.isnan(sizes.loc["bandit",
                                                                           "n_noncentral"])


def test_sensitivity_says_which_conclusions_hold():
    helps = _sweep(np.array([0.0, 0.0, 0.6, 0.6]), mastered_shift=3.0, replications=400)
    hurts = _sweep(np.array([0.6, 0.6, 0.0, 0.0]), mastered_shift=-3.0, replications=400)
    both = power.Sweep(("helps", "hurts"), ("setting",),
                       np.concatenate([helps.improvement, hurts.improvement]),
                       np.concatenate([helps.mastered, hurts.mastered]), 0.05)
    table = power.sensitivity(both, n=7).set_index(["conclusion", "learner"])
    decomposition, bandit, _, mastered = power.CONCLUSIONS.values()
    # the verdict in words, by its power: the share of studies of 7 per group it counts
    for _, row in table.iterrows():
        share = f"{row['reproduced']:.0%} of studies"
        assert row["verdict"].endswith(share), (row["verdict"], share)
    assert table.loc[(decomposition, "helps"), "verdict"].startswith("same sign; significant in")
    assert table.loc[(decomposition, "hurts"), "verdict"].startswith("opposite sign;")
    assert table.loc[(decomposition, "hurts"), "reproduced"] == 0  # never the paper's sign
    assert table.loc[(mastered, "helps"), "verdict"].startswith("same sign;")
    assert table.loc[(mastered, "hurts"), "direction"] == "hurts"
    # no bandit effect: p >= alpha in about 95 % of studies
    assert table.loc[(bandit, "helps"), "verdict"].startswith("not significant in")
    assert table.loc[(bandit, "helps"), "reproduced"] > 0.9
    lo, hi = table.loc[(decomposition, "helps"), ["difference_lo", "difference_hi"]]
    assert lo < 0.6 < hi


def test_one_sweep_equals_each_learner_and_setting_simulated_alone():
    config = get_config("quick", {
        "teach.protocol.practice": 1, "teach.protocol.trial": 4, "teach.protocol.training": 8,
        "teach.protocol.evaluation": 4, "teach.protocol.participants_per_group": 2,
        "teach.power.replications": 3, "teach.power.per_group": (2,),
        "teach.power.zpdes": ((3, 2, 2, 0.5),), "teach.learner.model": "motor",
        "teach.power.learners": ("motor",)})  # several learners: tests/test_teach_study.py
    library = synthetic_library(config.sim, 3, jax.random.PRNGKey(1), 0.4)
    sweep = power.run_sweep(config, library, progress=False,
                            no_learning_key=jax.random.PRNGKey(5))
    assert sweep.learners == ("motor",) and len(sweep.zpdes) == 2
    assert sweep.improvement.shape == (1, 2, 3, 4, 2)
    # the swept ZPDES setting, replication keys as run_sweep makes them
    keys = jax.random.split(jax.random.PRNGKey(config.seed), 3)
    protocol = study.protocol_from_config(config.teach, 2)
    alone = study.make_study(config, library, protocol, max_zone_size=5, max_window=4,
                             max_tau=3, learner=learners.make_learner(config, 17, "motor"))
    setting = zpdes_lib.zpdes_params(3, 2, 2, 0.5)
    logs = jax.jit(jax.vmap(alone, (0, None)))(keys, setting)
    want = np.asarray(study.outcomes(logs).improvement).reshape(3, 4, 2)
    np.testing.assert_allclose(sweep.improvement[0, 1], want, atol=1e-6)
    # the logs kept are replication 0 of the study's own learner at the config's setting
    first = np.asarray(study.outcomes(sweep.logs).improvement).reshape(4, 2)
    np.testing.assert_allclose(first, sweep.improvement[0, 0, 0], atol=1e-6)
    # the no-learning success: one chunk (here all 3) of studies at the config's setting, the
    # same people with the motor learner's learning fields switched off, every played round
    frozen = study.make_study(config, library, protocol, max_zone_size=5, max_window=4,
                              max_tau=3, learner=learners.make_learner(config, 17, "motor"),
                              learning_fields=difficulty.NO_LEARNING["motor"])
    config_setting = zpdes_lib.zpdes_params(*(config.teach.zpdes[k] for k in (
        "zone_size", "window", "tau", "temperature")))
    logs = jax.jit(jax.vmap(lambda k: frozen(k, config_setting, learning_off=True)))(
        jax.random.split(jax.random.PRNGKey(5), 3))
    played = np.asarray(logs.played, bool)
    want = np.asarray(logs.outcome, float)[played].mean()
    assert sweep.no_learning["motor"] == pytest.approx(want, abs=1e-6)
