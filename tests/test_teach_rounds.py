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


def _step_puck(spec, p, v, dt, steps, end_wall=False, touched=None, met=None):
    """Brute force: tiny steps with exact damping per step, reflections with restitution
    off the side rims (and the coach-end wall with ``end_wall``; ``touched`` (steps + 1, ...)
    then records whether it has been touched; ``met`` (steps + 1, ...) whether the puck centre
    has come within ``spec.coach_reach`` of the coach's mallet, which it then passes through)."""
    p, v = p.copy(), v.copy()
    track = np.empty((steps + 1,) + p.shape)
    track[0] = p
    wall = np.zeros(p.shape[:-1], bool)
    mallet = np.zeros(p.shape[:-1], bool)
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
            wall = wall | out
        track[i + 1] = p
        if touched is not None:
            touched[i + 1] = wall
        if met is not None:
            mallet |= np.linalg.norm(p - spec.coach_xy, axis=-1) <= spec.coach_reach
            met[i + 1] = mallet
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


@pytest.mark.parametrize("goal", ["mid_table", "coach_end"])
def test_outcome_agrees_with_brute_force_rounds(goal):
    spec = analytic.table_spec(get_config("quick", [f"sim.goal={goal}"]).sim)
    rng = np.random.default_rng(1)
    n = 300
    serve = np.stack([-rng.uniform(0.5, 0.85, n), rng.uniform(-0.2, 0.2, n)], -1)
    hits = jax.vmap(analytic.serve_to_hit, (None, 0))(spec, jnp.asarray(serve))
    family = rng.integers(0, 3, n)  # direct and banked shots, with aiming noise
    aim = np.asarray(analytic.family_angles(spec, hits.position))[np.arange(n), family]
    aim = aim + rng.normal(0, 0.25, n)
    speed = rng.uniform(0.6, 2.0, n)
    strike = np.stack([speed * np.cos(aim), speed * np.sin(aim)], -1)
    ours = np.asarray(jax.vmap(analytic.round_outcome, (None, 0, 0))(
        spec, jnp.asarray(serve), jnp.asarray(strike)))
    dt = 2e-3
    t_left = spec.time_limit - np.asarray(hits.time)
    steps = int(np.ceil(t_left.max() / dt))
    touched, met = np.zeros((steps + 1, n), bool), np.zeros((steps + 1, n), bool)
    track = _step_puck(spec, np.asarray(hits.position, np.float64), strike, dt, steps, True,
                       touched, met)
    x, y = track[..., 0], track[..., 1]
    flush = spec.goal_hi[0] >= spec.end_x
    in_goal = ((x >= spec.goal_lo[0]) & (x <= spec.goal_hi[0]) & (y >= spec.goal_lo[1])
               & (y <= spec.goal_hi[1]) & (flush | ~touched) & ~met
               & (np.arange(steps + 1)[:, None] * dt <= t_left[None]))
    assert spec.coach_reach > 0 and met.any()  # the coach's mallet is on these paths
    brute = in_goal.any(0)
    assert 0.1 < brute.mean() < 0.9  # a mix of successes and failures
    assert (ours == brute).mean() >= 0.98
    # the family: the first side rim the brute-force puck comes within a step of before it
    # enters the goal
    entry = np.where(brute, in_goal.argmax(0), steps + 1)
    near = (np.abs(y) >= spec.wall_y - 5e-3) & (np.arange(steps + 1)[:, None] < entry[None])
    first = near.argmax(0)
    side = np.where(near.any(0), np.sign(y[first, np.arange(n)]), 0)
    brute_family = np.where(side == 0, 0, np.where(side > 0, 1, 2))
    paths = jax.vmap(analytic.trace, (None, 0, 0))(spec, hits.position, jnp.asarray(strike))
    both = brute & np.asarray(ours)
    assert (np.asarray(paths.family)[both] == brute_family[both]).mean() >= 0.98
    assert len(set(brute_family[both])) == 3  # all three families among the goals


def test_direct_and_bank_shots_score(spec):
    for vy in (-0.15, 0.0, 0.18):
        hit = analytic.serve_to_hit(spec, jnp.array([-0.7, vy]))
        for angle in (analytic.direct_angle(spec, hit.position),
                      analytic.bank_angle(spec, hit.position, 1.0),
                      analytic.bank_angle(spec, hit.position, -1.0)):
            v = 1.5 * jnp.array([jnp.cos(angle), jnp.sin(angle)])
            assert bool(analytic.strike_outcome(spec, hit, v))
            assert not bool(analytic.strike_outcome(spec, hit, -v))  # backwards never scores


def test_round_model_reads_the_table_once_and_aims_at_the_mirrored_goal():
    """``RoundModel.from_config`` is the ``sim`` section's table; its elastic bank angles aim
    at the goal centre's mirror image in the rim line (closed form), its true ones score off
    the rim of restitution e < 1 (the brute-force puck), and its outcome is the round's."""
    sim = get_config("quick").sim
    table = analytic.RoundModel.from_config(sim, 3)
    spec = table.spec
    assert spec == analytic.table_spec(sim, 3) and spec.restitution < 1
    hit = table.hit(jnp.array([-0.7, 0.1]))
    (x, y), (gx, gy), w = np.asarray(hit.position), analytic.goal_centre(spec), spec.wall_y
    elastic = np.asarray(table.family_angles(hit.position, elastic=True))
    np.testing.assert_allclose(elastic, [np.arctan2(gy - y, gx - x),
                                         np.arctan2(2 * w - gy - y, gx - x),
                                         np.arctan2(-2 * w - gy - y, gx - x)], atol=1e-6)
    for angle in np.asarray(table.family_angles(hit.position))[1:]:
        v = 1.5 * np.array([np.cos(angle), np.sin(angle)])
        track = _step_puck(spec, np.asarray(hit.position, np.float64), v, 1e-3, 1500)
        lo, hi = np.asarray(spec.goal_lo), np.asarray(spec.goal_hi)
        assert ((track >= lo) & (track <= hi)).all(-1).any()  # the brute-force puck scores
    serve, strike = jnp.array([-0.7, 0.1]), jnp.array([1.5, 0.2])
    assert bool(table.outcome(serve, strike)) == bool(analytic.round_outcome(spec, serve, strike))


def test_library_json_round_trip_and_errors(tmp_path):
    config = get_config("quick")
    library = lib.synthetic_library(config.sim, 6, jax.random.PRNGKey(0))  # as test_teach_zpdes
    assert library.s0.shape == (6, 4) and library.s_h.shape == (6, 4)
    lo, hi = config.sim.serve.speed_x
    assert np.all((-library.s0[:, 2] >= lo) & (-library.s0[:, 2] <= hi))
    assert float(library.expert_success.mean()) > 0.9  # strikes aimed at the goal
    spec = analytic.table_spec(config.sim)
    path = lib.save_json(library, tmp_path / "skills.json", spec)
    data = json.loads(path.read_text())
    assert set(data[0]) == {"s0", "s_h", "support", "expert_success", "family", "path"}
    for skill, family in zip(data, np.asarray(library.family)):
        assert skill["family"] == lib.FAMILIES[family]
        pts = np.asarray(skill["path"])  # hitting position, one bounce per bank, goal entry
        assert len(pts) == 2 + (family > 0)
        np.testing.assert_allclose(pts[0], skill["s_h"][:2], atol=1e-4)
        if family:  # the bounce is on the family's rim
            assert pts[1, 1] == pytest.approx((1 if family == 1 else -1) * spec.wall_y, abs=1e-4)
        assert spec.goal_lo[0] - 1e-4 <= pts[-1, 0] <= spec.goal_hi[0] + 1e-4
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
    bad = [dict(data[0], family="lob")]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(lib.LibraryError, match=r"skill 0: field 'family'='lob' must be one of "
                       "direct, bank_left, bank_right"):
        lib.load_json(tmp_path / "bad.json")


@pytest.mark.parametrize("goal", ["mid_table", "coach_end"])
def test_skills_executed_from_the_learners_contact_point_score(goal):
    """A skill's serve, family and speed, re-aimed from where a learner meets the served puck
    (its own hitting line, not the expert's), score in the analytic round model; the arrow's
    direction copied as it is (the expert's hit, elsewhere on the table) often does not."""
    config = get_config("quick", [f"sim.goal={goal}"])
    spec = analytic.table_spec(config.sim)
    library = lib.synthetic_library(config.sim, 15, jax.random.PRNGKey(0))
    # move the hitting states to the expert's reach (0.3 m in front of the learner's line)
    hits = jax.vmap(analytic.serve_to_hit, (None, 0))(
        spec._replace(hit_x=spec.hit_x + 0.3), library.s0[:, 2:])
    speed = jnp.linalg.norm(library.s_h[:, 2:], axis=-1)
    strike = analytic.family_strike(spec, hits.position, library.family, speed)
    library = library._replace(s_h=jnp.concatenate([hits.position, strike], -1))
    np.testing.assert_array_equal(lib.path_families(spec, library.s_h), library.family)
    executed = lib.learner_hitting_states(spec, library)
    np.testing.assert_allclose(executed[:, 0], spec.hit_x, atol=1e-5)
    outcome = jax.vmap(analytic.round_outcome, (None, 0, 0))(spec, library.s0[:, 2:],
                                                             executed[:, 2:])
    assert bool(outcome.all())
    copied = jax.vmap(analytic.round_outcome, (None, 0, 0))(spec, library.s0[:, 2:],
                                                            library.s_h[:, 2:])
    assert not bool(copied.all())
