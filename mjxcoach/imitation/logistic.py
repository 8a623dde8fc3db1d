"""Multinomial ridge logistic regression (the direct approach), fitted in JAX by L-BFGS
(:func:`fit`) or Newton's method (:func:`fit_newton`); :class:`Solver` picks one from the config.

Objective (the same minimiser as scikit-learn's ``LogisticRegression(C=1/ridge)`` with the
multinomial loss; the intercept is not penalised)::

    sum_n w_n * CE(softmax(x_n W + b), y_n) + ridge / 2 * |W|_F^2

It is minimised divided by ``sum_n w_n`` (better conditioned, same minimiser). ``fit`` is pure and
shape-static, so ``jax.vmap`` runs it over folds (sample weights) and ridge strengths at once.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import optax.tree_utils as otu

from mjxcoach.imitation.config import SOLVERS


class LogisticParams(NamedTuple):
    weights: jax.Array  # [D, K]
    bias: jax.Array  # [K]


class FitInfo(NamedTuple):
    num_iter: jax.Array
    grad_norm: jax.Array  # of the per-sample objective at the end
    loss: jax.Array


def logits(params: LogisticParams, x):
    return x @ params.weights + params.bias


def predict_proba(params: LogisticParams, x: jax.Array) -> jax.Array:
    """[..., D] -> [..., K] action probabilities."""
    return jax.nn.softmax(logits(params, x), -1)


def objective(params: LogisticParams, x, y, sample_weight, ridge):
    """Per-sample objective: (weighted cross-entropy + ridge/2 |W|^2) / sum(w). Returns a scalar.

    x [N, D], y [N] int class, sample_weight [N] >= 0, ridge scalar.
    """
    logp = jax.nn.log_softmax(logits(params, x), -1)
    ce = -jnp.take_along_axis(logp, y[:, None], -1)[:, 0]
    total = jnp.maximum(jnp.sum(sample_weight), 1e-12)
    return (jnp.sum(sample_weight * ce) + 0.5 * ridge * jnp.sum(params.weights**2)) / total


def fit(x: jax.Array, y: jax.Array, sample_weight: jax.Array, ridge: float | jax.Array,
        num_classes: int, max_iter: int = 300,
        tol: float = 1e-5) -> tuple[LogisticParams, FitInfo]:
    """L-BFGS (optax, zoom line search) from zero to ``|grad| < tol`` or ``max_iter``.

    x [N, D] float, y [N] int in 0..K-1, sample_weight [N], ridge scalar -> (params, FitInfo).
    Features are centred by their weighted mean (the free intercept absorbs the shift, so the
    minimiser is unchanged), which shortens the run.
    """
    D = x.shape[-1]
    total = jnp.maximum(jnp.sum(sample_weight), 1e-12)
    mean = sample_weight @ x / total
    xc = x - mean

    def fun(p):
        logp = jax.nn.log_softmax(xc @ p.weights + p.bias, -1)
        ce = -jnp.take_along_axis(logp, y[:, None], -1)[:, 0]
        pen = 0.5 * ridge * jnp.sum(p.weights**2)
        return (jnp.sum(sample_weight * ce) + pen) / total

    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(fun)
    p0 = LogisticParams(jnp.zeros((D, num_classes), x.dtype), jnp.zeros((num_classes,), x.dtype))

    def step(carry):
        params, state = carry
        value, grad = value_and_grad(params, state=state)
        updates, state = opt.update(grad, state, params, value=value, grad=grad, value_fn=fun)
        return optax.apply_updates(params, updates), state

    def keep_going(carry):
        _, state = carry
        count = otu.tree_get(state, "count")
        gnorm = otu.tree_norm(otu.tree_get(state, "grad"))
        return (count == 0) | ((count < max_iter) & (gnorm >= tol))

    v, state = jax.lax.while_loop(keep_going, step, (p0, opt.init(p0)))
    params = LogisticParams(v.weights, v.bias - mean @ v.weights)
    info = FitInfo(otu.tree_get(state, "count"), otu.tree_norm(otu.tree_get(state, "grad")),
                   otu.tree_get(state, "value"))
    return params, info


def fit_binary(x, y, sample_weight, ridge, num_iter: int = 10):
    """Binary ridge logistic regression by Newton's method (IRLS), ``num_iter`` steps from zero.

    P(y = 1 | x) = sigmoid(x beta + b); objective sum_n w_n CE_n + ridge/2 |beta|^2, i.e.
    scikit-learn's binary ``LogisticRegression(C=1/ridge)``. Used for the many small one-vs-rest
    fits of the feature selection (D <= 32), where a D x D Newton step is cheap and a fixed
    step count vmaps without waste. x [N, D], y [N] 0/1 -> (beta [D], b scalar).
    """
    N, D = x.shape
    xa = jnp.concatenate([x, jnp.ones((N, 1), x.dtype)], 1)
    reg = ridge * jnp.diag(jnp.concatenate([jnp.ones(D), jnp.zeros(1)]))
    yf = y.astype(x.dtype)

    def step(theta, _):
        p = jax.nn.sigmoid(xa @ theta)
        g = xa.T @ (sample_weight * (p - yf)) + reg @ theta
        h = (xa * (sample_weight * p * (1 - p))[:, None]).T @ xa + reg
        h = h + 1e-6 * jnp.eye(D + 1)
        return theta - jnp.linalg.solve(h, g), None

    theta, _ = jax.lax.scan(step, jnp.zeros(D + 1, x.dtype), None, length=num_iter)
    return theta[:D], theta[D]


_HIGHEST = jax.lax.Precision.HIGHEST


def fit_newton(x: jax.Array, y: jax.Array, sample_weight: jax.Array, ridge: float | jax.Array,
               num_classes: int, num_iter: int = 10) -> tuple[LogisticParams, FitInfo]:
    """Newton's method from zero, ``num_iter`` steps, the same minimiser as :func:`fit`.

    x [N, D] float, y [N] int in 0..K-1, sample_weight [N], ridge scalar -> (params, FitInfo).

    The objective is flat along adding one vector to every class's weights and bias, so the
    steps are taken in the sum-zero class subspace, ``theta = Q^T phi`` (``Q`` an orthonormal
    basis of the K-vectors that sum to zero): the ridge minimiser lies there (stationarity makes
    the weights sum to zero over classes) and the probabilities do not see the bias's shift.
    Each step solves with the (K-1)(D+1) Hessian, damped by 1e-5 of its mean diagonal (a
    float32 guard that changes the steps, not the minimiser), and takes the full step (from
    zero it reached a gradient norm near 1e-7 in 8 steps on the sweep's cohorts at ridges 0.1
    to 100, and on separable classes at ridge 1e-3). The logits and gradient are taken at full
    float32 precision (they set the minimiser), the Hessian at the default (it sets only the
    rate). Every fit runs the same steps: ``jax.vmap`` over folds and ridges runs them
    without a while loop and without copying ``x`` per fold. ``FitInfo.grad_norm`` is the
    per-sample objective's gradient norm at the end, in the subspace.
    """
    N, D = x.shape
    K = num_classes
    dtype = x.dtype
    total = jnp.maximum(jnp.sum(sample_weight), 1e-12)
    xa = jnp.concatenate([x, jnp.ones((N, 1), dtype)], 1)  # [N, D+1]
    onehot = jax.nn.one_hot(y, K, dtype=dtype)
    pen = ridge * jnp.concatenate([jnp.ones(D, dtype), jnp.zeros(1, dtype)])  # no bias penalty
    q = jnp.asarray(_sum_zero_basis(K), dtype)  # [K-1, K]
    M = (K - 1) * (D + 1)

    def probs(theta):  # theta [K, D+1] -> [N, K]
        return jax.nn.softmax(jnp.matmul(xa, theta.T, precision=_HIGHEST), -1)

    def gradient(theta, p):  # [K-1, D+1]
        r = sample_weight[:, None] * (p - onehot)
        return q @ ((jnp.matmul(r.T, xa, precision=_HIGHEST) + pen * theta) / total)

    def hessian(p):  # [M, M]: sum_n w (Q (diag p - p p^T) Q^T) kron x x^T + ridge, over total
        wp = sample_weight[:, None] * p
        diag = jnp.einsum("nk,nd,ne->kde", wp, xa, xa)
        u = p @ q.T  # [N, K-1]
        z = u[:, :, None] * xa[:, None, :]
        h = (jnp.einsum("ak,bk,kde->adbe", q, q, diag)
             - jnp.einsum("nad,nbe->adbe", sample_weight[:, None, None] * z, z))
        h = h.reshape(M, M) / total + jnp.diag(jnp.tile(pen, K - 1)) / total
        return h + (1e-5 * jnp.trace(h) / M) * jnp.eye(M, dtype=dtype)

    def step(phi, _):
        theta = q.T @ phi
        p = probs(theta)
        g = gradient(theta, p)
        delta = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(hessian(p)),
                                           g.reshape(-1)).reshape(K - 1, D + 1)
        return phi - delta, None

    phi, _ = jax.lax.scan(step, jnp.zeros((K - 1, D + 1), dtype), None, length=num_iter)
    theta = q.T @ phi
    grad_norm = jnp.linalg.norm(gradient(theta, probs(theta)))
    params = LogisticParams(theta[:, :D].T, theta[:, D])
    loss = objective(params, x, y, sample_weight, ridge)
    return params, FitInfo(jnp.asarray(num_iter, jnp.int32), grad_norm, loss)


def _sum_zero_basis(k: int):
    """[k-1, k] orthonormal rows spanning the k-vectors that sum to zero."""
    return np.linalg.qr(np.eye(k) - 1.0 / k)[0][:, : k - 1].T


def solver_name(solver: str) -> str:
    """``imitation.direct.solver`` -> the solver that runs: ``auto`` is ``newton`` where JAX's
    default backend is not the CPU (batched Hessians are large matrix products there) and
    ``lbfgs`` on the CPU; ``lbfgs`` and ``newton`` are themselves."""
    if solver not in SOLVERS:
        raise ValueError(f"imitation.direct.solver={solver!r}: must be one of "
                         f"{', '.join(SOLVERS)}")
    if solver == "auto":
        return "lbfgs" if jax.default_backend() == "cpu" else "newton"
    return solver


class Solver(NamedTuple):
    """How the direct model is fitted (``imitation.direct``): ``lbfgs`` (:func:`fit`, to
    ``|grad| < tol`` or ``max_iter`` iterations) or ``newton`` (:func:`fit_newton`,
    ``newton_iters`` steps). Hashable, so compiled fits are cached per solver."""

    name: str = "lbfgs"
    max_iter: int = 300
    tol: float = 1e-5
    newton_iters: int = 10

    @classmethod
    def from_config(cls, direct) -> Solver:
        """The solver ``imitation.direct`` names, ``auto`` resolved (:func:`solver_name`)."""
        return cls(solver_name(str(direct.solver)), int(direct.max_iter), float(direct.tol),
                   int(direct.newton_iters))

    def fit(self, x, y, sample_weight, ridge, num_classes) -> tuple[LogisticParams, FitInfo]:
        if self.name == "newton":
            return fit_newton(x, y, sample_weight, ridge, num_classes, self.newton_iters)
        return fit(x, y, sample_weight, ridge, num_classes, self.max_iter, self.tol)
