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
    serves = evaluate.held_out_serves(config, 4)

    @jax.jit
    def ev(w, serves, key):  # the weights are an argument: one compilation for both policies
        policy = lambda obs: jnp.tanh(w @ obs + 2.0 * jnp.sin(7.0 * obs[0]))
        return evaluate.make_evaluate(config, env, policy, num_steps=100)(serves, key)

    result = ev(w, serves, jax.random.PRNGKey(0))
    main, details = evaluate.summary(result, TOL)
    assert np.asarray(result.finite).all() and details["non_finite_serves"] == 0
    evaluate.check_finite(result, "expert")  # finite: no error
    assert set(main) == {"success_rate", "max_violation", "mean_time_to_goal_s", "n_serves"}
    assert main["n_serves"] == 4
    assert main["max_violation"] < TOL, details["worst_constraint"]
    # the arm did move toward its limits: some position margin fell well below its start
    worst = np.asarray(result.worst_constraint)
    assert worst[:, 6:10].max() > -0.01  # a table bound was approached within 1 cm
    assert np.isfinite(np.asarray(result.hitting_state)).all()

    # a diverged policy (NaN weights) is a miss and an infinite violation on every serve, never
    # a safe-looking 0; the stage's check stops with a one-line error
    diverged = ev(w * jnp.nan, serves, jax.random.PRNGKey(0))
    main, details = evaluate.summary(diverged, TOL)
    assert not np.asarray(diverged.finite).any()
    assert main["success_rate"] == 0.0 and main["max_violation"] is None
    assert details["non_finite_serves"] == 4 and details["violation_rate"] == 1.0
    with pytest.raises(evaluate.NonFiniteError, match="not finite on 4 of 4 held-out serves"):
        evaluate.check_finite(diverged, "expert")
