"""Analytic round model vs closed forms and a brute-force time-stepped puck; skill library IO."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach.config import get_config
from mjxcoach.sim import analytic
from mjxcoach.skills import library as lib


@pytest.fixture(scope="module")
def spec():
    return analytic.table_spec(get_config("quick").sim)


def _step_puck(spec, p, v, dt, steps, end_wall=False):
    """Brute force: tiny steps with exact damping per step, reflections with restitution
    off the side rims (and the coach-end wall with ``end_wall``)."""
    p, v = p.copy(), v.copy()
    track = np.empty((steps + 1,) + p.shape)
    track[0] = p
    decay = np.exp(-spec.damping * dt)
    for i in range(steps):
        p = p + v * (1 - decay) / spec.damping
        v = v * decay
        for sign in (1, -1):
            out = sign * p[..., 1] > spec.wall_y
            p[..., 1] = np.where(out, sign * spec.wall_y - spec.restitution
                                 * (p[..., 1] - sign * spec.wall_y), p[..., 1])
            v[..., 1] = np.where(out, -spec.restitution * v[..., 1], v[..., 1])
        if end_wall:
            out = p[..., 0] > spec.end_x
            p[..., 0] = np.where(out, spec.end_x - spec.restitution * (p[..., 0] - spec.end_x),
                                 p[..., 0])
            v[..., 0] = np.where(out, -spec.restitution * v[..., 0], v[..., 0])
        track[i + 1] = p
    return track


def test_damped_time_closed_form(spec):
    t = jnp.array([0.0, 0.5, 2.0])
    s = analytic.time_to_sigma(t, 0.1)
    np.testing.assert_allclose(s, (1 - np.exp(-0.1 * np.asarray(t))) / 0.1, rtol=1e-6)
    np.testing.assert_allclose(analytic.sigma_to_time(s, 0.1), t, atol=1e-5)
    assert np.isinf(analytic.sigma_to_time(10.5, 0.1))  # the puck stops before covering 1/k
    np.testing.assert_allclose(analytic.time_to_sigma(t, 0.0), t)


def test_fly_matches_time_stepping_with_reflections(spec):
    rng = np.random.default_rng(0)
    p0 = np.stack([rng.uniform(-0.5, 0.5, 32), rng.uniform(-0.3, 0.3, 32)], -1)
    v0 = np.stack([rng.uniform(-1, 1, 32), rng.uniform(-1.5, 1.5, 32)], -1)  # 0-3 bounces
    dt, steps = 1e-4, 15000
    track = _step_puck(spec, p0, v0, dt, steps)
    sigma = float(analytic.time_to_sigma(steps * dt, spec.damping))
    p, _ = jax.vmap(analytic.fly, (None, 0, 0, None))(spec, jnp.asarray(p0), jnp.asarray(v0), sigma)
    np.testing.assert_allclose(p, track[-1], atol=2e-3)


def test_serve_reaches_hitting_line_closed_form(spec):
    hit = analytic.serve_to_hit(spec, jnp.array([-0.6, 0.0]))
    # straight along x: x(t) = x0 + vx (1 - exp(-k t)) / k  =>  t = -ln(1 - k dx / |vx|) / k
    dx = spec.serve_x - spec.hit_x
    t = -np.log(1 - spec.damping * dx / 0.6) / spec.damping
    assert float(hit.time) == pytest.approx(t, rel=1e-5)
    np.testing.assert_allclose(hit.position, [spec.hit_x, 0.0], atol=1e-6)
    np.testing.assert_allclose(hit.velocity, [-0.6 * np.exp(-spec.damping * t), 0.0], rtol=1e-5)


def test_outcome_agrees_with_brute_force_rounds(spec):
    rng = np.random.default_rng(1)
    n = 300
    serve = np.stack([-rng.uniform(0.5, 0.85, n), rng.uniform(-0.2, 0.2, n)], -1)
    hits = jax.vmap(analytic.serve_to_hit, (None, 0))(spec, jnp.asarray(serve))
    aim = np.asarray(analytic.direct_angle(spec, hits.position)) + rng.normal(0, 0.25, n)
    speed = rng.uniform(0.6, 2.0, n)
    strike = np.stack([speed * np.cos(aim), speed * np.sin(aim)], -1)
    ours = np.asarray(jax.vmap(analytic.round_outcome, (None, 0, 0))(
        spec, jnp.asarray(serve), jnp.asarray(strike)))
    dt = 2e-3
    t_left = spec.time_limit - np.asarray(hits.time)
    steps = int(np.ceil(t_left.max() / dt))
    track = _step_puck(spec, np.asarray(hits.position, np.float64), strike, dt, steps, True)
    x, y = track[..., 0], track[..., 1]
    in_goal = ((x >= spec.goal_lo[0]) & (y >= spec.goal_lo[1]) & (y <= spec.goal_hi[1])
               & (np.arange(steps + 1)[:, None] * dt <= t_left[None]))
    brute = in_goal.any(0)
    assert 0.1 < brute.mean() < 0.9  # a mix of successes and failures
    assert (ours == brute).mean() >= 0.98


def test_direct_and_bank_shots_score(spec):
    for vy in (-0.15, 0.0, 0.18):
        hit = analytic.serve_to_hit(spec, jnp.array([-0.7, vy]))
        for angle in (analytic.direct_angle(spec, hit.position),
                      analytic.bank_angle(spec, hit.position, 1.0),
                      analytic.bank_angle(spec, hit.position, -1.0)):
            v = 1.5 * jnp.array([jnp.cos(angle), jnp.sin(angle)])
            assert bool(analytic.strike_outcome(spec, hit, v))
            assert not bool(analytic.strike_outcome(spec, hit, -v))  # backwards never scores


def test_library_json_round_trip_and_errors(tmp_path):
    config = get_config("quick")
    library = lib.synthetic_library(config, 6, jax.random.PRNGKey(0))  # as test_teach_zpdes
    assert library.s0.shape == (6, 4) and library.s_h.shape == (6, 4)
    lo, hi = config.sim.serve.speed_x
    assert np.all((-library.s0[:, 2] >= lo) & (-library.s0[:, 2] <= hi))
    assert float(library.expert_success.mean()) > 0.9  # strikes aimed at the goal
    path = lib.save_json(library, tmp_path / "skills.json")
    data = json.loads(path.read_text())
    assert set(data[0]) == {"s0", "s_h", "support", "expert_success"}
    back = lib.load_json(path)
    for a, b in zip(library, back):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    bad = [dict(data[0]), dict(data[1])]
    bad[1]["s_h"] = [0.0, 1.0, 2.0]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(lib.LibraryError, match=r"skill 1: field 's_h'"):
        lib.load_json(tmp_path / "bad.json")
    del bad[1]["s_h"]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(lib.LibraryError, match=r"skill 1: missing field 's_h'"):
        lib.load_json(tmp_path / "bad.json")
    bad[0]["expert_success"] = 1.5
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(lib.LibraryError, match=r"skill 0: field 'expert_success'"):
        lib.load_json(tmp_path / "bad.json")
