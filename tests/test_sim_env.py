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
from mjxcoach.sim import AirHockeyEnv, in_goal, serves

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
    assert state.obs.shape == (B, env.observation_size) == (B, 4 + 10 + 4)
    assert env.action_size == 5
    assert state.reward.shape == state.done.shape == (B,)
    assert state.info["hitting_state"].shape == state.info["serve"].shape == (B, 4)
    assert set(state.metrics) == {"goal", "hit", "puck_velocity_to_goal", "approach"}
    # reset(rng) draws a serve: check the shapes without compiling it again
    shapes = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(0), B))
    assert shapes.obs.shape == (B, env.observation_size)


def _run(sim, state, policy, n_steps):
    """Step the batch under ``policy(state) -> (B, A)`` (python callable) and record, per env,
    the info at its first done (or at the end)."""
    env, _, step = sim
    rec = {k: np.asarray(state.info[k]).copy() for k in ("goal", "hit", "n_touches", "time")}
    rec["hitting_state"] = np.asarray(state.info["hitting_state"]).copy()
    done = np.zeros(B, bool)
    for _ in range(n_steps):
        state = step(state, policy(state))
        assert np.isfinite(np.asarray(state.reward)).all()
        np.testing.assert_allclose(  # reward = sum of raw terms x scales
            np.asarray(state.reward),
            sum(np.asarray(state.metrics[k]) * getattr(env.config.reward, k)
                for k in state.metrics), rtol=1e-5, atol=1e-6)
        new = (np.asarray(state.done) > 0) & ~done
        for k in rec:
            rec[k][new] = np.asarray(state.info[k])[new]
        done |= new
        if done.all():
            break
    rec["done"] = done
    return rec


def _action(env, hand=(0.0, 0.0)):
    a = np.zeros((B, env.action_size), np.float32)
    a[:, 3:] = hand
    return jnp.asarray(a)


def test_unhit_serves_never_score_and_end_past_the_learner(sim):
    env, _, _ = sim
    # serves toward -y while the hand parks at +y; the arm's mallet rests at (-0.71, 0), off
    # these paths, so nothing touches the puck before it reaches the learner end
    sv = np.stack([-np.linspace(0.5, 0.85, B), np.linspace(-0.2, -0.15, B)], -1)
    state = _reset(sim, sv)
    rec = _run(sim, state, lambda s: _action(env, (0.0, 1.0)), 150)
    assert rec["done"].all() and not rec["hit"].any() and not rec["goal"].any()
    # it ended when the puck crossed the miss line: x(t) = 0.1 - v t (1 - a t / 2) = -0.76
    t_miss = 0.86 / -sv[:, 0] * (1 + 0.1 * 0.86 / -sv[:, 0] / 2)
    np.testing.assert_allclose(rec["time"], t_miss, atol=0.05)


def test_episode_ends_on_stall_and_time_limit(sim):
    env, _, _ = sim
    c = env.config
    # row 0: a 1 cm/s serve stalls; row 1: a puck bouncing across the table (vy = 0.5, never
    # slower than the stall speed within 5 s) runs into the time limit
    state = _reset(sim, [[-0.01, 0.0], [0.0, 0.5]])
    rec = _run(sim, state, lambda s: _action(env), int(c.physics.max_time_s / c.physics.dt) + 5)
    assert rec["done"][:2].all()
    assert rec["time"][0] == pytest.approx(c.physics.stall_time_s, abs=c.physics.control_dt + 1e-4)
    assert rec["time"][1] == pytest.approx(c.physics.max_time_s, abs=1e-4)
    assert not rec["goal"][:2].any()


def test_second_touch_ends_the_round(sim):
    env, _, _ = sim
    # the hand retreats, the puck bounces off the learner-side mallets, then the hand chases it
    state = _reset(sim, [[-0.5, 0.0]])

    def policy(s):
        chase = np.asarray(s.info["hit"])[:, None]
        return _action(env, (0.0, 0.0)) + jnp.asarray(
            np.where(chase, [0, 0, 0, 1.0, 0], [0, 0, 0, -1.0, 0]), jnp.float32)

    rec = _run(sim, state, policy, 150)
    assert rec["done"][0] and rec["n_touches"][0] == 2 and not rec["goal"][0]


def test_hand_keeps_to_its_half_in_mjx(sim):
    """Driven toward the coach at full speed (off the served puck's line), the hand mallet stops
    at the centre line, ``hand.max_x``: never past it by more than the soft limit's sink (the
    C MuJoCo test, tests/test_sim_physics.py, checks every physics step), and rests there."""
    env, _, step = sim
    c = env.config
    state = _reset(sim, [])
    ay = np.linspace(0.5, 1.0, B) * np.where(np.arange(B) % 2, 1.0, -1.0)
    hand = np.stack([np.ones(B), ay], -1) / np.hypot(1.0, ay)[:, None]
    xs = []
    for _ in range(40):  # 0.8 s: at 3 m/s the hand needs 0.3 s to reach the line
        state = step(state, _action(env) + jnp.asarray(
            np.pad(hand, ((0, 0), (3, 0))), jnp.float32))
        xs.append(np.asarray(jax.vmap(env.hand_state)(state.pipeline_state))[:, 0])
    xs = np.array(xs)
    assert c.hand.max_x == 0.0
    assert xs.max() <= c.hand.max_x + 0.006, xs.max()  # tests/test_sim_physics.LIMIT_SINK
    np.testing.assert_allclose(xs[-1], c.hand.max_x, atol=1e-3)
    assert not np.asarray(state.info["hit"]).any()  # the puck went by untouched


def test_puck_bounces_off_the_coach_mallet_in_mjx_as_in_c_mujoco(sim):
    """A puck sent at the coach's mallet bounces back in MJX, on C MuJoCo's path within 1 mm
    (the same MJCF), head-on at the mallet restitution times its speed."""
    from mjxcoach.sim import mjcf

    env, _, step = sim
    c = env.config
    cx, cy = mjcf.coach_mallet_xy(c)
    state = _reset(sim, [])
    offsets = np.array([0.0, 0.0, 0.03, -0.03, 0.05, -0.05, 0.065, -0.065])
    speeds = np.array([0.8, 1.6, 1.0, 1.2, 1.4, 0.9, 1.1, 1.5])
    data = state.pipeline_state
    qpos = np.asarray(data.qpos).copy()
    qvel = np.asarray(data.qvel).copy()
    qpos[:, :2] = np.stack([np.full(B, 0.2), cy + offsets], -1)
    qvel[:, :2] = np.stack([speeds, np.zeros(B)], -1)
    state = state.replace(pipeline_state=data.replace(qpos=jnp.asarray(qpos),
                                                      qvel=jnp.asarray(qvel)))
    m, ds = env.mj_model, [mujoco.MjData(env.mj_model) for _ in range(B)]
    for i, d in enumerate(ds):
        d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
    mjx_traj, mj_traj = [], []
    for _ in range(40):  # 0.8 s: every puck reaches the mallet (0.42 m away) and comes back
        state = step(state, _zeros(env))
        mjx_traj.append(np.asarray(jax.vmap(env.puck_state)(state.pipeline_state)))
        for d in ds:
            for _ in range(env.n_substeps):
                mujoco.mj_step(m, d)
        mj_traj.append(np.array([np.r_[d.qpos[:2], d.qvel[:2]] for d in ds]))
    mjx_traj, mj_traj = np.array(mjx_traj), np.array(mj_traj)
    np.testing.assert_allclose(mjx_traj[..., :2], mj_traj[..., :2], atol=1e-3)
    np.testing.assert_allclose(mjx_traj[..., 2:], mj_traj[..., 2:], atol=1e-2)
    touch = c.table.puck_radius + c.table.mallet_radius
    gap = np.linalg.norm(mjx_traj[..., :2] - [cx, cy], axis=-1) - touch  # (steps, B)
    assert gap.min() > -0.01, gap.min()  # no puck went through it (a soft impact sinks mm)
    # each puck just after the impact: the first step past its closest approach clear of it
    closest = gap.argmin(0)
    out = np.array([k + np.argmax(gap[k:, i] > 0.005) for i, k in enumerate(closest)])
    after = mjx_traj[out, np.arange(B)]
    assert (gap[out, np.arange(B)] > 0.005).all() and (out < 39).all()
    away = (after[:, :2] - [cx, cy]) / (gap[out, np.arange(B)] + touch)[:, None]
    assert ((after[:, 2:] * away).sum(-1) > 0).all(), after  # moving off the mallet
    assert (np.linalg.norm(after[:, 2:], axis=-1) < speeds).all()  # slower than it came
    t = (out[:2] + 1) * c.physics.control_dt
    e = -after[:2, 2] / speeds[:2] * np.exp(c.table.air_damping * t)  # undo the air cushion
    np.testing.assert_allclose(e, c.table.mallet_restitution, atol=0.05)  # head-on: back
    np.testing.assert_allclose(after[:2, 3], 0.0, atol=1e-4)
    assert np.all(np.sign(after[2:, 3]) == np.sign(offsets[2:]))  # deflected to its own side


@pytest.fixture(scope="session")
def hand_policy(sim):
    from mjxcoach.sim import scripted

    env = sim[0]
    return jax.jit(jax.vmap(scripted.make_hand_policy(env, speed=1.5)))


def test_scripted_hit_scores_and_records_the_hitting_state(sim, hand_policy):
    env, _, _ = sim
    c = env.config
    sv = np.asarray(serves.serve_grid(4, 2, c))
    state = _reset(sim, sv)
    rec = _run(sim, state, hand_policy, int(c.physics.max_time_s / c.physics.control_dt))
    assert rec["done"].all() and rec["goal"].mean() >= 0.75, rec["goal"]
    assert (rec["n_touches"] == 1).all()
    hs = rec["hitting_state"]
    # s_h: the puck right after the hit, near the hitting line, moving toward the coach end
    assert (np.abs(hs[:, 0] - (-c.table.length / 2 + 0.25)) < 0.03).all()
    assert (hs[:, 2] > 0.8).all()
    (gx, gy), (sx, sy) = c.goal.center, c.goal.size
    edge = jnp.array([[gx - sx / 2 + 1e-3, gy], [gx - sx / 2 - 1e-3, gy], [gx, gy + sy / 2 + 1e-3]])
    np.testing.assert_array_equal(np.asarray(in_goal(edge, c)), [True, False, False])


@pytest.mark.slow
def test_warp_implementation_steps_the_table_as_jax_does(sim, hand_policy):
    """The same serves and mallet commands under sim.physics.impl="warp" (MuJoCo Warp, here
    its CPU build) and "jax": the puck within 1 mm through a rim bounce and a mallet hit, the
    same touches, hitting states within 1 mm."""
    pytest.importorskip("warp")
    env, reset, step = sim
    config = get_config("quick", ["sim.hand.enabled=true", "sim.physics.impl=warp",
                                  f"sim.physics.warp_worlds={B}"]).sim
    warp = AirHockeyEnv(config)
    # 7 pairs (4 rims, the arm's, hand's and coach's mallets), 5 limits
    assert (warp.naconmax, warp.njmax) == (warp.mj_model.npair * B, 7 + 5)
    sv = np.array(serves.serve_grid(4, 2, env.config))
    sv[0] = [-0.6, 0.35]  # meets the +y rim at step 49, then the hand hits it at step 57
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    ours, theirs = reset(keys, jnp.asarray(sv)), jax.jit(jax.vmap(warp.reset_with_serve))(
        keys, jnp.asarray(sv))
    warp_step = jax.jit(jax.vmap(warp.step))
    pucks = []
    for _ in range(70):  # 1.4 s: every serve bounced or hit, most both
        action = hand_policy(ours)
        ours, theirs = step(ours, action), warp_step(theirs, action)
        pucks.append((np.asarray(ours.obs[:, :4]), np.asarray(theirs.obs[:, :4])))
    jax_puck, warp_puck = map(np.array, zip(*pucks))
    assert np.asarray(ours.info["hit"]).all() and jax_puck[:, 0, 3].min() < -0.2
    np.testing.assert_allclose(warp_puck[..., :2], jax_puck[..., :2], atol=1e-3)
    np.testing.assert_allclose(warp_puck[..., 2:], jax_puck[..., 2:], atol=2e-2)
    for key in ("hit", "n_touches", "goal", "bank"):
        np.testing.assert_array_equal(np.asarray(theirs.info[key]), np.asarray(ours.info[key]))
    np.testing.assert_allclose(np.asarray(theirs.info["hitting_state"]),
                               np.asarray(ours.info["hitting_state"]), atol=1e-3)
    # merging (auto-reset, frozen episodes) and loop carries keep Warp's shared contact buffer
    # unbatched, under vmap as the PPO loop and the rollouts use them
    from mjxcoach.config import ConfigError
    from mjxcoach.sim.env import batched_together, check_batch, where_tree, world

    # a stage's batch: up to sim.physics.warp_worlds worlds a call, refused beyond (naming it)
    one = jax.eval_shape(warp.reset, jax.random.PRNGKey(0))
    check_batch(one, 2 * B, "sim.num_envs", config, devices=2)
    with pytest.raises(ConfigError, match=rf"sim.num_envs={B + 1} .* sim.physics.warp_worlds"):
        check_batch(one, B + 1, "sim.num_envs", config)

    third = world(theirs, 3)  # one world out of the batch (the sim stage's frames)
    np.testing.assert_array_equal(np.asarray(third.obs), np.asarray(theirs.obs[3]))
    assert third.pipeline_state._impl.contact__dist.shape == (warp.naconmax,)

    fresh = jax.jit(jax.vmap(warp.reset_with_serve))(keys, jnp.asarray(sv))
    pick = jnp.arange(B) % 2 == 0
    merged = jax.jit(jax.vmap(where_tree))(pick, fresh, theirs)
    np.testing.assert_array_equal(np.asarray(merged.pipeline_state.qpos),
                                  np.where(pick[:, None], np.asarray(fresh.pipeline_state.qpos),
                                           np.asarray(theirs.pipeline_state.qpos)))
    tied = jax.jit(jax.vmap(batched_together))(merged)
    for x in (merged, tied):
        assert x.pipeline_state._impl.contact__dist.shape == (warp.naconmax,)
        np.testing.assert_array_equal(np.asarray(x.obs), np.asarray(merged.obs))


def test_reset_by_positions_plays_the_episodes_of_a_full_forward_reset(sim, hand_policy,
                                                                       monkeypatch):
    """A round starts from the position stage (``reset_positions``), not ``mjx.forward``: the
    same observations, rewards and books, bit for bit, through bounces and hits; the reset data's
    positions are the full forward's."""
    from mujoco import mjx

    from mjxcoach.sim import env as env_lib

    env, reset, step = sim
    sv = np.array(serves.serve_grid(4, 2, env.config))
    sv[0] = [-0.6, 0.35]  # meets the +y rim, then the hand hits it
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    ours = reset(keys, jnp.asarray(sv))
    monkeypatch.setattr(env_lib, "reset_positions", lambda m, d, impl="jax": mjx.forward(m, d))
    full = jax.jit(jax.vmap(env.reset_with_serve))(keys, jnp.asarray(sv))
    for name in ("qpos", "qvel", "xpos", "xquat", "geom_xpos", "subtree_com"):
        np.testing.assert_array_equal(np.asarray(getattr(ours.pipeline_state, name)),
                                      np.asarray(getattr(full.pipeline_state, name)))
    hit = False
    for _ in range(70):
        action = hand_policy(ours)
        ours, full = step(ours, action), step(full, action)
        for a, b in ((ours.obs, full.obs), (ours.reward, full.reward), (ours.done, full.done)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        hit = hit or bool(np.asarray(ours.info["hit"]).any())
    for key in ("hit", "n_touches", "goal", "bank", "hitting_state"):
        np.testing.assert_array_equal(np.asarray(ours.info[key]), np.asarray(full.info[key]))
    assert hit


def test_long_random_rollout_has_no_nans(sim):
    env, _, step = sim
    state = _reset(sim, np.asarray(serves.sample_serves(jax.random.PRNGKey(5), B, env.config)))
    keys = jax.random.split(jax.random.PRNGKey(4), 250)
    for k in keys:  # 5 s of random play, past every round's end
        state = step(state, jax.random.uniform(k, (B, env.action_size), minval=-1, maxval=1))
        leaves = [state.obs, state.reward, state.pipeline_state.qpos, state.pipeline_state.qvel]
        assert all(np.isfinite(np.asarray(x)).all() for x in leaves)
    assert (np.asarray(state.done) > 0).all()  # the time limit at the latest
    # goal implies hit
    assert not (np.asarray(state.info["goal"]) & ~np.asarray(state.info["hit"])).any()


def test_brax_compat_shims_only_brax_ppo_and_only_inside():
    """brax_compat gives brax's PPO module, not jax, a device_put_replicated equal to the
    stacked copies on the devices; on leaving (an exception too) that module's jax is jax."""
    from brax.training.agents.ppo import train as brax_module

    from mjxcoach.rl import brax_compat

    had = hasattr(jax, "device_put_replicated")
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "n": jnp.int32(4)}
    devices = jax.local_devices()
    with brax_compat():
        out = brax_module.jax.device_put_replicated(tree, devices)
        with brax_compat():  # nested: the outer one restores
            assert brax_module.jax.numpy is jnp and brax_module.jax.jit is jax.jit
        assert hasattr(brax_module.jax, "device_put_replicated")
        assert hasattr(jax, "device_put_replicated") == had  # jax itself untouched
    assert brax_module.jax is jax and hasattr(jax, "device_put_replicated") == had
    for name, leaf in tree.items():
        np.testing.assert_array_equal(out[name], np.stack([leaf] * len(devices)))
        assert out[name].sharding.device_set == set(devices)
    with pytest.raises(KeyError), brax_compat():
        raise KeyError("inside")
    assert brax_module.jax is jax


@pytest.mark.slow
def test_brax_ppo_trains_the_env(sim):
    """brax's own PPO (brax.training.agents.ppo.train, through its episode, vmap and auto-reset
    wrappers) trains AirHockeyEnv on the pinned versions through the exported path
    (mjxcoach.rl.brax_train: brax_compat around the one call), jax unpatched afterwards: a tiny
    budget on the CPU."""
    from brax.training.agents.ppo import train as brax_module

    from mjxcoach.rl import brax_train

    had = hasattr(jax, "device_put_replicated")
    env = sim[0]
    config = get_config("quick", ["rl.ppo.num_envs=4", "rl.ppo.rollout_length=4",
                                  "rl.ppo.num_minibatches=2", "rl.ppo.num_epochs=1",
                                  "rl.ppo.total_env_steps=64"])
    seen = []  # brax's progress calls, with its training metrics (its evaluation left out)
    make_policy, params, _ = brax_train(
        env, config, episode_length=20, num_evals=1, run_evals=False, log_training_metrics=True,
        training_metrics_steps=16, progress_fn=lambda step, m: seen.append((int(step), dict(m))))
    assert [step for step, _ in seen][:4] == [16, 32, 48, 64] and seen[-1][0] == 64
    logged = [m for _, m in seen if any(k.startswith("training/") for k in m)]
    assert logged and all(np.isfinite(float(v)) for m in logged for v in m.values())
    # the trained policy maps the env's observations to its actions
    obs = jnp.zeros((1, env.observation_size))
    action, _ = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(1))
    assert action.shape == (1, env.action_size) and bool(jnp.all(jnp.abs(action) <= 1.0))
    # jax as it was: the shim lived in brax's PPO module for the call only
    assert hasattr(jax, "device_put_replicated") == had and brax_module.jax is jax


def test_goal_family_and_the_aim_gate_the_goal_term(sim):
    """Hand strikes from one serve: direct, banked off the +y and off the -y rim (rows 0-2).
    The env records the first rim after the hit (info["bank"]: 0, +1, -1), every strike scores
    (info["goal"]), and the goal term pays only where info["aim"] is the shot's family (or
    "any"). The shaping term is the hitting velocity along the aimed family's strike direction,
    by hand: to the goal centre, or to it mirrored in the rim with the restitution."""
    from mjxcoach.sim import scripted
    from mjxcoach.sim.env import with_aim

    env, _, step = sim
    c = env.config
    w = c.table.width / 2 - c.table.puck_radius
    (gx, gy), e = c.goal.center, c.table.rim_restitution

    def direction(p, family):  # by hand (the restitution-aware mirror for banks)
        if family == 0:
            a = np.arctan2(gy - p[1], gx - p[0])
        else:
            side = 1 if family == 1 else -1
            a = side * np.arctan2((w - side * p[1]) + (w - side * gy) / e, gx - p[0])
        return np.array([np.cos(a), np.sin(a)])

    params = scripted.default_striker(c)
    serve = jnp.array([-0.6, 0.0])
    _, at_line = scripted.predict_crossing(serves.serve_state(serve, c), params.hit_x, c)
    targets = np.zeros((B, 2), np.float32)
    targets[:] = 1.5 * direction(np.asarray(at_line[:2]), 0)
    for f in (1, 2):
        targets[f] = 1.5 * direction(np.asarray(at_line[:2]), f)
    act = jax.jit(jax.vmap(lambda s, t: scripted.hand_strike_action(env, s, t, params)))
    results = {}
    for name, aims in {"any": [-1] * B, "own": [0, 1, 2] + [0] * 5,
                       "other": [1, 2, 0] + [1] * 5}.items():
        state = _reset(sim, [serve] * B)
        state = jax.vmap(with_aim)(state, jnp.asarray(aims, jnp.int32))
        paid, shaping, done = np.zeros(B), np.zeros(B), np.zeros(B, bool)
        info = {k: np.array(state.info[k]) for k in ("bank", "goal", "n_touches",
                                                     "hitting_state")}
        for _ in range(int(c.physics.max_time_s / c.physics.control_dt)):
            state = step(state, act(state, jnp.asarray(targets)))
            live = ~done
            paid += live * np.asarray(state.metrics["goal"])
            shaping += live * np.asarray(state.metrics["puck_velocity_to_goal"])
            new = live & (np.asarray(state.done) > 0)
            for k in ("bank", "goal", "n_touches", "hitting_state"):  # as at the round's end
                info[k][new] = np.asarray(state.info[k])[new]
            done |= new
            if done.all():
                break
        results[name] = (paid, shaping, info)
    paid, shaping, info = results["own"]
    np.testing.assert_array_equal(info["bank"][:3], [0, 1, -1])
    assert info["goal"].all() and (info["n_touches"] == 1).all()
    np.testing.assert_array_equal(paid, np.ones(B))  # each row scores in its aimed family
    hs = info["hitting_state"]
    expected = [hs[i, 2:] @ direction(hs[i, :2], f) for i, f in enumerate([0, 1, 2] + [0] * 5)]
    np.testing.assert_allclose(shaping, expected, rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(results["any"][0], np.ones(B))
    np.testing.assert_array_equal(results["other"][0], np.zeros(B))  # scored, but not paid
    assert results["other"][2]["goal"].all()


def test_fig5_spawns_cover_the_opposite_half_toward_the_learner():
    config = get_config("quick", ["sim.serve.spawn=opposite_half"]).sim
    s0 = np.asarray(serves.spawn_states(jax.random.PRNGKey(0), 4000, config))
    w = config.table.width / 2 - config.table.puck_radius
    lo, hi = config.serve.spawn_x
    assert (s0[:, 0] >= lo).all() and (s0[:, 0] <= hi).all() and (np.abs(s0[:, 1]) <= w).all()
    speed = np.linalg.norm(s0[:, 2:], axis=1)
    assert (speed >= config.serve.speed_x[0] - 1e-5).all()
    assert (speed <= config.serve.speed_x[1] + 1e-5).all()
    # each moves toward a point of the learner's hitting zone: the line x = -length/4 is
    # crossed (straight-line extrapolation) within the rims
    t = (-config.table.length / 4 - s0[:, 0]) / s0[:, 2]
    assert (t > 0).all() and (np.abs(s0[:, 1] + t * s0[:, 3]) <= w + 1e-4).all()
    # spread: every quarter of the half and both sides of the table get spawns
    assert np.histogram(s0[:, 0], 4, (lo, hi))[0].min() > 800
    assert (s0[:, 1] > 0.2).mean() > 0.1 and (s0[:, 1] < -0.2).mean() > 0.1


def test_live_c_mujoco_round_has_the_env_outcome(sim, hand_policy):
    """The browser coach's C MuJoCo round (mjxcoach.sim.live), given the env's own actions,
    follows the MJX puck within 1 mm through the hit and has its outcome: goal, touches, shot
    family and hitting state."""
    from mjxcoach.sim.live import LiveRound

    env, _, step = sim
    c = env.config
    sv = np.asarray(serves.serve_grid(4, 2, c))
    state = _reset(sim, sv)
    actions, pucks, done = [], [], np.zeros(B, bool)
    finished = {}
    for _ in range(int(c.physics.max_time_s / c.physics.control_dt)):
        action = hand_policy(state)
        state = step(state, action)
        actions.append(np.asarray(action))
        pucks.append(np.asarray(jax.vmap(env.puck_state)(state.pipeline_state)))
        for i in np.flatnonzero((np.asarray(state.done) > 0) & ~done):
            finished[i] = (len(actions), {k: np.asarray(state.info[k][i]) for k in
                                          ("goal", "n_touches", "bank", "hitting_state")})
        done |= np.asarray(state.done) > 0
        if done.all():
            break
    assert done.all() and np.mean([f["goal"] for _, f in finished.values()]) >= 0.75
    live = LiveRound(c)
    for i in range(B):
        live.reset(sv[i])
        steps, info = finished[i]
        for t in range(steps):
            over = live.step(actions[t][i])
            np.testing.assert_allclose(live.puck()[:2], pucks[t][i][:2], atol=1e-3)
            assert over == (t == steps - 1)
        assert (live.goal, int(live.books.n_touches), live.bank) == (
            bool(info["goal"]), int(info["n_touches"]), int(info["bank"]))
        np.testing.assert_allclose(live.hitting_state, info["hitting_state"], atol=2e-3)
        # the 240 Hz record: one sample per tracker tick, the puck's path
        times = np.array(live.samples)[:, 0]
        assert np.all(np.diff(times) > 0) and abs(len(times) - live.time * 240) <= 2
