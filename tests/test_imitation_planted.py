"""The RUBI evaluation on sessions the project's simulator did not make: a generator of its own
(tests/planted_sessions.py, numpy only) plants feedback 2 s after a right answer (p 0.8) and a
hint 1 s after a wrong one (p 0.5). The direct model must find each contingency's channel and lag
and score, in Table I, at least 0.85 of what the planted probabilities themselves score; the
deployable indirect policy must act at a rate within 0.5-2x of the teacher's.
"""

import jax
import numpy as np
import pytest
from planted_sessions import FAR, RIGHT, WRONG, planted_cohort

from mjxcoach import config as config_lib
from mjxcoach.imitation import data, evaluate, features, planning_cv

pytestmark = pytest.mark.slow  # the direct LOCO and the indirect nested cross-validation


# the indirect model's cross-validated planning grid and restarts of test_imitation_eval's
# fixture (2 x 2 x 1 x 2 settings, 2 EM restarts; the preset's 4 x 4 x 2 x 5 with 4 restarts
# took about twice as long). The acting-rate test keeps its power on it: on this cohort half of
# these settings' deployable policies (every one without an action cost) act 7-10x as often as
# the teacher, outside the test's 0.5-2x, so a cross-validation that chose badly would fail.
GRID = {"cv_priors": (0.0, 10.0), "cv_costs": (0.0, 0.05), "cv_gammas": (0.9,),
        "cv_temperatures": (0.0, 0.01)}


class Planted:
    """The held-out fits of ``evaluate.evaluate`` these tests read (``evaluate.held_out_models``:
    the same programs as test_imitation_eval's cohort, 8 children, 300 s, and its grid)."""

    def __init__(self, seed: int = 0):
        config = config_lib.get_config("quick", [
            "imitation.direct.ridges=(1.0,)", "imitation.indirect.restarts=2",
            *(f"imitation.indirect.{k}={v}" for k, v in GRID.items())])
        c = self.config = config.imitation
        self.sessions, self.probs = planted_cohort(seed)
        _, probs, full, self.cv = evaluate.held_out_models(c, self.sessions, jax.random.key(0))
        self.direct_probs = probs[0]
        self.direct_model = jax.tree.map(lambda a: a[0], full)


@pytest.fixture(scope="module")
def planted():
    return Planted(0)


def lag_weights(model, action: int, channel: int, num_scales: int = 16) -> np.ndarray:
    """The direct model's log-odds of ``action`` against no action per lag 1..num_scales of
    ``channel``: box feature w is (1/w) sum_{lag <= w} x(t - lag), so lag l's weight is
    sum_{w >= l} W_w / w."""
    w = np.asarray(model.weights)
    odds = (w[:, action] - w[:, data.NONE]).reshape(features.NUM_CHANNELS, num_scales)[channel]
    return np.array([sum(odds[k - 1] / k for k in range(lag, num_scales + 1))
                     for lag in range(1, num_scales + 1)])


def test_planted_probabilities_are_the_generators_policy():
    # the generator draws each teacher action from planted_probs: their rates agree
    sessions, probs = planted_cohort(3, num_children=4)
    mask = np.asarray(sessions.mask)
    own = np.bincount(np.asarray(sessions.teacher_action)[mask], minlength=5) / mask.sum()
    np.testing.assert_allclose(own, probs[mask].mean(0), atol=0.02)
    obs = np.asarray(sessions.observations)
    right_then = obs[:, :-2, RIGHT][mask[:, 2:]] > 0
    fb = (np.asarray(sessions.teacher_action)[:, 2:] == data.FEEDBACK)[mask[:, 2:]]
    assert fb[right_then].mean() == pytest.approx(0.8, abs=0.1)
    assert not np.any(obs[..., FAR].astype(bool) & obs[..., RIGHT].astype(bool))


def test_direct_model_recovers_channel_and_lag(planted):
    for action, channel, lag in ((data.FEEDBACK, RIGHT, 2), (data.HINT, WRONG, 1)):
        profiles = np.stack([lag_weights(planted.direct_model, action, c) for c in range(4)])
        assert np.unravel_index(np.argmax(profiles), profiles.shape) == (channel, lag - 1), (
            data.ACTIONS[action], np.round(profiles[:, :4], 2))


def test_direct_model_scores_near_the_planted_probabilities(planted):
    sigma = evaluate.config_sigma(planted.config.evaluate)
    oracle = evaluate.table1_correlations(planted.probs, planted.sessions, sigma)
    direct = evaluate.table1_correlations(planted.direct_probs, planted.sessions, sigma)
    for action in (data.FEEDBACK, data.HINT):
        assert direct[action] >= 0.85 * oracle[action], (data.ACTIONS[action], direct, oracle)


def test_deployable_indirect_policy_acts_at_the_teachers_rate(planted):
    """One planted cohort: the policy fitted on every child, planned with the setting the
    cross-validation chose (temperature included), its expected acting share as deployed (its
    Boltzmann policy drawn under its belief, as evaluate's indirect diagnostics count it). This
    holds for this cohort, not for every one: where the policy's actions fall in seconds where
    the teacher takes another, the held-out likelihood prefers acting less often than she does
    (the stage's report says so, and its fresh cohorts show that spread)."""
    cv, s = planted.cv, planted.sessions
    mask = np.asarray(s.mask)
    rate = (np.asarray(s.teacher_action) != data.NONE)[mask].mean()
    share = cv.full_acting[cv.chosen]
    assert 0.5 <= share / rate <= 2.0, (share, rate, cv.settings[cv.chosen],
                                        planning_cv.policy_verdict(cv.policy_probs))
