"""Arm constraints and velocity-level ATACOM, on a cheap kinematic arm (q += qd dt)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from mjxcoach import config as config_lib
from mjxcoach.rl import atacom
from mjxcoach.rl import constraints as cons

TOL = 1e-3  # stated tolerance: max violation (rad, m or m/s) of ATACOM rollouts


class KinematicArm(Env):
    """Stand-in for AirHockeyEnv's arm: action in [-1, 1]^3 x joint_vel_limits, q += qd dt."""

    def __init__(self, config):
        self.q0 = jnp.asarray(config.sim.expert.init_qpos, jnp.float32)
        self.qd_max = jnp.asarray(config.sim.expert.joint_vel_limits, jnp.float32)
        self.dt = config.sim.physics.control_dt

    def arm_q(self, ps):
        return ps[:3]

    def arm_qd(self, ps):
        return ps[3:]

    def reset(self, rng):
        q = self.q0 + 0.01 * jax.random.uniform(rng, (3,), minval=-1, maxval=1)
        ps = jnp.concatenate([q, jnp.zeros(3)])
        return State(ps, ps, jnp.zeros(()), jnp.zeros(()), {}, {"goal": jnp.zeros(())})

    def step(self, state, action):
        qd = jnp.clip(action, -1, 1) * self.qd_max
        ps = jnp.concatenate([state.pipeline_state[:3] + qd * self.dt, qd])
        return state.replace(pipeline_state=ps, obs=ps)

    @property
    def observation_size(self):
        return 6

    @property
    def action_size(self):
        return 3

    @property
    def backend(self):
        return "jax"


@pytest.fixture(scope="module")
def config():
    return config_lib.get_config("quick")


@pytest.fixture(scope="module")
def limits(config):
    return cons.from_config(config.sim, config.rl)


def test_constraint_values_by_hand(config, limits):
    # q = 0: every link along +x, mallet at base_x + sum(links) = -1.24025 + 1.17455 = -0.0657;
    # x_max line 0 - 0.04815 - 0.02 = -0.06815, so x_max is violated by 0.00245 m.
    c = np.asarray(cons.constraints(jnp.zeros(3), jnp.array([1.0, 0.0, 0.0]), limits))
    named = dict(zip(cons.NAMES, c))
    assert named["x_max"] == pytest.approx(-1.24025 + 1.17455 + 0.06815, abs=1e-5)
    assert named["x_min"] == pytest.approx(-0.8 + 0.06815 + 0.0657, abs=1e-5)
    assert named["y_max"] == pytest.approx(-(0.36 - 0.06815), abs=1e-6)
    assert named["q1_max"] == pytest.approx(-(2.967 - 0.05), abs=1e-6)
    assert named["qd1_max"] == pytest.approx(1.0 - 1.5708, abs=1e-6)
    # qd = (1, 0, 0) swings the whole 1.17455 m arm about the base: mallet speed 1.17455 m/s
    assert named["mallet_speed"] == pytest.approx(1.17455 - 3.0, abs=1e-5)
    assert float(cons.violation(jnp.zeros(3), jnp.zeros(3), limits)) == pytest.approx(
        0.00245, abs=1e-5)


def test_jacobians_match_finite_differences(limits):
    rng = np.random.default_rng(0)
    jac = jax.jit(cons.position_jacobian)
    speed = jax.jit(cons.mallet_speed)
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, 3)
        h = 1e-3
        fd = np.stack([(np.asarray(cons.position_constraints(jnp.asarray(q + h * e), limits))
                        - np.asarray(cons.position_constraints(jnp.asarray(q - h * e), limits)))
                       / (2 * h) for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(np.asarray(jac(jnp.asarray(q), limits)), fd, atol=2e-3)
        # mallet speed against the finite-difference mallet displacement along qd
        qd = rng.uniform(-1, 1, 3)
        x = lambda t, q=q, qd=qd: np.asarray(cons.mallet_position(jnp.asarray(q + t * qd), limits))
        v_fd = np.linalg.norm((x(h) - x(-h)) / (2 * h))
        assert float(speed(jnp.asarray(q), jnp.asarray(qd), limits)) == pytest.approx(
            v_fd, rel=2e-3)


def test_alpha_inverse_round_trip():
    s = jnp.array([1e-3, 0.01, 0.3, 2.0, 5.0])
    beta = jnp.float32(30.0)
    np.testing.assert_allclose(atacom.alpha(atacom.alpha_inverse(s, beta), beta), s, rtol=1e-4)


def _states(config, limits, n=8):
    rng = np.random.default_rng(1)
    q0 = np.asarray(config.sim.expert.init_qpos)
    qs = q0 + rng.uniform(-0.1, 0.1, (n, 3))
    beta = jnp.float32(config.rl.atacom.slack_beta)
    return [(jnp.asarray(q, jnp.float32), atacom.init_slack(jnp.asarray(q, jnp.float32), limits,
                                                            beta)) for q in qs]


def test_null_space_basis_orthonormal_and_spans(config, limits):
    a = atacom.params_from_config(config.rl)
    for q, mu in _states(config, limits):
        block, slope = atacom.joint_jacobian(q, limits), atacom.slack_slope(mu, a)
        basis = np.asarray(atacom.null_space_basis(block, slope), np.float64)
        np.testing.assert_allclose(basis.T @ basis, np.eye(3), atol=1e-5)
        # the null space from a float64 SVD (J_c has full row rank 10, so null dim 3)
        j64 = np.asarray(atacom.manifold_jacobian(q, mu, limits, a), np.float64)
        _, s, vt = np.linalg.svd(j64)
        assert s.min() > 1e-3
        null = vt[j64.shape[0]:].T
        np.testing.assert_allclose(basis @ basis.T, null @ null.T, atol=1e-4)
        np.testing.assert_allclose(j64 @ basis, 0.0, atol=1e-5)


def test_finite_values_and_gradients_at_rank_deficient_states(config, limits):
    a = atacom.params_from_config(config.rl)

    def f(q, mu, u):
        cmd = atacom.command(q, mu, u, limits, a)
        return jnp.sum(cmd.qd) + jnp.sum(cmd.mu_dot)

    grad = jax.jit(jax.grad(f, argnums=(0, 1, 2)))
    value = jax.jit(f)
    parts = jax.jit(lambda q, mu: (atacom.null_space_basis(atacom.joint_jacobian(q, limits),
                                                           atacom.slack_slope(mu, a)),
                                   atacom.manifold_jacobian(q, mu, limits, a)))
    cases = [
        # stretched arm (the mallet rows of J_q have rank 1), alpha'(mu) == 0 exactly
        (jnp.zeros(3), jnp.full((10,), -1e3, jnp.float32)),
        (jnp.array([0.0, 1.0, -1.0]), jnp.full((10,), -50.0, jnp.float32)),
        (jnp.asarray(config.sim.expert.init_qpos), jnp.zeros(10)),
    ]
    for q, mu in cases:
        u = jnp.array([0.3, -0.7, 1.0])
        basis, jac = (np.asarray(x) for x in parts(q, mu))
        assert np.isfinite(basis).all()
        np.testing.assert_allclose(basis.T @ basis, np.eye(3), atol=1e-4)
        np.testing.assert_allclose(jac @ basis, 0.0, atol=1e-4)
        assert np.isfinite(float(value(q, mu, u)))
        for g in grad(q, mu, u):
            assert np.isfinite(np.asarray(g)).all()
    # all-zero and rank-1 joint blocks (repeated zero singular values break an SVD's gradient)
    basis_grad = jax.jit(jax.jacfwd(lambda b: atacom.null_space_basis(b, jnp.full((10,), 1e-3))))
    for block in (jnp.zeros((10, 3)), jnp.ones((10, 3))):
        assert np.isfinite(np.asarray(basis_grad(block))).all()
    zero = jax.jit(atacom.null_space_basis)(jnp.zeros((10, 3)), jnp.ones(10))
    np.testing.assert_allclose(np.asarray(zero), np.eye(13)[:, :3], atol=1e-6)


def _rollout(env, limits, steps, num_envs, hold=25):
    """Random actions held for `hold` steps (so the arm drifts into the limits)."""

    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = env.reset(k_reset)
        acts = jax.random.uniform(k_act, (steps // hold, 3), minval=-1, maxval=1)
        acts = jnp.repeat(acts, hold, axis=0)

        def body(state, u):
            state = env.step(state, u)
            ps = state.pipeline_state
            v = cons.violation(env.arm_q(ps), env.arm_qd(ps), limits)
            return state, v

        _, viol = jax.lax.scan(body, state, acts)
        return viol

    return jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(0), num_envs))



def test_random_actions_stay_feasible_only_with_atacom(config, limits):
    base = KinematicArm(config)
    steps, n = 2000, 32
    with_atacom = np.asarray(_rollout(atacom.AtacomEnv(base, config), limits, steps, n))
    without = np.asarray(_rollout(base, limits, steps, n))
    assert with_atacom.max() < TOL, with_atacom.max()
    assert without.max() > 0.1
    assert (without.max(axis=1) > 0.05).mean() > 0.9  # nearly every env leaves the table


def test_lapack_free_pinv_and_basis_equal_numpy(config, limits):
    """The unrolled Woodbury pseudo-inverse and Gram-Schmidt basis equal float64 NumPy's
    J^T (J J^T + lambda I)^-1 and sign-fixed QR of B, at feasible and rank-deficient states
    (float32 against float64: 1e-5 of the largest entry where the Gram matrix is well
    conditioned, 5e-3 at the stretched arm with every slope at d_min, where the LU solve the
    unrolled Cholesky replaced was off by 1.7e-3)."""
    a = atacom.params_from_config(config.rl)
    cases = [(q, mu, 1e-5) for q, mu in _states(config, limits)] + [
        (jnp.zeros(3), jnp.full((10,), -1e3), 5e-3),
        (jnp.array([0.0, 1.0, -1.0]), jnp.full((10,), -50.0), 5e-3)]
    for q, mu, tol in cases:
        block, slope = atacom.joint_jacobian(q, limits), atacom.slack_slope(mu, a)
        j = np.asarray(atacom.manifold_jacobian(q, mu, limits, a), np.float64)
        lam = float(a.damping)
        want = j.T @ np.linalg.inv(j @ j.T + lam * np.eye(j.shape[0]))
        got = np.asarray(atacom.damped_pinv(block, slope, a.damping), np.float64)
        np.testing.assert_allclose(got, want, rtol=0, atol=tol * np.abs(want).max())
        b = np.concatenate([np.eye(3), -np.asarray(block, np.float64)
                            / np.asarray(slope, np.float64)[:, None]])
        qq, rr = np.linalg.qr(b)
        want_basis = qq * np.sign(np.diagonal(rr))[None, :]
        np.testing.assert_allclose(np.asarray(atacom.null_space_basis(block, slope)),
                                   want_basis, atol=2e-5)


def test_command_has_no_lapack_call(config, limits):
    """No LAPACK custom call in the compiled ATACOM command: jaxlib 0.10's batched CPU kernels
    deadlocked XLA's thread pool at ~1,000 envs (see mjxcoach.rl.atacom)."""
    a = atacom.params_from_config(config.rl)
    q, mu = _states(config, limits, 1)[0]
    f = jax.jit(jax.vmap(lambda q, mu, u: atacom.command(q, mu, u, limits, a).qd))
    hlo = f.lower(jnp.stack([q] * 4), jnp.stack([mu] * 4), jnp.zeros((4, 3))).as_text()
    assert "lapack" not in hlo.lower() and "custom_call" not in hlo
