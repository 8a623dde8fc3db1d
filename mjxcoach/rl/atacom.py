"""Velocity-level ATACOM: acting on the tangent space of the constraint manifold.

Every position constraint c_i(q) <= 0 gets a slack mu_i with ``c(q) + alpha(mu) = 0`` and
``alpha(mu) = softplus(beta mu) / beta > 0``, so staying on the manifold keeps c(q) < 0. In
normalised joint velocities v = qd / qd_max the manifold's Jacobian is

    J_c = [J_q diag(qd_max), diag(alpha'(mu))]            (m x (3 + m)),

and the command is  [v; mu_dot] = -J_c^+ K_c c~ + N (s u),  c~ = c(q) + alpha(mu),
with N an orthonormal basis of the null space of J_c, u in [-1, 1]^3 the policy's action and s
``rl.atacom.action_scale``. The whole command is then scaled down (same factor for v and mu_dot,
which keeps it tangent) to respect the joint velocity limits and the mallet speed bound.

Numerics: alpha'(mu) vanishes on the boundary, which would make J_c rank-deficient and its null
space contain pure-slack directions; J_c uses D = max(alpha'(mu), d_min) instead, so it always has
full row rank and its null space is exactly the column space of B = [I; -D^-1 A] (A = the joint
block). N is the Q of B's QR with diag(R) > 0: B^T B = I + A^T D^-2 A >= I, so R is never
singular, the basis is unique and smooth (Gram-Schmidt of B) and neither values nor gradients
can be NaN, also where J_q loses rank (stretched arm). No SVD. J_c^+ is the damped
pseudo-inverse J^T (J J^T + lambda I)^-1. Both are written out in jnp (unrolled Gram-Schmidt and
Cholesky) rather than with ``jnp.linalg.qr`` / ``solve``: on the CPU, jaxlib 0.10's batched LAPACK
kernels (geqrf, getrf) split large batches over XLA's thread pool and wait for the parts from
inside a pool worker, and with both in one step a vmap over ~1,000 envs or more deadlocked (every
thread parked on a futex); the small unrolled forms are also cheap on a GPU. Where alpha' < d_min
the small mismatch lets c~ grow and the K_c term removes it.
The slack mu lives in ``state.info["slack"]``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
from brax.envs.base import Env, State, Wrapper

from mjxcoach.rl import constraints as cons

NUM_JOINTS = 3
SLACK_EPS = 1e-4  # smallest slack given to a (numerically) active constraint at reset


class AtacomParams(NamedTuple):
    beta: jax.Array  # softplus sharpness
    gain: jax.Array  # K_c, 1/s
    damping: jax.Array  # lambda
    action_scale: jax.Array
    min_slope: jax.Array  # d_min: floor of alpha'(mu) in J_c


def params_from_config(rl_config) -> AtacomParams:
    a = rl_config.atacom
    f = lambda x: jnp.asarray(x, jnp.float32)
    return AtacomParams(f(a.slack_beta), f(a.gain), f(a.damping), f(a.action_scale),
                        f(a.min_slope))


def alpha(mu: jax.Array, beta: jax.Array) -> jax.Array:
    """Slack function alpha(mu) = softplus(beta mu) / beta, > 0 and smooth."""
    return jax.nn.softplus(beta * mu) / beta


def alpha_prime(mu: jax.Array, beta: jax.Array) -> jax.Array:
    return jax.nn.sigmoid(beta * mu)


def alpha_inverse(s: jax.Array, beta: jax.Array) -> jax.Array:
    """mu with alpha(mu) = s for s > 0 (clipped to SLACK_EPS), stable for large beta s."""
    s = jnp.maximum(s, SLACK_EPS)
    return s + jnp.log(-jnp.expm1(-beta * s)) / beta  # log(e^{bs} - 1) / b


def init_slack(q: jax.Array, p: cons.ArmConstraints, beta: jax.Array) -> jax.Array:
    """Slack putting (q, mu) on the manifold c(q) + alpha(mu) = 0 (q feasible)."""
    return alpha_inverse(-cons.position_constraints(q, p), beta)


def manifold_error(q, mu, p: cons.ArmConstraints, beta) -> jax.Array:
    """c~ = c(q) + alpha(mu), zero on the manifold."""
    return cons.position_constraints(q, p) + alpha(mu, beta)


def joint_jacobian(q, p: cons.ArmConstraints) -> jax.Array:
    """A = dc/dq diag(qd_max): the joint block of J_c in normalised velocities, (m, 3)."""
    return cons.position_jacobian(q, p) * p.qd_max[None, :]


def slack_slope(mu, a: AtacomParams) -> jax.Array:
    """D = max(alpha'(mu), d_min): the slack block of J_c (its diagonal), (m,)."""
    return jnp.maximum(alpha_prime(mu, a.beta), a.min_slope)


def manifold_jacobian(q, mu, p: cons.ArmConstraints, a: AtacomParams) -> jax.Array:
    """J_c = [A, diag(D)], shape (m, 3 + m)."""
    return jnp.concatenate([joint_jacobian(q, p), jnp.diag(slack_slope(mu, a))], axis=1)


def _cholesky_solve(s: jax.Array, rhs: jax.Array) -> jax.Array:
    """S^-1 rhs for a small SPD ``s`` (k, k), by an unrolled Cholesky (no LAPACK call)."""
    k = s.shape[0]
    low = [[None] * k for _ in range(k)]
    for j in range(k):
        low[j][j] = jnp.sqrt(s[j, j] - sum(low[j][i] ** 2 for i in range(j)))
        for r in range(j + 1, k):
            low[r][j] = (s[r, j] - sum(low[r][i] * low[j][i] for i in range(j))) / low[j][j]
    y = []
    for r in range(k):  # L y = rhs
        y.append((rhs[r] - sum(low[r][i] * y[i] for i in range(r))) / low[r][r])
    x = [None] * k
    for r in reversed(range(k)):  # L^T x = y
        x[r] = (y[r] - sum(low[i][r] * x[i] for i in range(r + 1, k))) / low[r][r]
    return jnp.stack(x)


def damped_pinv(joint_block: jax.Array, slope: jax.Array, damping) -> jax.Array:
    """J^T (J J^T + lambda I)^-1 for J = [A, diag(D)] (m, 3 + m): shape (3 + m, m), by an
    unrolled Cholesky of the (m, m) Gram matrix instead of a batched LAPACK solve (see the
    module docstring)."""
    jac = jnp.concatenate([joint_block, jnp.diag(slope)], axis=1)
    m = jac.shape[0]
    gram = jac @ jac.T + damping * jnp.eye(m, dtype=jac.dtype)
    return _cholesky_solve(gram, jac).T  # gram is symmetric


def null_space_basis(joint_block: jax.Array, slope: jax.Array) -> jax.Array:
    """Orthonormal basis (3 + m, 3) of the null space of [A, diag(D)] (D > 0).

    Columns of B = [I; -A / D] are in the null space and independent (top block I); their
    Gram-Schmidt orthonormalisation (twice, for float32 accuracy) is the Q of B's QR with
    diag(R) > 0, unique hence smooth, without a LAPACK call.
    """
    k = joint_block.shape[1]
    b = jnp.concatenate([jnp.eye(k, dtype=joint_block.dtype),
                         -joint_block / slope[:, None]], axis=0)
    cols = []
    for j in range(k):
        v = b[:, j]
        for _ in range(2):
            for c in cols:
                v = v - (c @ v) * c
        cols.append(v / jnp.sqrt(v @ v))  # |v| >= 1 / |B|: the top block keeps it away from 0
    return jnp.stack(cols, axis=1)


class AtacomCommand(NamedTuple):
    qd: jax.Array  # (3,) joint velocity command, rad/s, inside the velocity limits
    mu_dot: jax.Array  # (m,) slack velocity
    scale: jax.Array  # () factor (<= 1) applied to meet the velocity limits


def command(q, mu, u, p: cons.ArmConstraints, a: AtacomParams) -> AtacomCommand:
    """[qd; mu_dot] = -J_c^+ K_c c~ + N u, scaled into the velocity limits (one arm)."""
    joint_block, slope = joint_jacobian(q, p), slack_slope(mu, a)
    err = manifold_error(q, mu, p, a.beta)
    basis = null_space_basis(joint_block, slope)
    x_dot = (-damped_pinv(joint_block, slope, a.damping) @ (a.gain * err)
             + basis @ (a.action_scale * u))
    qd = x_dot[:NUM_JOINTS] * p.qd_max
    scale = cons.velocity_scale(q, qd, p)
    return AtacomCommand(qd * scale, x_dot[NUM_JOINTS:] * scale, scale)


class AtacomEnv(Wrapper):
    """A brax env whose action is the tangent coordinate u in [-1, 1]^3.

    The base env must take actions in [-1, 1]^action_size whose first 3 entries are the arm's
    joint velocity commands normalised by ``sim.expert.joint_vel_limits`` (any further entries,
    e.g. the hand, get 0), and expose ``arm_q(pipeline_state)`` and ``arm_qd(pipeline_state)``.
    ``config`` is the whole config (sections ``sim`` and ``rl``).
    """

    def __init__(self, env: Env, config: ml_collections.ConfigDict):
        super().__init__(env)
        self.limits = cons.from_config(config.sim, config.rl)
        self.params = params_from_config(config.rl)
        self.dt = float(config.sim.physics.control_dt)

    @property
    def action_size(self) -> int:
        return NUM_JOINTS

    def _arm(self, state: State):
        return self.env.arm_q(state.pipeline_state), self.env.arm_qd(state.pipeline_state)

    def reset(self, rng: jax.Array) -> State:
        return self._start(self.env.reset(rng))

    def reset_with_serve(self, rng: jax.Array, serve: jax.Array) -> State:
        return self._start(self.env.reset_with_serve(rng, serve))

    def _start(self, state: State) -> State:
        q, qd = self._arm(state)
        info = dict(state.info, slack=init_slack(q, self.limits, self.params.beta))
        metrics = {**state.metrics, **cons.violations(q, qd, self.limits),
                   "atacom_scale": jnp.ones(())}
        return state.replace(info=info, metrics=metrics)

    def step(self, state: State, action: jax.Array) -> State:
        q, _ = self._arm(state)
        mu = state.info["slack"]
        u = jnp.clip(action, -1.0, 1.0)
        cmd = command(q, mu, u, self.limits, self.params)
        base = jnp.clip(cmd.qd / self.limits.qd_max, -1.0, 1.0)
        pad = self.env.action_size - NUM_JOINTS
        if pad:
            base = jnp.concatenate([base, jnp.zeros((pad,), base.dtype)])
        nstate = self.env.step(state, base)
        q1, qd1 = self._arm(nstate)
        info = dict(nstate.info, slack=mu + cmd.mu_dot * self.dt)
        metrics = {**state.metrics, **nstate.metrics,  # keep keys outer wrappers added
                   **cons.violations(q1, qd1, self.limits), "atacom_scale": cmd.scale}
        return nstate.replace(info=info, metrics=metrics)


class ConstraintMonitor(Wrapper):
    """Adds ``metrics["violation"]`` to a base env without changing its actions (no ATACOM)."""

    def __init__(self, env: Env, config: ml_collections.ConfigDict):
        super().__init__(env)
        self.limits = cons.from_config(config.sim, config.rl)

    def _violations(self, state: State) -> dict:
        ps = state.pipeline_state
        return cons.violations(self.env.arm_q(ps), self.env.arm_qd(ps), self.limits)

    def reset(self, rng: jax.Array) -> State:
        return self._start(self.env.reset(rng))

    def reset_with_serve(self, rng: jax.Array, serve: jax.Array) -> State:
        return self._start(self.env.reset_with_serve(rng, serve))

    def _start(self, state: State) -> State:
        return state.replace(metrics={**state.metrics, **self._violations(state)})

    def step(self, state: State, action: jax.Array) -> State:
        nstate = self.env.step(state, action)
        metrics = {**state.metrics, **nstate.metrics, **self._violations(nstate)}
        return nstate.replace(metrics=metrics)


def build_env(config: ml_collections.ConfigDict) -> Env:
    """The expert's env (no auto-reset): ``AirHockeyEnv`` under ATACOM
    (``rl.atacom.enabled``), or only monitored (:class:`ConstraintMonitor`)."""
    from mjxcoach.sim import AirHockeyEnv  # noqa: PLC0415

    base = AirHockeyEnv(config.sim)
    if config.rl.atacom.enabled:
        return AtacomEnv(base, config)
    return ConstraintMonitor(base, config)
