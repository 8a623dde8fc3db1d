"""The MJX round model (hand mallet + scripted striker in AirHockeyEnv) against the analytic one,
and the shipped skills executed by the study's learner in MJX.

Compiling the MJX rollouts and playing 72 + 15 rounds takes about a minute on a 2-core CPU; the
whole suite stays inside its budget with it, so it runs by default (the benchmark measures the
agreement over 1,024 rounds per learner theory on the GPU).
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach import artifacts
from mjxcoach.config import from_json, get_config
from mjxcoach.sim import analytic as analytic_lib
from mjxcoach.skills import library as library_lib
from mjxcoach.teach import learners, mjx_rounds

SKILLS = artifacts.shipped("skills")


@pytest.fixture(scope="module")
def rounds():
    """(config, serve, strike, n, shipped, analytic outcomes, MJX outcomes): random learner-like
    rounds and novices' strikes of both learner theories (a shown instruction half the time), 24
    each, then the shipped skills executed without noise from the learner's contact point,
    played in one call of each round model."""
    config = get_config("quick")
    rounds = [mjx_rounds.sample_rounds(jax.random.PRNGKey(3), config.sim, 24)]
    synthetic = library_lib.synthetic_library(config.sim, 6, jax.random.PRNGKey(1))
    for model in learners.THEORIES:
        rounds.append(mjx_rounds.learner_rounds(jax.random.PRNGKey(4), config, synthetic, model,
                                                24, from_study=False))
    serve, strike = (jnp.concatenate(x) for x in zip(*rounds))
    n = serve.shape[0]
    shipped = ((SKILLS / "skills.json").exists()
               and artifacts.library_table_mismatch(config.sim)[0] is None)
    if shipped:
        library = library_lib.load_json(SKILLS / "skills.json")
        spec = analytic_lib.table_spec(from_json((SKILLS / "config.json").read_text()).sim)
        executed = library_lib.learner_hitting_states(spec, library)
        serve = jnp.concatenate([serve, library.s0[:, 2:]])
        strike = jnp.concatenate([strike, executed[:, 2:]])
    _, analytic, physics = mjx_rounds.agreement(config, serve, strike)
    return config, serve, strike, n, shipped, np.asarray(analytic), np.asarray(physics)


@pytest.mark.slow
def test_mjx_and_analytic_rounds_agree_and_shipped_skills_score_in_mjx(rounds):
    _, _, _, n, shipped, analytic, physics = rounds
    if shipped:
        assert physics[n:].all() and analytic[n:].all(), np.flatnonzero(~physics[n:])
    analytic, physics = analytic[:n], physics[:n]
    assert 0.2 * n < physics.sum() < 0.8 * n  # both outcomes common: the comparison means something
    # issue 5's target: the analytic model gives MJX's outcome in >= 95 % of rounds
    assert np.mean(analytic == physics) >= 0.95, (analytic, physics)


@pytest.mark.slow
def test_mjx_rounds_on_warp_end_as_on_jax(rounds):
    """The MJX round model under sim.physics.impl="warp" (MuJoCo Warp, here its CPU build): the
    same rounds end the same as under "jax", the striker's correction rollout included (8 of
    the shared fixture's rounds, whose "jax" outcomes it played in its batch).

    On the CPU a Warp step costs the same for 1 or 8 worlds (its kernels are launched from
    Python) and the batch plays until its longest round ends, so the cost is the steps played:
    the 84-step correction rollout, then the longest round. The rounds are those of the fixture
    whose "jax" episodes end soonest: 3 misses (123-125 steps, novices' strikes of the motor
    theory) and 5 goals (66-73 steps: a random round, strategy and motor learners' strikes),
    209 steps in all; the first 8 random rounds include misses that run to the 250-step time
    limit (334 steps, 1.6 times as long)."""
    pytest.importorskip("warp")
    pick = np.array([52, 54, 57, 12, 26, 34, 50, 69])
    n = len(pick)
    _, serve, strike, _, _, _, physics = rounds
    config = get_config("quick", ["sim.physics.impl=warp", f"sim.physics.warp_worlds={n}"])
    warp = np.asarray(mjx_rounds.agreement(config, serve[pick], strike[pick])[2])
    assert 0 < physics[pick].sum() < n  # goals and misses both
    np.testing.assert_array_equal(warp, physics[pick])
