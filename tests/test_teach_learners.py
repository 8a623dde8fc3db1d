"""The learner theories (strategy, motor) and a user's own learner in the study."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach.config import ConfigError, get_config
from mjxcoach.sim import analytic
from mjxcoach.skills.library import learner_hitting_states, synthetic_library
from mjxcoach.teach import curricula, learners, study

TINY = {"teach.protocol.practice": 1, "teach.protocol.trial": 4, "teach.protocol.training": 8,
        "teach.protocol.evaluation": 4, "teach.protocol.participants_per_group": 2,
        "teach.library.num_synthetic": 3}


@pytest.fixture(scope="module")
def setup():
    config = get_config("quick", TINY)
    library = synthetic_library(config.sim, 3, jax.random.PRNGKey(config.seed + 1), 0.4)
    spec = analytic.table_spec(config.sim, config.teach.rounds.max_bounces)
    motor = learners.make_learner(config, 100, "motor")
    return config, library, spec, motor


def _one(params):
    return jax.tree.map(lambda x: x[0], params)


def test_motor_learner_executes_an_instruction_from_its_own_contact_point(setup):
    config, library, spec, motor = setup
    params = _one(motor.sample(jax.random.PRNGKey(0), 1))._replace(
        angle_sd=jnp.float32(1e-6), angle_sd_floor=jnp.float32(1e-7),
        speed_sd=jnp.float32(1e-6), speed_sd_floor=jnp.float32(1e-7), bias=jnp.float32(0.0),
        trust=jnp.float32(1.0), miss=jnp.float32(1e-6), copying=jnp.float32(0.0),
        reading_noise=jnp.float32(1e-7))
    state = motor.init(params, jax.random.PRNGKey(1))
    # it reads the picture: the drawn family played from its own contact point
    executed = np.asarray(learner_hitting_states(spec, library))
    for k in range(library.num_skills):
        shown = learners.Instruction(jnp.bool_(True), library.s_h[k], library.family[k])
        strike = jax.jit(motor.act)(state, library.s0[k, 2:4], shown, jax.random.PRNGKey(2))
        assert bool(strike.followed) and int(strike.family) == int(library.family[k])
        np.testing.assert_allclose(np.asarray(strike.velocity), executed[k, 2:], atol=1e-4)
        assert bool(analytic.round_outcome(spec, library.s0[k, 2:4], strike.velocity))


def test_motor_execution_error_follows_the_power_law_of_practice(setup):
    """sd after n effective trials = floor + (sd0 - floor) (1 + n)^-rate (at the reference serve
    speed), a trial counts 1 for its family and `transfer` for the others, a miss counts
    nothing; misses fall with rounds as miss (1 + rounds)^-rate."""
    config, library, spec, motor = setup
    p = _one(motor.sample(jax.random.PRNGKey(0), 1))._replace(
        angle_sd=jnp.float32(0.3), angle_sd_floor=jnp.float32(0.05), bias=jnp.float32(0.0),
        practice_rate=jnp.float32(0.5), transfer=jnp.float32(0.25), miss=jnp.float32(0.4),
        value_rate=jnp.float32(0.5))
    state = motor.init(p, jax.random.PRNGKey(1))
    serve = jnp.array([-0.7, 0.0])
    hidden = learners.Instruction(jnp.bool_(False), jnp.zeros(4))
    direct = learners.Strike(jnp.float32(0.0), jnp.float32(1.0), False, False, 0)
    update = jax.jit(motor.update)
    for _ in range(8):
        state = update(state, serve, direct, jnp.bool_(True), hidden)
    missed = direct._replace(missed=True)
    after_miss = update(state, serve, missed, jnp.bool_(False), hidden)
    np.testing.assert_allclose(np.asarray(state.practice), [8, 2, 2], atol=1e-5)
    np.testing.assert_allclose(np.asarray(after_miss.practice), [8, 2, 2], atol=1e-5)
    np.testing.assert_allclose(float(state.value[0]), 1 - 0.5 * 0.5**8, atol=1e-5)
    assert float(after_miss.value[0]) == pytest.approx(float(state.value[0]))
    keys = jax.random.split(jax.random.PRNGKey(3), 4000)
    strikes = jax.jit(jax.vmap(motor.act, (None, None, None, 0)))(state, serve, hidden, keys)
    ref = learners._reference_speed(curricula.serve_range(config.sim))
    scale = float(jnp.linalg.norm(serve)) / ref
    strategy_angles = np.asarray(analytic.family_angles(
        spec, analytic.serve_to_hit(spec, serve).position))
    family = np.asarray(strikes.family)
    hit = ~np.asarray(strikes.missed)
    for f, n in ((0, 8.0), (1, 2.0)):
        chosen = (family == f) & hit
        if chosen.sum() < 200:
            continue
        want = (0.05 + 0.25 * (1 + n) ** -0.5) * scale
        error = np.asarray(strikes.angle)[chosen] - strategy_angles[f]
        assert np.std(error) == pytest.approx(want, rel=0.12), (f, n)
    assert (family == 0).mean() > 0.9  # the direct shot, worth 1.0 now, is chosen
    want_miss = 0.4 * (1 + 8) ** -0.5
    assert np.mean(~hit) == pytest.approx(want_miss, abs=4 * np.sqrt(want_miss / 4000))


def test_a_users_learner_runs_in_the_study_and_a_missed_puck_fails(setup):
    """A learner of the user's: any pytree of parameters, drawn by its own ``sample``. This one
    aims the direct shot at the goal centre without noise, and every other participant misses
    every puck: those fail every round, the others score exactly where the analytic round
    model says the aimed strike scores."""
    config, library, spec, _ = setup

    def aim(serve):
        angle = analytic.direct_angle(spec, analytic.serve_to_hit(spec, serve).position)
        return angle, 1.2 * jnp.stack([jnp.cos(angle), jnp.sin(angle)])

    def act(state, serve, instruction, key):
        return learners.Strike(aim(serve)[0], jnp.float32(1.2), False, state["blind"], 0)

    def sample(key, n, population=None):
        return {"blind": jnp.arange(n) % 2 == 1}

    mine = learners.Learner(lambda params, key: params, act,
                            lambda state, serve, strike, outcome, instruction: state, sample)
    logs = jax.jit(study.make_study(config, library, learner=mine))(jax.random.PRNGKey(4))
    played, outcome = np.asarray(logs.played), np.asarray(logs.outcome)
    blind = np.arange(outcome.shape[0]) % 2 == 1
    assert not outcome[blind].any()
    serve = np.asarray(logs.serve)[~blind][played[~blind]]
    want = jax.vmap(lambda s: analytic.round_outcome(spec, s, aim(s)[1]))(serve)
    np.testing.assert_array_equal(outcome[~blind][played[~blind]], np.asarray(want))
    assert np.asarray(want).mean() > 0.9
    incomplete = learners.Learner(mine.init, mine.act, mine.update)
    with pytest.raises(ConfigError, match="learner=.*sample missing"):
        study.make_study(config, library, learner=incomplete)


def test_learner_model_is_checked_by_name():
    with pytest.raises(ConfigError, match="teach.learner.model='habit' is invalid.*strategy"):
        get_config("quick", ["teach.learner.model=habit"])
    with pytest.raises(ConfigError, match=r"teach.learner.motor.miss=\(1.5, 0.5\).*\(0, 1\)"):
        get_config("quick", ["teach.learner.motor.miss=[1.5, 0.5]"])
    with pytest.raises(ConfigError, match="teach.power.learners.*'motor:fitted_to_paper'"):
        get_config("quick", ["teach.power.learners=['strategy', 'motor:fitted_to_paper']"])
