"""The held-out curve during training (``rl.eval.every_chunks``): which members each call
evaluates, when, and the budget read off the curve, against brute force on small cases."""

import itertools
import types

import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach.config import ConfigError, get_config
from mjxcoach.rl import evaluate, population
from mjxcoach.rl import stage as rl_stage

FAMILIES = ("direct", "bank_left", "bank_right")


def fake_evaluate(calls, served=None):
    """An ``evaluate_all`` (as ``rl.stage.make_evaluator``'s: the result and a first-serve
    trajectory, here None) whose member j succeeds on a share of the serves read from its
    expert's marker (obs_stats = member index): the lines must name the member it was."""
    served = [] if served is None else served

    def evaluate_all(experts, aims, serves, key):
        marker = np.asarray(experts.obs_stats)  # (F,) member indices
        calls.append((marker.tolist(), np.asarray(aims).tolist()))
        served.append(np.asarray(serves))
        n = serves.shape[0]
        share = (marker[:, None] + 1) / 10.0
        success = jnp.asarray(np.arange(n)[None, :] < share * n)
        zeros = jnp.zeros((len(marker), n))
        return evaluate.EvalResult(
            serve=jnp.zeros((len(marker), n, 2)), success=success, goal=success,
            family=jnp.zeros((len(marker), n), jnp.int32), hit=success, time_to_goal=zeros,
            max_violation=zeros + 0.5 * marker[:, None], worst_constraint=jnp.zeros(
                (len(marker), n, 14)), hitting_state=jnp.zeros((len(marker), n, 4)),
            episode_return=zeros, episode_length=zeros, finite=jnp.ones_like(success)), None

    return evaluate_all


def test_the_curve_evaluates_every_member_by_seed_group_at_its_chunks(tmp_path):
    seeds = 2
    config = get_config("quick", {"rl.population.aims": FAMILIES, "rl.ppo.num_seeds": seeds,
                                  "rl.eval.every_chunks": 2, "rl.eval.num_serves": 10})
    calls, served = [], []
    path = tmp_path / population.CURVE
    on_chunk = population.make_heldout_curve(config, fake_evaluate(calls, served), FAMILIES, 5,
                                             100, path)
    members = len(FAMILIES) * seeds  # family-major: member = family * seeds + seed
    class State:  # what on_chunk reads through ppo.expert_of: params and obs_stats, stacked
        params, obs_stats = None, jnp.arange(members)

    for done in range(1, 6):
        on_chunk(done, State)
    # chunks 2, 4 and the last (5); one call per seed, one member per family, aims in order
    aims = [population.aim_index(f) for f in FAMILIES]
    assert calls == [([0, 2, 4], aims), ([1, 3, 5], aims)] * 3
    rows = population.read_curve(path)
    assert [r["chunk"] for r in rows] == [2] * members + [4] * members + [5] * members
    for r in rows:
        assert r["family"] == FAMILIES[r["member"] // seeds] and r["seed"] == r["member"] % seeds
        assert r["success_rate"] == pytest.approx((r["member"] + 1) / 10)
        assert r["max_violation"] == pytest.approx(0.5 * r["member"])
        assert r["env_steps"] == 100 * r["chunk"] and r["n_serves"] == 10
    on_chunk(4, State)  # a chunk on the curve (a resumed run asks again) is not re-evaluated
    assert len(population.read_curve(path)) == len(rows)
    # validation serves: drawn with rl.eval.curve_seed, none of them a final-evaluation serve
    validation = evaluate.held_out_serves(config, seed=config.rl.eval.curve_seed)
    final = np.asarray(evaluate.held_out_serves(config))
    assert all(np.array_equal(s, validation) for s in served) and len(served) == 2 * 3
    assert not (np.abs(validation[:, None, :] - final[None, :, :]).max(-1) < 1e-9).any()


def good_at(rows, s, tolerance):
    """Whether at evaluated step count s every family has a member at >= 95 % with no
    violation."""
    return all(any(r["success_rate"] >= 0.95 and r["max_violation"] is not None
                   and r["max_violation"] <= tolerance
                   for r in rows if r["env_steps"] == s and r["family"] == f)
               for f in {r["family"] for r in rows})


def brute_budget(rows, tolerance):
    """The smallest evaluated step count s such that at every point >= s every family has a
    good member; None if none."""
    steps = sorted({r["env_steps"] for r in rows})
    for s in steps:
        if all(good_at(rows, t, tolerance) for t in steps if t >= s):
            return s
    return None


def brute_stop(rows, tolerance, k):
    """Whether each of the last k evaluated step counts has a good member in every family."""
    steps = sorted({r["env_steps"] for r in rows})
    return k > 0 and len(steps) >= k and all(good_at(rows, s, tolerance) for s in steps[-k:])


def test_sufficient_budget_is_the_brute_force_one():
    rng = np.random.default_rng(0)
    for _ in range(200):
        rows = [{"env_steps": 10 * (c + 1), "family": f, "member": m,
                 "success_rate": float(rng.choice([0.9, 0.95, 0.99])),
                 "max_violation": [None, 0.0, 0.02][int(rng.integers(3))]}
                for c, (m, f) in itertools.product(range(4), enumerate(FAMILIES[:2] * 2))]
        assert population.sufficient_budget(rows, 0.01) == brute_budget(rows, 0.01)
        for k in range(4):
            assert population.should_stop(rows, 0.01, k) == brute_stop(rows, 0.01, k)
    line = rl_stage.curve_line([{**rows[0], "success_rate": 0.5}], 0.01)
    assert "some family has no member at >= 95%" in line


def test_the_curve_says_stop_once_its_last_points_hold(tmp_path):
    """rl.eval.stop_after = 2, a point per chunk: the curve asks to stop at the second chunk in
    a row at which every family holds the bar, never before; a chunk already on the curve (a
    resumed run's) is read back, not evaluated again. The stand-in evaluation: marker 9
    succeeds on every serve (violation 4.5, under this test's tolerance), markers 0-2 on 10-30 %."""
    config = get_config("quick", {"rl.population.aims": FAMILIES, "rl.ppo.num_seeds": 1,
                                  "rl.eval.every_chunks": 1, "rl.eval.stop_after": 2,
                                  "rl.eval.num_serves": 20, "rl.constraints.tolerance": 5.0})
    calls = []
    on_chunk = population.make_heldout_curve(config, fake_evaluate(calls), FAMILIES, 6, 100,
                                             tmp_path / population.CURVE)
    low = types.SimpleNamespace(params=None, obs_stats=jnp.arange(3))
    high = types.SimpleNamespace(params=None, obs_stats=jnp.full(3, 9))
    asked = [on_chunk(c, s) for c, s in enumerate([low, high, low, high, high, high], 1)]
    assert asked == [False, False, False, False, True, True] and len(calls) == 6
    assert on_chunk(6, low) and len(calls) == 6  # chunk 6 is on the curve: read, not re-run


def test_the_curve_seed_must_not_be_the_final_evaluations():
    with pytest.raises(ConfigError, match=r"rl\.eval\.curve_seed=12345 is invalid: must be an "
                                          r"integer other than rl\.eval\.seed = 12345"):
        get_config("quick", {"rl.eval.curve_seed": 12345})


def test_stop_after_needs_the_curve():
    with pytest.raises(ConfigError, match=r"rl\.eval\.stop_after=2 is invalid: .*0 unless "
                                          r"rl\.eval\.every_chunks > 0"):
        get_config("quick", {"rl.eval.stop_after": 2})


def test_every_chunks_must_be_a_whole_number():
    with pytest.raises(ConfigError, match=r"rl\.eval\.every_chunks=-1 is invalid: must be an "
                                          r"integer >= 0"):
        get_config("quick", {"rl.eval.every_chunks": -1})
