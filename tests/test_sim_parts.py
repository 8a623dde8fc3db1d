"""Sim pieces without an MJX compilation: serves, partition bins, tracking, striker maths,
rendering, and the sim-specific config errors."""

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxcoach.config import ConfigError, get_config
from mjxcoach.sim import arm, build_mjcf, mjcf, render, scripted, serves, tracking


@pytest.fixture(scope="module")
def config():
    return get_config("quick").sim


def test_sample_serves_in_range(config):
    s = np.asarray(serves.sample_serves(jax.random.PRNGKey(0), 2000, config))
    assert s.shape == (2000, 2)
    lo, hi = config.serve.speed_x
    assert ((-s[:, 0] >= lo) & (-s[:, 0] <= hi)).all()  # toward the learner
    assert ((s[:, 1] >= config.serve.vy[0]) & (s[:, 1] <= config.serve.vy[1])).all()
    # uniform: the mean speed sits mid-range (std of the mean ~ 0.1 / sqrt(2000) = 0.002)
    assert abs(-s[:, 0].mean() - (lo + hi) / 2) < 0.01
    s0 = np.asarray(serves.serve_state(s[:3], config))
    np.testing.assert_allclose(s0[:, 0], config.table.length / 2 - 0.7)
    np.testing.assert_allclose(s0[:, 1], 0.0)
    np.testing.assert_allclose(s0[:, 2:], s[:3])


def test_partition_bins_tile_the_serve_range(config):
    bins = np.asarray(serves.partition_bins(config))
    assert bins.shape == (16, 2, 2)
    area = np.prod(bins[:, :, 1] - bins[:, :, 0], axis=1)
    total = np.diff(config.serve.speed_x)[0] * np.diff(config.serve.vy)[0]
    np.testing.assert_allclose(area.sum(), total, rtol=1e-5)  # cover the range ...
    # ... and every serve of a fine grid lies in a bin: with the areas summing to the range's,
    # the bins cannot overlap
    grid = np.asarray(serves.serve_grid(13, 11, config))
    sp, vy = -grid[:, 0:1] + 1e-7, grid[:, 1:2] + 1e-7
    inside = ((sp >= bins[:, 0, 0]) & (sp < bins[:, 0, 1]) | np.isclose(sp, bins[:, 0, 1])) & (
        (vy >= bins[:, 1, 0]) & (vy < bins[:, 1, 1]) | np.isclose(vy, bins[:, 1, 1]))
    assert (inside.sum(1) >= 1).all()
    keys = jax.random.split(jax.random.PRNGKey(1), 16)
    drawn = jax.vmap(lambda k, i: serves.sample_in_bin(k, i, config))(keys, jnp.arange(16))
    np.testing.assert_array_equal(np.asarray(serves.bin_of_serve(drawn, config)), np.arange(16))


def test_tracking_holds_frames_with_latency_and_noise():
    c = get_config("quick", ["sim.tracking.enabled=true"]).sim
    times = jnp.arange(1, 11) * 0.002  # one control period of substeps, 2..20 ms
    states = jnp.stack([times, -times, jnp.ones(10), jnp.zeros(10)], -1)  # x = t, y = -t
    t_now = jnp.float32(0.02)
    # the latest 240 Hz frame at or before t - latency = 10 ms is 2/240 s = 8.33 ms; the latest
    # substep at or before it is the one at 8 ms
    frame = 8e-3
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    many = jax.vmap(lambda k: tracking.observe(k, times, states, t_now, jnp.zeros(4), c))(keys)
    assert many.shape == (4000, 4)
    np.testing.assert_allclose(np.asarray(many[:, :2]).mean(0), [frame, -frame], atol=2e-4)
    np.testing.assert_allclose(np.asarray(many[:, :2]).std(0), c.tracking.noise_std, rtol=0.05)
    np.testing.assert_allclose(np.asarray(many[:, 2:]), [[1.0, 0.0]] * 4000)  # velocity held
    # nothing old enough in the history: the previous observation is held
    held = tracking.observe(jax.random.PRNGKey(0), times + 1.0, states, t_now,
                            jnp.full(4, 7.0), c)
    np.testing.assert_allclose(np.asarray(held), 7.0)


def test_predict_crossing_matches_c_mujoco(config):
    # the striker's puck model against the simulator: a free puck with one side-rim bounce
    m = mujoco.MjModel.from_xml_string(build_mjcf(get_config("quick",
                                                             ["sim.expert.enabled=false"]).sim))
    d = mujoco.MjData(m)
    d.qpos[:2] = [0.1, 0.0]
    d.qvel[:2] = [-0.6, 0.45]
    hit_x = -0.55
    t_pred, s_pred = scripted.predict_crossing(jnp.array([0.1, 0.0, -0.6, 0.45]), hit_x, config)
    while d.qpos[0] > hit_x:
        mujoco.mj_step(m, d)
    assert float(t_pred) == pytest.approx(d.time, abs=0.01)
    np.testing.assert_allclose(np.asarray(s_pred[1]), d.qpos[1], atol=0.01)  # after the bounce
    np.testing.assert_allclose(np.asarray(s_pred[2:]), d.qvel[:2], atol=0.03)
    assert d.qvel[1] < 0  # it did bounce


def test_arm_pinv_matches_numpy_without_lapack():
    """The striker's closed-form pseudo-inverse equals NumPy's SVD one (same rtol cut) on full-
    rank, rank-one, nearly rank-one and zero Jacobians, and lowers to no LAPACK call."""
    rng = np.random.default_rng(3)
    jacs = rng.normal(size=(64, 2, 3))
    jacs[16:32, 1] = jacs[16:32, 0] * rng.normal(size=(16, 1))  # rank one
    jacs[32:48, 1] = jacs[32:48, 0] * 0.5 + 1e-6 * rng.normal(size=(16, 3))  # below the cut
    jacs[48:56, 1] = jacs[48:56, 0] * 0.5 + 1e-2 * rng.normal(size=(8, 3))  # above the cut
    jacs[56:] = 0.0
    f = jax.jit(jax.vmap(lambda j: arm.pinv(j, rtol=1e-3)))
    got = np.asarray(f(jnp.asarray(jacs, jnp.float32)))
    want = np.linalg.pinv(jacs, rcond=1e-3)
    scale = np.maximum(1.0, np.abs(want).max(axis=(1, 2), keepdims=True))
    np.testing.assert_allclose(got / scale, want / scale, atol=2e-4)
    hlo = f.lower(jnp.zeros((4, 2, 3))).as_text()
    assert "lapack" not in hlo.lower() and "custom_call" not in hlo


def test_strike_plan_hits_the_target_under_the_impact_model(config):
    # closed form: v' = v + (1 + e)(s - v.n) n with the planned n, s must give the target
    v = jnp.array([-0.7, 0.1])
    target = 1.5 * scripted.aim_at_goal(jnp.array([-0.55, 0.05]), config)
    delta = target - v
    n = delta / jnp.linalg.norm(delta)
    s = jnp.linalg.norm(delta) / (1 + config.table.mallet_restitution) + v @ n
    after = v + (1 + config.table.mallet_restitution) * (s - v @ n) * n
    np.testing.assert_allclose(np.asarray(after), np.asarray(target), atol=1e-6)
    # a bank off either rim passes through the goal centre after the (inelastic) bounce:
    # followed by the analytic flight (exact reflections with the rim restitution)
    from mjxcoach.sim import analytic

    spec = analytic.table_spec(config)
    start = jnp.array([-0.5, 0.05])
    for bank in (1, -1):
        d = scripted.aim_at_goal(start, config, bank=bank)
        assert float(d[1]) * bank > 0
        sigma = (config.goal.center[0] - start[0]) / d[0]  # reach x = the goal centre's x
        p, v = analytic.fly(spec, start, d, sigma)
        np.testing.assert_allclose(np.asarray(p), config.goal.center, atol=1e-5)
        assert float(v[1]) * bank < 0  # it came back off the rim


def test_render_writes_picture_and_gif(config, tmp_path):
    import matplotlib.pyplot as plt

    from mjxcoach.io.figures import save_figure

    ax = render.render_state(config, [0.1, 0.0], arm_q=config.expert.init_qpos,
                             hand_xy=[-0.6, 0.1])
    render.draw_arrow(ax, [0.1, 0.0], [-0.6, 0.1], "tab:blue")
    out = save_figure(ax.figure, tmp_path / "t.png")
    assert out.stat().st_size > 1000
    plt.close("all")
    frames = {"puck": np.linspace([0.1, 0.0], [-0.5, 0.2], 6),
              "arm_q": np.tile(config.expert.init_qpos, (6, 1))}
    gif = render.render_rollout_gif(config, frames, tmp_path / "r.gif")
    from PIL import Image

    assert Image.open(gif).n_frames == 6


@pytest.mark.parametrize("override, field", [
    ("sim.physics.condim=2", "sim.physics.condim"),
    ("sim.physics.contact_time_s=0.001", "sim.physics.contact_time_s"),
    ("sim.hand.mass=0.0", "sim.hand.mass"),
    ("sim.table.puck_radius=-0.01", "sim.table.puck_radius"),
    ("sim.goal.size=(0.0, 0.1)", "sim.goal.size"),
    ("sim.goal.center=(0.0, 0.35)", "sim.goal.center"),
    ("sim.serve.speed_x=(0.9, 0.5)", "sim.serve.speed_x"),
    ("sim.serve.distance_from_coach_end=2.0", "sim.serve.distance_from_coach_end"),
    ("sim.expert.init_qpos=(3.5, 0.0, 0.0)", "sim.expert.init_qpos"),
    ("sim.expert.link_lengths=(0.4, 0.0, 0.3)", "sim.expert.link_lengths"),
    ("sim.physics.max_time_s=0.0", "sim.physics.max_time_s"),
    ("sim.hand.max_x=0.8", "sim.hand.max_x"),
    ("sim.coach.mallet_y=0.35", "sim.coach.mallet_y"),
    ("sim.coach.mallet_from_coach_end=0.4", "sim.coach.mallet_from_coach_end"),  # over the goal
    ("sim.coach.mallet_from_coach_end=0.65", "sim.coach.mallet_from_coach_end"),  # at the serve
])
def test_sim_specific_bad_values_name_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.") + ".*(must|both)"):
        get_config("quick", [override])


def test_tracking_latency_must_fit_a_control_period():
    with pytest.raises(ConfigError, match=r"sim\.tracking\.latency_s"):
        get_config("quick", ["sim.tracking.enabled=true", "sim.tracking.latency_s=0.05"])


def test_ahc_table_and_mid_table_goal_build(config):
    for over in (["sim.table=ahc", "sim.hand.enabled=true"], ["sim.goal=mid_table"],
                 ["sim.goal=coach_end"]):
        c = get_config("quick", over).sim
        m = mujoco.MjModel.from_xml_string(build_mjcf(c))
        rim = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "rim_coach")
        assert m.geom_pos[rim][0] == pytest.approx(c.table.length / 2)
        # the coach's mallet: behind a mid-table goal, beside one at the end wall
        x, y = m.geom_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, mjcf.COACH_MALLET)][:2]
        (gx, gy), (sx, sy) = c.goal.center, c.goal.size
        r = c.table.mallet_radius
        assert x - r >= gx + sx / 2 or abs(y - gy) >= sy / 2 + r, over
    k, b = mjcf.contact_solref(0.8, 0.014)
    assert k < 0 and b < 0


def test_batched_together_keeps_values_and_batches_every_leaf_under_vmap():
    from mjxcoach.sim.env import batched_together

    tree = {"f": jnp.array([np.nan, -0.0, -np.inf, 1.5]), "i": jnp.arange(3),
            "b": jnp.ones(2, bool), "key": jax.random.key(0), "n": 7, "empty": jnp.zeros((0, 2))}
    out = batched_together(tree)
    np.testing.assert_array_equal(np.signbit(out["f"]), np.signbit(tree["f"]))  # -0.0 kept
    for name in ("f", "i", "b", "empty"):
        np.testing.assert_array_equal(out[name], tree[name])
        assert out[name].dtype == tree[name].dtype
    assert out["n"] == 7 and jax.random.key_data(out["key"]).tolist() == jax.random.key_data(
        tree["key"]).tolist()
    # under vmap, a leaf that does not depend on the mapped input is batched once tied to one
    # that does (vmap refuses an unmapped out_axes for it)
    xs = jnp.arange(4.0)
    free = jax.vmap(lambda x: (x, jnp.zeros(3)), out_axes=(0, None))(xs)
    assert free[1].shape == (3,)
    with pytest.raises(ValueError, match="out_axes"):
        jax.vmap(lambda x: batched_together((x, jnp.zeros(3))), out_axes=(0, None))(xs)


def test_warp_loop_equals_the_early_stopping_loop_under_nested_vmap():
    """scan_until's form for a carry holding Warp data (an unbatched predicate, stopped members
    frozen) gives the batched while-loop's carry and outputs and a fixed-length scan's, members
    stopping at different steps under two nested vmaps, even for a body that would go on
    changing a stopped carry; and its loop predicate and counter stay unbatched (what keeps
    Warp's shared buffers free of a batch axis), where the batched loop's do not."""
    from mjxcoach.sim.env import _frozen_loop, scan_until

    def body(carry, _):  # counts up by its rate; stops past 10; keeps moving if not stopped
        x, rate = carry
        return (x + rate, rate), {"x": x + rate, "twice": 2 * x}

    def stop(carry):
        return carry[0] > 10

    def fixed(rate):  # brute force: every step of the time limit, stopped members frozen
        def step(c, _):
            new, out = body(c, None)
            done = stop(c)
            return (jax.tree.map(lambda a, b: jnp.where(done, a, b), c, new),
                    jax.tree.map(lambda o: jnp.where(done, 0 * o, o), out))
        return jax.lax.scan(step, (jnp.float32(0.0), rate), None, length=16)

    def warp_form(rate, outputs=True):
        b = body if outputs else (lambda c, _: (body(c, _)[0], None))
        carry = (jnp.float32(0.0), rate)
        shapes = jax.eval_shape(b, carry, None)[1]
        buffers = jax.tree.map(lambda s: jnp.zeros((16, *s.shape), s.dtype), shapes)
        return _frozen_loop(b, carry, buffers, 16, stop)

    rates = jnp.array([[1.0, 3.0, 0.5], [20.0, 2.0, 4.0]])
    nested = lambda f: jax.vmap(jax.vmap(f))  # noqa: E731
    want = nested(lambda r: scan_until(body, (jnp.float32(0.0), r), 16, stop))(rates)
    chex.assert_trees_all_close(nested(warp_form)(rates), want)
    chex.assert_trees_all_close(nested(fixed)(rates), want)
    carry, none = nested(lambda r: warp_form(r, outputs=False))(rates)
    chex.assert_trees_all_close(carry, want[0])
    assert none is None
    # stopped once past 10, or at the time limit (16 steps of 0.5)
    np.testing.assert_array_equal(want[0][0], [[11.0, 12.0, 8.0], [20.0, 12.0, 12.0]])

    def loop_shapes(f):  # the while loop's predicate and counter shapes under the vmaps
        (eqn,) = [e for e in jax.make_jaxpr(nested(f))(rates).eqns
                  if e.primitive.name == "while"]
        return eqn.params["cond_jaxpr"].out_avals[0].shape, eqn.invars[
            eqn.params["cond_nconsts"] + eqn.params["body_nconsts"]].aval.shape

    assert loop_shapes(warp_form) == ((), ())
    assert loop_shapes(lambda r: scan_until(body, (jnp.float32(0.0), r), 16, stop)) != ((), ())


def _farthest_past_a_rim(c, speed, angles, seconds=0.25):
    """C MuJoCo (MJX agrees on a rim bounce: test_sim_env): the puck thrown from the table's
    centre at ``speed`` toward each rim at each incidence angle (degrees from the rim line);
    the largest distance its centre ever gets past a rim (< 0: it stayed on the table)."""
    import math

    m = mujoco.MjModel.from_xml_string(build_mjcf(c))
    ix, iy = m.joint("puck_x").qposadr[0], m.joint("puck_y").qposadr[0]
    dx, dy = m.joint("puck_x").dofadr[0], m.joint("puck_y").dofadr[0]
    half = np.array([c.table.length / 2, c.table.width / 2])
    worst = -np.inf
    for normal in ((-1, 0), (1, 0), (0, 1), (0, -1)):
        along = (normal[1], -normal[0])
        for angle in np.radians(angles):
            d = mujoco.MjData(m)
            d.qvel[[dx, dy]] = speed * (math.sin(angle) * np.array(normal)
                                        + math.cos(angle) * np.array(along))
            for _ in range(round(seconds / c.physics.dt)):
                mujoco.mj_step(m, d)
                worst = max(worst, (np.abs(d.qpos[[ix, iy]]) - half).max())
    return worst


@pytest.mark.parametrize("over", [[], ["sim.physics.contact_time_s=0.01"],
                                  ["sim.table.rim_restitution=1.0"],
                                  ["sim.table.rim_restitution=0.05"]])
def test_the_rim_holds_the_fastest_accepted_puck_from_every_angle(over):
    from mjxcoach.sim import config as sim_config

    # the coach's mallet off: every throw meets its rim (the mallet would stop some first)
    c = get_config("quick", [*over, "sim.expert.enabled=false", "sim.coach.enabled=false"]).sim
    limit = sim_config.rim_speed_limit(c)
    # at the bound, from 4 rims x 30 angles (corners included), the centre stays on the table
    assert _farthest_past_a_rim(c, limit, np.linspace(3, 90, 30)) < 0
    # and the bound is tight: 10 % faster, head-on, the centre crosses the rim
    assert _farthest_past_a_rim(c, 1.1 * limit, [90.0]) > 0


def test_peak_overlap_is_the_closed_form_as_dt_shrinks():
    import math

    k, b = mjcf.contact_solref(0.8, 0.014)
    w0, zeta = math.sqrt(-k), -b / (2 * math.sqrt(-k))
    wd = w0 * math.sqrt(1 - zeta**2)
    t = math.atan2(wd, zeta * w0) / wd  # the overlap's velocity first vanishes
    closed = math.exp(-zeta * w0 * t) * math.sin(wd * t) / wd
    fine = mjcf.peak_overlap_per_speed(0.8, 0.014, 0.014 / 1000)
    assert fine == pytest.approx(0.99 ** -0.5 * closed, rel=2e-3)  # impedance 0.99: k, b x 0.99
    assert mjcf.peak_overlap_per_speed(0.8, 0.014, 0.002) > fine  # Euler overshoots


@pytest.mark.parametrize("over, field", [
    (["sim.serve.speed_x=(0.5, 8.0)"], "sim.serve.speed_x"),
    (["sim.hand.enabled=true", "sim.hand.max_speed=4.5"], "sim.hand.max_speed"),
    (["sim.expert.joint_vel_limits=(2.0, 2.0, 2.0)"], "sim.expert.joint_vel_limits"),
    (["sim.physics.contact_time_s=0.03"], "sim.expert.joint_vel_limits"),
])
def test_a_puck_faster_than_the_rim_holds_is_refused(over, field):
    from mjxcoach.sim import config as sim_config

    with pytest.raises(ConfigError, match=field.replace(".", r"\.") + r"=.*leave the table"):
        get_config("quick", over)
    # what the defaults allow is within the bound (the strike: V + e (V + v_serve))
    c = get_config("quick").sim
    serve, strike = sim_config.fastest_puck(c)
    assert serve < strike <= sim_config.rim_speed_limit(c)
    v = sim_config.mallet_speed_limit(c)
    assert strike == pytest.approx(v + c.table.mallet_restitution * (v + serve))


def test_a_struck_puck_off_the_coach_mallet_cannot_score(config):
    """sim.rules: a struck puck that touches the coach's mallet can no longer score (a rebound
    off the robot is not a repel); an unstruck one is not marked; without the touch the same
    puck in the goal scores."""
    from mjxcoach.sim import rules

    g = rules.geometry(config)
    (cx, cy), (gx, gy) = g.coach_xy, g.goal_center
    on_mallet = np.array([cx - g.touch_dist, cy, 1.0, 0.0])
    in_goal = np.array([gx, gy, -1.0, 0.0])
    fresh = rules.fresh_books(np)
    struck = fresh._replace(n_touches=np.int32(1))
    assert not rules.substep(fresh, on_mallet, None, g, np).coach_mallet
    after = rules.substep(struck, on_mallet, None, g, np)
    assert after.coach_mallet and not after.end_wall
    assert not rules.substep(after, in_goal, None, g, np).goal
    assert rules.substep(struck, in_goal, None, g, np).goal


def test_the_coach_mallet_blocks_a_bank_into_a_goal_beside_it_in_c_mujoco_and_analytically():
    """With the goal at the coach end wall the coach's mallet stands beside it (sim.goal=
    coach_end): a bank off the +y rim that would come down past the mallet into the goal meets
    it and does not score, in C MuJoCo (mjxcoach.sim.live) and in the analytic round model; a
    steeper bank clear of it scores with the mallet or without."""
    import math

    from mjxcoach.sim import analytic
    from mjxcoach.sim.live import LiveRound
    from mjxcoach.teach.mjx_rounds import learner_sim_config

    start = np.array([-0.55, 0.0])  # on the learner's hitting line
    angles = {22.6: False, 22.8: False, 23.0: False, 24.0: True}  # degrees: scores with it?
    for coach in (True, False):
        c = learner_sim_config(get_config(
            "quick", ["sim.goal=coach_end", f"sim.coach.enabled={str(coach).lower()}"]).sim)
        live, spec = LiveRound(c), analytic.table_spec(c)
        for angle, with_mallet in angles.items():
            v = 1.5 * np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))])
            live.reset_with_puck(np.r_[start, v])
            live.books = live.books._replace(n_touches=np.int32(1))  # just struck
            while not live.step(np.zeros(2)):
                pass
            path = analytic.trace(spec, jnp.asarray(start), jnp.asarray(v))
            expected = with_mallet or not coach
            assert live.goal == expected and bool(live.books.coach_mallet) == (not expected), (
                coach, angle)
            assert bool(jnp.isfinite(path.entry_sigma)) == expected, (coach, angle)
            assert int(path.family) == (1 if expected else -1)  # off the +y rim
