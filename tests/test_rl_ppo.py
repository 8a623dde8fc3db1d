"""PPO pieces against hand-computed values, PPO solving a point mass, and bitwise resume."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from mjxcoach import config as config_lib
from mjxcoach.io.rundir import open_run_dir
from mjxcoach.rl import networks, ppo

HORIZON = 10  # point-mass episode length


class PointMass(Env):
    """x_{t+1} = x_t + 0.1 a, reward -|x - target|, 10 steps; target ~ U[-0.5, 0.5], x_0 = 0.

    The optimum moves at full speed to the target (<= 5 steps) and stays; success = ending
    within 0.05 of the target.
    """

    def reset(self, rng):
        target = jax.random.uniform(rng, (), minval=-0.5, maxval=0.5)
        ps = jnp.array([0.0, target, 0.0])  # x, target, t
        zero = jnp.zeros(())
        return State(ps, ps[:2], zero, zero, {"goal": zero}, {})

    def step(self, state, action):
        x, target, t = state.pipeline_state
        x = x + 0.1 * jnp.clip(action[0], -1, 1)
        t = t + 1
        dist = jnp.abs(x - target)
        done = (t >= HORIZON).astype(jnp.float32)
        ps = jnp.stack([x, target, t])
        return state.replace(pipeline_state=ps, obs=ps[:2], reward=-dist, done=done,
                             metrics={"goal": done * (dist < 0.05)})

    @property
    def observation_size(self):
        return 2

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "jax"


class AimedPointMass(PointMass):
    """PointMass whose target is shifted by 0.3 * info["aim"] (not observed): what a member
    must learn depends on the aim it carries through every reset."""

    def step(self, state, action):
        shift = 0.3 * jnp.asarray(state.info.get("aim", 0), jnp.float32)
        x, target, t = state.pipeline_state
        x = x + 0.1 * jnp.clip(action[0], -1, 1)
        t = t + 1
        dist = jnp.abs(x - target - shift)
        done = (t >= HORIZON).astype(jnp.float32)
        ps = jnp.stack([x, target, t])
        return state.replace(pipeline_state=ps, obs=ps[:2], reward=-dist, done=done,
                             metrics={"goal": done * (dist < 0.05)})


def _config(**over):
    base = {"rl.ppo.num_envs": 32, "rl.ppo.rollout_length": 20, "rl.ppo.num_minibatches": 4,
            "rl.ppo.total_env_steps": 32 * 20 * 60, "rl.ppo.updates_per_chunk": 20,
            "rl.ppo.reward_scale": 1.0, "rl.ppo.learning_rate": 3e-3, "rl.ppo.gamma": 0.95,
            "rl.network.policy_hidden": (32, 32), "rl.network.value_hidden": (32, 32)}
    base.update(over)
    return config_lib.get_config("quick", base)


def test_gae_matches_python_loop():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(6, 2)), rng.normal(size=(6, 2))
    d = np.zeros((6, 2))
    d[2, 0] = d[4, 1] = 1.0
    last = rng.normal(size=2)
    gamma, lam = 0.9, 0.8
    adv, ret = ppo.gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(d), jnp.asarray(last),
                       gamma, lam)
    want = np.zeros((6, 2))
    a, nv = np.zeros(2), last
    for t in reversed(range(6)):
        delta = r[t] + gamma * (1 - d[t]) * nv - v[t]
        a = delta + gamma * lam * (1 - d[t]) * a
        want[t], nv = a, v[t]
    np.testing.assert_allclose(adv, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ret, want + v, rtol=1e-5, atol=1e-6)


def test_ppo_loss_hand_computed():
    # two samples, eps = 0.2:
    #   ratio e^{0.5} = 1.6487, A = +1: min(1.6487, 1.2) = 1.2
    #   ratio e^{-0.5} = 0.6065, A = -2: min(-1.2131, 0.8 * -2 = -1.6) = -1.6
    #   policy loss = -(1.2 - 1.6) / 2 = 0.2
    # value: V = (1.0, 0.0), V_old = (0.5, 0.5), R = (0.0, 1.0)
    #   unclipped (1, 1); clipped V = (0.7, 0.3): (0.49, 0.49) -> max (1, 1): 0.5 * 1 = 0.5
    # entropy mean (1.0 + 3.0) / 2 = 2; loss = 0.2 + 0.5 * 0.5 - 0.01 * 2 = 0.43
    loss, m = ppo.ppo_loss(
        log_prob=jnp.array([0.5, -0.5]), old_log_prob=jnp.zeros(2),
        advantages=jnp.array([1.0, -2.0]), value=jnp.array([1.0, 0.0]),
        old_value=jnp.array([0.5, 0.5]), returns=jnp.array([0.0, 1.0]),
        entropy=jnp.array([1.0, 3.0]), clip_eps=0.2, vf_coef=0.5, ent_coef=0.01)
    assert float(m["policy_loss"]) == pytest.approx(0.2, abs=1e-5)
    assert float(m["value_loss"]) == pytest.approx(0.5, abs=1e-6)
    assert float(m["entropy"]) == pytest.approx(2.0)
    assert float(m["clip_frac"]) == pytest.approx(1.0)
    assert float(loss) == pytest.approx(0.43, abs=1e-5)
    # inside the clip range with V = returns only the surrogate is left: -mean(ratio * A)
    loss, m = ppo.ppo_loss(jnp.array([0.1]), jnp.zeros(1), jnp.array([2.0]), jnp.ones(1),
                           jnp.ones(1), jnp.ones(1), jnp.zeros(1), 0.2, 0.5, 0.0)
    assert float(loss) == pytest.approx(-2.0 * np.exp(0.1), rel=1e-6)


def test_gaussian_and_running_stats_match_references():
    from scipy import stats as sps

    x, mean, log_std = np.array([0.3, -1.0]), np.array([0.0, 0.5]), np.array([-0.5, 0.2])
    want = sps.norm(mean, np.exp(log_std)).logpdf(x).sum()
    assert float(networks.gaussian_log_prob(x, mean, log_std)) == pytest.approx(want, rel=1e-5)
    assert float(networks.gaussian_entropy(log_std)) == pytest.approx(
        sps.norm(mean, np.exp(log_std)).entropy().sum(), rel=1e-5)
    data = np.random.default_rng(0).normal(3.0, 2.0, size=(3, 50, 4))
    s = networks.stats_init(4)
    for batch in data:
        s = networks.stats_update(s, jnp.asarray(batch))
    flat = data.reshape(-1, 4)
    np.testing.assert_allclose(s.mean, flat.mean(0), rtol=1e-5)
    np.testing.assert_allclose(s.var, flat.var(0), rtol=1e-4)
    assert float(s.count) == 150


def _final_distance(trainer, state, targets, shift=0.0):
    """|x_T - target - shift| after an episode of the deterministic policy (obs: x, target)."""
    act = networks.expert_policy(trainer.network, ppo.expert_of(state))
    x = jnp.zeros_like(targets)
    for _ in range(HORIZON):
        x = x + 0.1 * act(jnp.stack([x, targets], -1))[:, 0]
    return np.abs(np.asarray(x - targets - shift))


def test_ppo_solves_point_mass():
    config = _config()
    trainer = ppo.make_trainer(config.rl, PointMass())
    state, metrics = jax.jit(trainer.train)(jax.random.PRNGKey(0))
    targets = jnp.linspace(-0.5, 0.5, 21)
    untrained = _final_distance(trainer, trainer.init(jax.random.PRNGKey(0)), targets)
    dist = _final_distance(trainer, state, targets)
    assert untrained.mean() > 0.2  # the near-zero initial policy stays at x = 0
    assert dist.max() < 0.05, dist
    assert float(metrics["success_rate"][-5:].mean()) > 0.8
    assert float(metrics["success_rate"][:3].mean()) < 0.3


def test_auto_reset_restarts_from_the_fresh_state_and_moves_the_key_on_done():
    env = ppo.AutoResetEnv(PointMass())
    reset, fresh_of = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.fresh))
    step = jax.jit(jax.vmap(env.step))
    inner = jax.jit(jax.vmap(env.env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(0), 3))
    one = jnp.ones((3, 1))
    for t in range(HORIZON):  # all three envs end together at step 10
        fresh = fresh_of(state)
        got, plain, ref = step(state, one, fresh), step(state, one), inner(state, one)
        chex.assert_trees_all_equal(got, plain)  # step draws the same fresh state itself
        np.testing.assert_array_equal(got.reward, ref.reward)
        np.testing.assert_array_equal(got.done, ref.done)
        if t < HORIZON - 1:  # not done: the inner step, and the pending restart is unchanged
            np.testing.assert_array_equal(got.obs, ref.obs)
            np.testing.assert_array_equal(fresh_of(got).obs, fresh.obs)
        else:  # done: the new episode starts from the fresh state, and the key moved on
            assert float(ref.done.min()) == 1.0
            np.testing.assert_array_equal(got.obs, fresh.obs)
            np.testing.assert_array_equal(got.pipeline_state, fresh.pipeline_state)
            assert np.all(np.asarray(fresh_of(got).obs[:, 1]) != np.asarray(fresh.obs[:, 1]))
        state = got


def test_population_members_train_as_they_would_alone_and_keep_their_aims():
    """fit(aims=...) trains the members in one vmapped program: after two updates member i is
    where a run of its own (same key, same aim) is (later, rounding differences between the
    batched and the single program grow), and trained on, each learns its own aim's target,
    which it can only know through the aim carried across every auto-reset."""
    key, aims = jax.random.PRNGKey(1), [-1, 1]
    keys = jax.random.split(key, 2)
    short = ppo.make_trainer(_config(**{"rl.ppo.total_env_steps": 32 * 20 * 2,
                                        "rl.ppo.updates_per_chunk": 2}).rl, AimedPointMass())
    state, records = ppo.fit(short, key, aims=aims, progress=False)
    assert [r["aim"] for r in records] == [-1, -1, 1, 1]
    for i, aim in enumerate(aims):
        alone, _ = jax.jit(short.train_chunk)(jax.jit(short.init)(keys[i], jnp.int32(aim)))
        mine = ppo.select(state, i)
        chex.assert_trees_all_close(alone.params, mine.params, rtol=1e-5, atol=1e-6)
    # members one after another (ppo.map_members sequential, as on MuJoCo Warp): the same chunk
    inits = [jax.jit(short.init)(k, jnp.int32(a)) for k, a in zip(keys, aims, strict=True)]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *inits)
    (seq, seq_m), (par, par_m) = (jax.jit(ppo.map_members(short.train_chunk, s))(stacked)
                                  for s in (True, False))
    chex.assert_trees_all_close((seq.params, seq_m), (par.params, par_m), rtol=1e-5, atol=1e-6)
    trainer = ppo.make_trainer(_config(**{"rl.ppo.updates_per_chunk": 60}).rl, AimedPointMass())
    state, _ = ppo.fit(trainer, key, aims=aims, progress=False)
    targets = jnp.linspace(-0.2, 0.2, 9)
    for i, aim in enumerate(aims):
        mine = ppo.select(state, i)
        assert (np.asarray(mine.env_state.info["aim"]) == aim).all()  # kept by every reset
        dist = _final_distance(trainer, mine, targets, 0.3 * aim)
        assert dist.max() < 0.06, (aim, dist)


@pytest.mark.parametrize("reset_every, reuse", [(10, 0.0), (20, 1.0)])
def test_reset_reuse_counts_envs_ending_twice_per_pre_drawn_state(reset_every, reuse):
    # point-mass episodes last exactly 10 steps from t = 0: each env ends at steps 10 and 20
    config = _config(**{"rl.ppo.num_envs": 4, "rl.ppo.num_minibatches": 2,
                        "rl.ppo.total_env_steps": 4 * 20, "rl.ppo.updates_per_chunk": 1,
                        "rl.ppo.reset_every": reset_every})
    _, metrics = jax.jit(ppo.make_trainer(config.rl, PointMass()).train)(jax.random.PRNGKey(0))
    assert float(metrics["reset_reuse"][0]) == reuse
    assert float(metrics["episodes"][0]) == 8


def test_resume_after_one_chunk_equals_uninterrupted(tmp_path):
    config = _config(**{"rl.ppo.total_env_steps": 32 * 20 * 4, "rl.ppo.updates_per_chunk": 2,
                        "rl.ppo.reset_every": 10})
    trainer = ppo.make_trainer(config.rl, PointMass())
    key = jax.random.PRNGKey(3)
    seen = []  # on_chunk's calls: (chunks done, the state after them), full run then resumed
    full, rec_full = ppo.fit(trainer, key, open_run_dir(tmp_path / "a", config), progress=False,
                             on_chunk=lambda done, state: seen.append((done, state)))
    run = open_run_dir(tmp_path / "b", config)
    _, rec_1 = ppo.fit(trainer, key, run, stop_after_chunks=1, progress=False,
                       on_chunk=lambda done, state: seen.append((done, state)))
    assert len(rec_1) == 2 and trainer.num_chunks == 2
    resumed, rec_2 = ppo.fit(trainer, key, run, resume=True, progress=False,
                             on_chunk=lambda done, state: seen.append((done, state)))
    assert len(rec_2) == 2
    chex.assert_trees_all_equal(full, resumed)  # same structure, every leaf bit-equal
    # after each chunk, the state that chunk ended with, in the run and in its resumed halves;
    # the resumed half is first asked about the chunk it resumes from, with the restored state
    assert [done for done, _ in seen] == [1, 2, 1, 1, 2]
    chex.assert_trees_all_equal(seen[1][1], full)
    chex.assert_trees_all_equal(seen[2][1].params, seen[0][1].params)
    chex.assert_trees_all_equal(seen[3][1].params, seen[0][1].params)
    chex.assert_trees_all_equal(seen[4][1], full)
    # on_chunk True (rl.eval.stop_after: the curve held): training stops after that chunk,
    # and a resumed stopped run trains no further
    stop = lambda done, state: done >= 1  # noqa: E731
    run = open_run_dir(tmp_path / "c", config)
    half, rec_s = ppo.fit(trainer, key, run, progress=False, on_chunk=stop)
    assert [r["chunk"] for r in rec_s] == [0, 0]
    chex.assert_trees_all_equal(half.params, seen[0][1].params)
    still, rec_r = ppo.fit(trainer, key, run, resume=True, progress=False, on_chunk=stop)
    assert rec_r == []
    chex.assert_trees_all_equal(still.params, half.params)
    assert [r["episode_return"] for r in rec_full] == [
        r["episode_return"] for r in rec_1 + rec_2]
    # the last checkpoint cut to nothing (a killed write): the resume names it, starts from the
    # one before, and ends where the uninterrupted run did
    for f in (tmp_path / "a" / "checkpoints" / "2").rglob("*"):
        if f.is_file():
            f.write_bytes(b"")
    with pytest.warns(UserWarning, match=r"damaged checkpoint .*2 .*resuming from step 1"):
        again, rec_3 = ppo.fit(trainer, key, open_run_dir(tmp_path / "a", config, resume=True),
                               resume=True, progress=False)
    chex.assert_trees_all_equal(full, again)
    assert [r["chunk"] for r in rec_3] == [1, 1]
    assert (tmp_path / "a" / "checkpoints-damaged" / "2").is_dir()  # kept, out of the way


@pytest.mark.parametrize("override, field", [
    ("rl.ppo.num_minibatches=3", "rl.ppo.num_minibatches"),
    ("rl.ppo.gamma=1.5", "rl.ppo.gamma"),
    ("rl.atacom.gain=0", "rl.atacom.gain"),
    ("rl.network.policy_hidden=()", "rl.network.policy_hidden"),
    ("rl.network.activation='sigmoid'", "rl.network.activation"),
    ("rl.ppo.total_env_steps=10", "rl.ppo.total_env_steps"),
    ("rl.ppo.reset_every=5", "rl.ppo.reset_every"),
])
def test_bad_rl_config_names_the_field(override, field):
    with pytest.raises(config_lib.ConfigError, match=field.replace(".", r"\.")):
        config_lib.get_config("quick", [override])


def test_a_diverged_chunk_names_its_first_bad_update():
    from mjxcoach.rl.evaluate import NonFiniteError

    good = {"policy_loss": np.zeros(4), "grad_norm": np.ones(4)}
    params = {"w": jnp.ones(3)}
    ppo.check_finite_chunk(good, params, chunk=2, updates_per_chunk=4)  # finite: no error
    bad = {"policy_loss": np.array([0.0, 0.0, np.nan, np.nan]), "grad_norm": np.ones(4)}
    # chunk 2 (0-based) holds updates 9..12: the first NaN is its third, update 11
    with pytest.raises(NonFiniteError, match=r"diverged at update 11 \(chunk 3\): policy_loss "
                       r"stopped being finite; the checkpoint of chunk 2 is kept"):
        ppo.check_finite_chunk(bad, params, chunk=2, updates_per_chunk=4)
    with pytest.raises(NonFiniteError, match="the parameters stopped being finite"):
        ppo.check_finite_chunk(good, {"w": jnp.array([1.0, jnp.inf])}, 0, 4)


def test_a_diverged_training_exits_2_with_its_error_last(tmp_path, capsys, monkeypatch):
    """``train.py expert`` whose training diverges (a learning rate of 1e6): exit 2, the
    progress bar closed before the one-line error, which comes last."""
    from mjxcoach import cli, pipeline

    def diverging_stage(stage, config, path, options):
        config = _config(**{"rl.ppo.learning_rate": 1e6, "rl.ppo.num_envs": 4,
                            "rl.ppo.rollout_length": 10, "rl.ppo.num_minibatches": 1,
                            "rl.ppo.total_env_steps": 4 * 10 * 3, "rl.ppo.updates_per_chunk": 1})
        ppo.fit(ppo.make_trainer(config.rl, PointMass()), jax.random.PRNGKey(0),
                open_run_dir(path, config), progress=True)

    monkeypatch.setattr(pipeline, "run_stage", diverging_stage)
    with pytest.raises(SystemExit) as exit_:
        cli.main(["expert", "--run-dir", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert exit_.value.code == 2
    lines = err.rstrip("\n").splitlines()
    assert "expert:" in err and "expert:" not in lines[-1]  # the bar, closed before the error
    assert lines[-1].startswith("train.py: error: expert training diverged at update "), err
    assert lines[-1].endswith(f"finished work is kept in {tmp_path / 'run'}"), err
    assert (tmp_path / "run" / "metrics.jsonl").read_text()  # what was measured is kept


def test_member_bookkeeping_compiles_nothing():
    """Stacking members and checking a chunk's parameters run on the host: an eager jnp op
    compiles once per leaf shape, and a population's state has hundreds of leaves (on a GPU
    each compile takes tens of milliseconds). Odd shapes, so nothing is cached from before."""
    from mjxcoach.rl import population

    members = [{"w": jnp.full((7, 13), float(i)), "b": jnp.full((11,), -float(i))}
               for i in range(3)]
    jax.block_until_ready(members)
    compiles, active = [], [True]

    def listen(event, duration, **_):
        if active[0] and event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        stacked = population.stack_experts(members)
        ppo.check_finite_chunk({"grad_norm": np.ones(2)}, stacked, chunk=0, updates_per_chunk=2)
        jax.block_until_ready(stacked)
    finally:
        active[0] = False
    assert compiles == []
    assert isinstance(stacked["w"], jax.Array)
    np.testing.assert_array_equal(stacked["w"], np.stack([np.asarray(m["w"]) for m in members]))
    np.testing.assert_array_equal(stacked["b"][:, 0], [0.0, -1.0, -2.0])
