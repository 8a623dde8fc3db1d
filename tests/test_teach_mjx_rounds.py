"""The MJX round model (hand mallet + scripted striker in AirHockeyEnv) against the analytic one.

Compiling the MJX rollouts takes ~20-45 s on a 2-core CPU; the whole suite stays well inside
its budget with it, so it runs by default (the benchmark measures the agreement over 1,024
rounds).
"""

import jax
import numpy as np
import pytest

from mjxcoach.config import get_config
from mjxcoach.teach import mjx_rounds


@pytest.mark.slow
def test_mjx_and_analytic_rounds_agree_on_outcomes():
    config = get_config("quick")
    serve, strike = mjx_rounds.sample_rounds(jax.random.PRNGKey(3), config, 16)
    frac, analytic, physics = mjx_rounds.agreement(config, serve, strike)
    analytic, physics = np.asarray(analytic), np.asarray(physics)
    assert 0 < physics.sum() < 16  # both outcomes occur: the comparison means something
    # the GPU benchmark measures agreement over 1,024 rounds (target >= 95 %); 16 here
    assert float(frac) >= 14 / 16, (analytic, physics)
