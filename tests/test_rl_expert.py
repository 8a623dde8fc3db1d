"""ATACOM on the real MJX env, through the expert evaluation (one compilation of the real env)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach import config as config_lib
from mjxcoach.rl import atacom, evaluate
from mjxcoach.sim import AirHockeyEnv

TOL = 0.01  # rl.constraints.tolerance: qd may overshoot the command a little (velocity servo)


def test_atacom_keeps_real_arm_feasible_and_eval_json_keys():
    config = config_lib.get_config("quick")
    env = atacom.AtacomEnv(AirHockeyEnv(config.sim), config)
    # a fixed random feedback policy: large, fast-changing joint commands
    w = jax.random.normal(jax.random.PRNGKey(1), (3, env.observation_size)) * 3.0
    serves = evaluate.held_out_serves(config, 5)
    # 5 serves in batches of at most 3: 2 batches of 3, the last serve repeated as padding
    assert evaluate.even_batches(5, 3) == (3, 6)

    @jax.jit
    def ev(w, serves, key):  # the weights are an argument: one compilation for all calls
        policy = lambda obs: jnp.tanh(w @ obs + 2.0 * jnp.sin(7.0 * obs[0]))
        return evaluate.make_evaluate(config, env, policy, num_steps=100, batch_size=3,
                                      first_trajectory=True)(serves, key)

    result, first = ev(w, serves, jax.random.PRNGKey(0))
    main, details = evaluate.summary(result, TOL)
    assert np.asarray(result.finite).all() and details["non_finite_serves"] == 0
    evaluate.check_finite(result, "expert")  # finite: no error
    assert set(main) == {"success_rate", "max_violation", "mean_time_to_goal_s", "n_serves"}
    assert main["n_serves"] == 5
    # a serve's result does not depend on its batch or on the padding (the env's key is
    # unused without the tracker): the serves reversed give the results reversed
    backwards, _ = ev(w, serves[::-1], jax.random.PRNGKey(0))
    for a, b in zip(jax.tree.leaves(result), jax.tree.leaves(backwards)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[::-1])
    # the first serve's trajectory, recorded by the same loop, is the episode its tally
    # counted: its steps, its worst constraints, zeros after its done
    steps = int(np.asarray(result.episode_length)[0])
    alive = np.asarray(first.alive)
    assert alive[:steps].all() and not alive[steps:].any() and 0 < steps < 100
    np.testing.assert_array_equal(np.asarray(first.constraints)[:steps].max(0),
                                  np.asarray(result.worst_constraint)[0])
    assert not np.asarray(first.puck)[steps:].any()
    assert main["max_violation"] < TOL, details["worst_constraint"]
    # the arm did move toward its limits: some position margin fell well below its start
    worst = np.asarray(result.worst_constraint)
    assert worst[:, 6:10].max() > -0.01  # a table bound was approached within 1 cm
    assert np.isfinite(np.asarray(result.hitting_state)).all()

    # a diverged policy (NaN weights) is a miss and an infinite violation on every serve, never
    # a safe-looking 0; the stage's check stops with a one-line error
    diverged, _ = ev(w * jnp.nan, serves, jax.random.PRNGKey(0))
    main, details = evaluate.summary(diverged, TOL)
    assert not np.asarray(diverged.finite).any()
    assert main["success_rate"] == 0.0 and main["max_violation"] is None
    assert details["non_finite_serves"] == 5 and details["violation_rate"] == 1.0
    with pytest.raises(evaluate.NonFiniteError, match="not finite on 5 of 5 held-out serves"):
        evaluate.check_finite(diverged, "expert")
