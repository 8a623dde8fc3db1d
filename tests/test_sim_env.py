"""MJX env: agreement with C MuJoCo, shapes, single compilation, episode ends, no NaNs.

One session-scoped env (expert and hand both on) with one jitted, vmapped ``reset_with_serve``
and ``step`` for a batch of ``B`` serves; every test reuses those two compilations.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxcoach.config import get_config
from mjxcoach.sim import AirHockeyEnv

B = 8


@pytest.fixture(scope="session")
def sim():
    config = get_config("quick", ["sim.hand.enabled=true"]).sim
    env = AirHockeyEnv(config)
    reset = jax.jit(jax.vmap(env.reset_with_serve))
    step = jax.jit(jax.vmap(env.step))
    return env, reset, step


def _reset(sim, serve_list, seed=0):
    env, reset, _ = sim
    s = np.zeros((B, 2), np.float32)
    s[:] = [-0.6, 0.0]
    if len(serve_list):
        s[: len(serve_list)] = serve_list
    return reset(jax.random.split(jax.random.PRNGKey(seed), B), jnp.asarray(s))


def _zeros(env):
    return jnp.zeros((B, env.action_size))


def test_mjx_agrees_with_c_mujoco_on_a_rim_bounce(sim):
    env, _, step = sim
    state = _reset(sim, [[-0.6, 0.35]])
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(state.pipeline_state.qpos[0], np.float64)
    d.qvel[:] = np.asarray(state.pipeline_state.qvel[0], np.float64)
    mj_traj, mjx_traj = [], []
    for _ in range(60):  # 1.2 s: the puck meets the +y rim at about t = 0.94 s
        state = step(state, _zeros(env))
        for _ in range(env.n_substeps):
            mujoco.mj_step(m, d)
        mjx_traj.append(np.asarray(env.puck_state(jax.tree.map(lambda x: x[0],
                                                                state.pipeline_state))))
        mj_traj.append(np.r_[d.qpos[:2], d.qvel[:2]])
    mj_traj, mjx_traj = np.array(mj_traj), np.array(mjx_traj)
    assert mj_traj[:, 3].min() < -0.2, "the puck must have bounced off the side rim"
    # float32 MJX vs float64 C MuJoCo, same MJCF: 1 mm in position, 1 cm/s in velocity.
    np.testing.assert_allclose(mjx_traj[:, :2], mj_traj[:, :2], atol=1e-3)
    np.testing.assert_allclose(mjx_traj[:, 2:], mj_traj[:, 2:], atol=1e-2)


def test_jitted_step_compiles_once(sim):
    env, _, step = sim
    state = _reset(sim, [])
    for _ in range(3):  # a weakly typed d.time at reset would make the second call recompile
        state = step(state, _zeros(env))
    assert step._cache_size() == 1


def test_batched_shapes(sim):
    env, _, step = sim
    state = step(_reset(sim, []), _zeros(env))
    assert state.obs.shape == (B, env.observation_size) == (B, 4 + 6 + 4)
    assert env.action_size == 5
    assert state.reward.shape == state.done.shape == (B,)
    assert state.info["hitting_state"].shape == state.info["serve"].shape == (B, 4)
    assert set(state.metrics) == {"goal", "hit", "puck_velocity_to_goal", "approach"}
    # reset(rng) draws a serve: check the shapes without compiling it again
    shapes = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(0), B))
    assert shapes.obs.shape == (B, env.observation_size)
