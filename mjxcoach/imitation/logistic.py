"""Multinomial ridge logistic regression (the direct approach), fitted by L-BFGS in JAX.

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
import optax
import optax.tree_utils as otu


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
