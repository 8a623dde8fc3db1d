"""The MJX round model (hand mallet + scripted striker in AirHockeyEnv) against the analytic one.

Compiling the MJX rollouts and playing 64 rounds takes ~30-45 s on a 2-core CPU; the whole
suite stays inside its budget with it, so it runs by default (the benchmark measures the
agreement over 1,024 rounds on the GPU).
"""

import jax
import numpy as np
import pytest

from mjxcoach.config import get_config
from mjxcoach.teach import mjx_rounds


@pytest.mark.slow
def test_mjx_and_analytic_rounds_agree_on_outcomes():
    config = get_config("quick")
    n = 64
    serve, strike = mjx_rounds.sample_rounds(jax.random.PRNGKey(3), config, n)
    frac, analytic, physics = mjx_rounds.agreement(config, serve, strike)
    analytic, physics = np.asarray(analytic), np.asarray(physics)
    assert 0.2 * n < physics.sum() < 0.8 * n  # both outcomes common: the comparison means something
    # issue 5's target: the analytic model gives MJX's outcome in >= 95 % of rounds
    assert float(frac) >= 0.95, (analytic, physics)
