"""ATACOM on the real MJX env, through the expert evaluation (one compilation of the real env)."""

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach import config as config_lib
from mjxcoach.rl import atacom, evaluate
from mjxcoach.sim import AirHockeyEnv

TOL = 0.01  # rl.constraints.tolerance: qd may overshoot the command a little (velocity servo)


def test_atacom_keeps_real_arm_feasible_and_eval_json_keys():
    config = config_lib.get_config("quick")
    env = atacom.AtacomEnv(AirHockeyEnv(config.sim), config)
    # a fixed random feedback policy: large, fast-changing joint commands
    w = jax.random.normal(jax.random.PRNGKey(1), (3, env.observation_size)) * 3.0
    policy = lambda obs: jnp.tanh(w @ obs + 2.0 * jnp.sin(7.0 * obs[0]))
    serves = evaluate.held_out_serves(config, 4)
    ev = jax.jit(evaluate.make_evaluate(config, env, policy, num_steps=100))
    result = ev(serves, jax.random.PRNGKey(0))
    main, details = evaluate.summary(result, TOL)
    assert set(main) == {"success_rate", "max_violation", "mean_time_to_goal_s", "n_serves"}
    assert main["n_serves"] == 4
    assert main["max_violation"] < TOL, details["worst_constraint"]
    # the arm did move toward its limits: some position margin fell well below its start
    worst = np.asarray(result.worst_constraint)
    assert worst[:, 6:10].max() > -0.01  # a table bound was approached within 1 cm
    assert np.isfinite(np.asarray(result.hitting_state)).all()
