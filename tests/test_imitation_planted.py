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
from mjxcoach.imitation import data, evaluate, features

pytestmark = pytest.mark.slow  # one full evaluation (nested cross-validation included)


@pytest.fixture(scope="module")
def planted():
    # the same shapes as test_imitation_eval's cohort (8 children, 300 s): the same programs
    config = config_lib.get_config("quick", [
        "imitation.direct.ridges=(1.0,)", "imitation.evaluate.rhythm_samples=8"])
    sessions, probs = planted_cohort(0)
    ev = evaluate.evaluate(config.imitation, sessions, jax.random.key(0))
    return config.imitation, sessions, probs, ev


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
    _, _, _, ev = planted
    for action, channel, lag in ((data.FEEDBACK, RIGHT, 2), (data.HINT, WRONG, 1)):
        profiles = np.stack([lag_weights(ev.direct_model, action, c) for c in range(4)])
        assert np.unravel_index(np.argmax(profiles), profiles.shape) == (channel, lag - 1), (
            data.ACTIONS[action], np.round(profiles[:, :4], 2))
        # Table II's first group for the action is the planted channel
        assert ev.table2[data.ACTIONS[action]][0] == channel


def test_direct_model_scores_near_the_planted_probabilities(planted):
    c, sessions, probs, ev = planted
    oracle = evaluate.table1_correlations(probs, sessions, evaluate.config_sigma(c.evaluate))
    for action in (data.FEEDBACK, data.HINT):
        name = data.ACTIONS[action]
        assert ev.table1[name]["direct"] >= 0.85 * oracle[action], (name, oracle[action])


def test_deployable_indirect_policy_acts_at_the_teachers_rate(planted):
    _, _, _, ev = planted
    diag = ev.indirect_diagnostics
    ratio = diag["acting_share"] / diag["demonstrations_rate"]
    assert 0.5 <= ratio <= 2.0, (diag["acting_share"], diag["demonstrations_rate"],
                                 diag["setting"], diag["verdict"])
