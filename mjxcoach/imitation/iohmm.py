"""Action-conditioned HMM of the indirect approach: one K x K transition matrix per action.

Generative model (A actions, K states, the 4 child channels as observations)::

    z_0 ~ initial,   z_t ~ transitions[a_t][z_{t-1}, :]  (t >= 1),   x_t ~ emission(z_t)

so the joint (teacher or robot) action of second ``t`` moves the hidden state that the child's
response in the same second reveals. Emissions: ``bernoulli`` (default; the 4 channels are
independent Bernoulli given the state, 4 K parameters) or ``categorical`` (one categorical over the
2^4 = 16 channel patterns, 15 K parameters; with one action this is hmmlearn's CategoricalHMM).

Inference functions are dynamax-style free functions over log-likelihoods, scans inside:
:func:`hmm_filter`, :func:`hmm_smoother`, :func:`hmm_viterbi`. They take per-step log transition
matrices ``[T, K, K]`` (row ``t`` moves ``z_{t-1}`` to ``z_t``; row 0 unused) and a mask: masked
(padding) seconds get an identity transition and zero log-likelihood, so they change nothing.
EM (Baum-Welch) takes log-likelihoods and returns log posteriors; restarts are vmapped, each
stopped on convergence (:data:`EM_TOL`).

The forward and backward passes run either as ``lax.scan`` over the seconds (T sequential
steps, in probabilities normalised each second, Rabiner's scaling, with each second's
likelihoods taken relative to their largest: a step is a [K] x [K, K] product, no exp or log)
or, with ``parallel=True``, as ``lax.associative_scan`` over the per-second transition
matrices in log space (log2 T steps, K times the arithmetic): the same posteriors to float32
rounding. The parallel form pays where the sequential steps' latency bounds EM (a small batch on
a GPU); where the batch's arithmetic does (a CPU, or a GPU running many cohorts at once) the
sequential pass, doing less work, is faster. ``imitation.indirect.scan`` chooses
(:func:`parallel_scan`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from mjxcoach.imitation.config import SCANS

_NEG = -1e30  # log(0) that keeps arithmetic finite


def _log(p):
    """log of probabilities floored at 1e-30, so that arithmetic stays finite."""
    return jnp.log(jnp.maximum(p, 1e-30))


class HMMParams(NamedTuple):
    """All three in probabilities, as hmmlearn's ``startprob_``, ``transmat_`` (one per action)
    and ``emissionprob_``; inference works with their logs (:attr:`log_initial`,
    :attr:`log_transitions`, floored at 1e-30 so that arithmetic stays finite)."""

    initial: jax.Array  # [K], sums to 1
    transitions: jax.Array  # [A, K, K]: transitions[a, i, j] = p(z_t = j | z_{t-1} = i, a_t = a)
    emission: jax.Array  # bernoulli: [K, C] P(channel on); categorical: [K, 2^C] probabilities

    @property
    def log_initial(self) -> jax.Array:
        return _log(self.initial)

    @property
    def log_transitions(self) -> jax.Array:
        return _log(self.transitions)


class Posterior(NamedTuple):
    log_marginal: jax.Array  # scalar log p(x_{0:T-1} | a)
    filtered: jax.Array  # [T, K] log p(z_t | x_{0:t})
    smoothed: jax.Array  # [T, K] log p(z_t | x_{0:T-1})
    transitions: jax.Array  # [T, K, K] p(z_{t-1}=i, z_t=j | all), zero at t=0 and padding


def step_transitions(log_transitions, action, mask):
    """[A, K, K], [T] int, [T] bool -> [T, K, K] per-step log transitions (identity on padding)."""
    K = log_transitions.shape[-1]
    eye = jnp.where(jnp.eye(K, dtype=bool), 0.0, _NEG)
    return jnp.where(mask[:, None, None], log_transitions[action], eye)


def emission_log_likelihoods(emission, observations, kind: str = "bernoulli"):
    """[K, ...] emission, [T, C] 0/1 observations -> [T, K] log p(x_t | z_t = k)."""
    if kind == "bernoulli":
        p = jnp.clip(emission, 1e-6, 1 - 1e-6)
        return observations @ jnp.log(p).T + (1 - observations) @ jnp.log1p(-p).T
    pattern = pattern_index(observations)
    return _log(emission)[:, pattern].T


def pattern_index(observations):
    """[T, C] 0/1 -> [T] int in 0..2^C-1 (channel c is bit c)."""
    C = observations.shape[-1]
    return (observations.astype(jnp.int32) * (2 ** jnp.arange(C))).sum(-1)


def hmm_filter(log_initial, log_trans_t, log_likelihoods, mask=None, parallel: bool = False):
    """Forward pass -> (log_marginal, filtered [T, K] log probs, log normalisers [T]).
    ``parallel``: the same quantities from :func:`jax.lax.associative_scan` (log-depth in T;
    see :func:`_forward_parallel`)."""
    T = log_likelihoods.shape[0]
    mask = jnp.ones(T, bool) if mask is None else mask
    ll = jnp.where(mask[:, None], log_likelihoods, 0.0)
    if parallel:
        log_p, filtered = _forward_parallel(_forward_elements(log_initial, log_trans_t, ll))
        return log_p[-1], filtered, jnp.diff(log_p, prepend=0.0)
    b, peak = _shifted_likelihoods(ll)
    trans = jnp.exp(log_trans_t)
    alpha, cs = _forward_scaled(log_initial, lambda t: trans[t], b)
    norms = _log_normalisers(cs, peak, log_initial)
    return jnp.sum(norms), _log(alpha), norms


def _shifted_likelihoods(ll):
    """[T, K] log-likelihoods -> (likelihoods relative to each second's largest [T, K], that
    largest [T]), so that no second's likelihoods underflow."""
    peak = jnp.max(ll, axis=1)
    return jnp.exp(ll - peak[:, None]), peak


def _log_normalisers(cs, peak, log_initial):
    """Each second's log normaliser (their sum is the log marginal) from the scaled passes'
    normalisers ``cs`` of the shifted likelihoods."""
    return (jnp.log(cs) + peak).at[0].add(jnp.max(log_initial))


def _forward_start(log_initial, b):
    """The scaled forward pass at second 0 -> (filtered [K], normaliser)."""
    a0 = jnp.exp(log_initial - jnp.max(log_initial)) * b[0]
    c0 = jnp.sum(a0)
    return a0 / c0, c0


def _forward_step(prev, M, bt):
    """One scaled forward step: filtered [K] at t - 1, transitions [K, K] into t, shifted
    likelihoods [K] at t -> (filtered [K] at t, normaliser). A [K] x [K, K] product, no exp
    or log."""
    a = (prev @ M) * bt
    c = jnp.sum(a)
    return a / c, c


def _forward_scaled(log_initial, moves, b):
    """The forward pass in probabilities, normalised each second (Rabiner's scaling).
    ``moves(t)``: the [K, K] transition probabilities into second ``t``; ``b``: the shifted
    likelihoods (:func:`_shifted_likelihoods`). -> (filtered [T, K] probabilities,
    normalisers [T])."""
    a0, c0 = _forward_start(log_initial, b)

    def _step(prev, t):
        a, c = _forward_step(prev, moves(t), b[t])
        return a, (a, c)

    _, (alpha, cs) = jax.lax.scan(_step, a0, jnp.arange(1, len(b)))
    return jnp.concatenate([a0[None], alpha], 0), jnp.concatenate([c0[None], cs], 0)


def _forward_backward_scaled(log_initial, moves, b):
    """Both scaled passes in one scan of T - 1 steps: step ``i`` moves the forward pass to
    second ``i`` (as :func:`_forward_scaled`) and the backward pass to second ``T - 1 - i``,
    normalised by its own sum (not Rabiner's scale, so the callers normalise the smoothed and
    pair marginals per second). -> (filtered [T, K], normalisers [T], backward [T, K] up to a
    positive factor per second)."""
    T, K = b.shape
    a0, c0 = _forward_start(log_initial, b)

    def _step(carry, i):
        prev, beta_next = carry
        a, c = _forward_step(prev, moves(i), b[i])
        t = T - 1 - i  # beta_t from beta_{t+1}
        beta = moves(t + 1) @ (b[t + 1] * beta_next)
        beta = beta / jnp.sum(beta)
        return (a, beta), (a, c, beta)

    ones = jnp.full(K, 1.0 / K, b.dtype)
    _, (alpha, cs, betas) = jax.lax.scan(_step, (a0, ones), jnp.arange(1, T))
    return (jnp.concatenate([a0[None], alpha], 0), jnp.concatenate([c0[None], cs], 0),
            jnp.concatenate([betas[::-1], ones[None]], 0))


def _marginal_factors(alpha, cs, beta, b):
    """From :func:`_forward_backward_scaled`'s passes -> (smoothed marginals [T, K], ``u``
    [T-1, K]): the pair marginal of seconds (t - 1, t) is ``alpha_{t-1}[i] P_t[i, j] u_t[j]``,
    alpha_{t-1} P_t (b_t beta_t) over its total, c_t (alpha_t . beta_t)."""
    norm = jnp.sum(alpha * beta, axis=1, keepdims=True)  # [T, 1]
    return alpha * beta / norm, b[1:] * beta[1:] / (cs[1:, None] * norm[1:])


def hmm_smoother(log_initial, log_trans_t, log_likelihoods, mask=None,
                 parallel: bool = False) -> Posterior:
    """Forward-backward -> Posterior with smoothed marginals and pair marginals: the scaled
    passes side by side in one scan (:func:`_forward_backward_scaled`), or, with ``parallel``,
    both passes by :func:`jax.lax.associative_scan` (log-depth in T), the same
    posterior to float32 rounding."""
    T, K = log_likelihoods.shape
    mask = jnp.ones(T, bool) if mask is None else mask
    ll = jnp.where(mask[:, None], log_likelihoods, 0.0)
    if parallel:
        return _smoother_parallel(log_initial, log_trans_t, ll, mask)
    b, peak = _shifted_likelihoods(ll)
    trans = jnp.exp(log_trans_t)
    alpha, cs, beta = _forward_backward_scaled(log_initial, lambda t: trans[t], b)
    gamma, u = _marginal_factors(alpha, cs, beta, b)
    smoothed = _log(gamma)
    xi = alpha[:-1, :, None] * trans[1:] * u[:, None, :] * mask[1:, None, None]
    xi = jnp.concatenate([jnp.zeros((1, K, K)), xi], 0)
    norms = _log_normalisers(cs, peak, log_initial)
    return Posterior(jnp.sum(norms), _log(alpha), smoothed, xi)


# ------------------------------------------------ the passes as products of log matrices
#
# With E_0[i, j] = log initial[j] + ll_0[j] (every row alike) and, for t >= 1,
# E_t[i, j] = log transitions_t[i, j] + ll_t[j], the forward variable is
# log alpha_t = row 0 of E_0 (x) ... (x) E_t and the backward one
# log beta_t[i] = logsumexp_k (E_{t+1} (x) ... (x) E_{T-1})[i, k], where (x) is the matrix
# product in log space (associative). An element keeps its log matrix shifted to a maximum of 0
# and the shift apart, so the matrices stay O(1) however long the session; the posteriors are
# then normalised per second from the shifted matrices alone, and only the log marginal carries
# the accumulated shifts (as the sequential pass's sum of normalisers does).


def _compose(x, y):
    """(x) of two shifted elements ((log matrices [..., K, K], shifts [...]))."""
    m = logsumexp(x[0][..., :, :, None] + y[0][..., None, :, :], axis=-2)
    top = jnp.max(m, axis=(-2, -1))
    return m - top[..., None, None], x[1] + y[1] + top


def _shifted(elems):
    top = jnp.max(elems, axis=(-2, -1))
    return elems - top[:, None, None], top


def _forward_elements(log_initial, log_trans_t, ll):
    K = ll.shape[-1]
    first = jnp.broadcast_to(log_initial + ll[0], (K, K))
    return jnp.concatenate([first[None], log_trans_t[1:] + ll[1:, None, :]], 0)


def _forward_parallel(elems):
    """Forward elements [T, K, K] -> (log p(x_0..x_t) [T], filtered [T, K]) from the prefix
    products E_0 (x) ... (x) E_t."""
    mats, shift = jax.lax.associative_scan(_compose, _shifted(elems))
    rows = mats[:, 0]
    norm = logsumexp(rows, axis=-1)
    return shift + norm, rows - norm[:, None]


def _smoother_parallel(log_initial, log_trans_t, ll, mask) -> Posterior:
    K = ll.shape[-1]
    elems = _forward_elements(log_initial, log_trans_t, ll)
    log_p, filtered = _forward_parallel(elems)
    # suffix products E_{t+1} (x) ... (x) E_{T-1}, t = 0..T-2: a prefix scan of the reversed
    # elements with the arguments swapped
    suffix, _ = jax.lax.associative_scan(lambda a, b: _compose(b, a), _shifted(elems[1:][::-1]))
    beta = jnp.concatenate([logsumexp(suffix[::-1], axis=-1), jnp.zeros((1, K))], 0)  # shifted
    smoothed = filtered + beta
    smoothed = smoothed - logsumexp(smoothed, axis=1, keepdims=True)
    xi = filtered[:-1, :, None] + elems[1:] + beta[1:, None, :]
    xi = xi - logsumexp(xi, axis=(1, 2), keepdims=True)
    xi = jnp.exp(xi) * mask[1:, None, None]
    xi = jnp.concatenate([jnp.zeros((1, K, K)), xi], 0)
    return Posterior(log_p[-1], filtered, smoothed, xi)


def hmm_viterbi(log_initial, log_trans_t, log_likelihoods, mask=None):
    """Most likely state path [T] int (max-product forward scan, backtracking scan)."""
    T = log_likelihoods.shape[0]
    mask = jnp.ones(T, bool) if mask is None else mask
    ll = jnp.where(mask[:, None], log_likelihoods, 0.0)

    def _fwd(delta, t):
        scores = delta[:, None] + log_trans_t[t]
        return jnp.max(scores, 0) + ll[t], jnp.argmax(scores, 0)

    delta_last, back = jax.lax.scan(_fwd, log_initial + ll[0], jnp.arange(1, T))
    last = jnp.argmax(delta_last)

    def _bwd(state, bp):
        prev = bp[state]
        return prev, prev

    _, path = jax.lax.scan(_bwd, last, back[::-1])
    return jnp.concatenate([path[::-1], last[None]]).astype(jnp.int32)


def _over_sessions(inference, params: HMMParams, observations, action, mask, kind: str):
    """``inference(log_initial, transitions [T, K, K], log_likelihoods [T, K], mask [T])`` on
    each session (the transitions follow that session's actions), vmapped over sessions."""

    def one(obs, act, m):
        ll = emission_log_likelihoods(params.emission, obs, kind)
        return inference(params.log_initial, step_transitions(params.log_transitions, act, m),
                         ll, m)

    return jax.vmap(one)(observations, action, mask)


def posteriors(params: HMMParams, observations, action, mask, kind: str = "bernoulli",
               parallel: bool = False):
    """Batched over sessions: observations [N, T, C], action [N, T], mask [N, T] -> Posterior
    (``parallel``: :func:`hmm_smoother`'s associative scans)."""
    return _over_sessions(functools.partial(hmm_smoother, parallel=parallel), params,
                          observations, action, mask, kind)


def viterbi_paths(params: HMMParams, observations: jax.Array, action: jax.Array,
                  mask: jax.Array, kind: str = "bernoulli") -> jax.Array:
    """Most likely hidden-state path of each session: observations [N, T, C], action [N, T],
    mask [N, T] -> paths [N, T] int (padding seconds repeat the last state)."""
    return _over_sessions(hmm_viterbi, params, observations, action, mask, kind)


def _transition_counts(post: Posterior, action, weight, num_actions: int):
    onehot = jax.nn.one_hot(action, num_actions) * weight[:, None, None]  # [N, T, A]
    return jnp.einsum("nta,ntij->aij", onehot, post.transitions)


def _session_inputs(params: HMMParams, obs, act, m, kind: str):
    """What one session's scaled passes take -> (transition probabilities [A, K, K],
    ``moves(t)``: the [K, K] transitions into second ``t``, picked by its action (the identity
    on padding), shifted likelihoods [T, K], their shifts [T])."""
    K = params.transitions.shape[-1]
    ll = jnp.where(m[:, None], emission_log_likelihoods(params.emission, obs, kind), 0.0)
    b, peak = _shifted_likelihoods(ll)
    trans = jnp.exp(params.log_transitions)  # floored as the log-space passes' are
    eye = jnp.eye(K, dtype=trans.dtype)

    def moves(t):
        return jnp.where(m[t], trans[act[t]], eye)

    return trans, moves, b, peak


def log_marginals(params: HMMParams, observations, action, mask, kind: str = "bernoulli",
                  parallel: bool = False):
    """log p(x_{0:T-1} | a) of each session [N] (a forward pass; ``parallel``: by
    associative scans)."""
    if parallel:
        return posteriors(params, observations, action, mask, kind, parallel).log_marginal

    def one(o, a, m):
        _, moves, b, peak = _session_inputs(params, o, a, m, kind)
        _, cs = _forward_scaled(params.log_initial, moves, b)
        return jnp.sum(_log_normalisers(cs, peak, params.log_initial))

    return jax.vmap(one)(observations, action, mask)


def _session_statistics(params: HMMParams, obs, act, m, kind: str):
    """The E-step of one session by the scaled sequential passes, run side by side in one
    scan (:func:`_forward_backward_scaled`: T - 1 steps in sequence, not 2 (T - 1)), without
    the per-second [T, K, K] transition and pair-marginal arrays: each step picks its action's
    matrix from the [A, K, K] transitions, and the expected transition counts are summed from
    the pair marginal's factors, ``P[a, i, j] * sum_t [a_t = a] alpha_{t-1}[i] u_t[j]`` with
    ``u_t = b_t beta_t / (c_t alpha_t . beta_t)``. -> (log marginal, smoothed marginals
    [T, K] (probabilities), counts [A, K, K]); the same quantities as :func:`hmm_smoother`'s to
    float32 rounding."""
    A = params.transitions.shape[0]
    trans, moves, b, peak = _session_inputs(params, obs, act, m, kind)
    alpha, cs, beta = _forward_backward_scaled(params.log_initial, moves, b)
    gamma, u = _marginal_factors(alpha, cs, beta, b)
    onehot = jax.nn.one_hot(act[1:], A, dtype=alpha.dtype) * m[1:, None]  # [T-1, A]
    pairs = jnp.einsum("ta,ti,tj->aij", onehot, alpha[:-1], u)
    log_marginal = jnp.sum(_log_normalisers(cs, peak, params.log_initial))
    return log_marginal, gamma, trans * pairs


def _statistics(params: HMMParams, observations, action, mask, weight, kind: str,
                parallel: bool):
    """The E-step over sessions -> (log marginal [N], smoothed marginals [N, T, K]
    (probabilities), expected transition counts [A, K, K] summed with ``weight``)."""
    if parallel:
        post = posteriors(params, observations, action, mask, kind, parallel)
        counts = _transition_counts(post, action, weight, params.transitions.shape[0])
        return post.log_marginal, jnp.exp(post.smoothed), counts
    log_marginal, gamma, counts = jax.vmap(
        lambda o, a, m: _session_statistics(params, o, a, m, kind))(observations, action, mask)
    return log_marginal, gamma, jnp.einsum("n,naij->aij", weight, counts)


def expected_counts(params: HMMParams, observations, action, mask, weight,
                    kind: str = "bernoulli", parallel: bool = False):
    """Expected number of seconds of each (action, state before, state after) under the
    posterior, over the sessions weighted by ``weight`` [N] -> [A, K, K] (the E-step's counts,
    whose normalised rows are the next EM estimate of the transitions)."""
    return _statistics(params, observations, action, mask, weight, kind, parallel)[2]


def em_step(params: HMMParams, observations, action, mask, weight, kind: str = "bernoulli",
            parallel: bool = False):
    """One Baum-Welch step. weight [N] (0/1: the fold's training sessions) -> (params, loglik
    of the *input* params). Rows of actions never taken keep their previous values.
    ``parallel``: the E-step by associative scans (:func:`hmm_smoother`)."""
    log_marginal, gamma, counts = _statistics(params, observations, action, mask, weight, kind,
                                              parallel)
    w = weight[:, None] * mask  # [N, T]
    loglik = jnp.sum(weight * log_marginal)
    gamma = gamma * w[..., None]  # [N, T, K]

    init = jnp.sum(gamma[:, 0], 0)
    initial = init / jnp.maximum(init.sum(), 1e-30)
    rows = counts.sum(-1, keepdims=True)
    trans = jnp.where(rows > 0, counts / jnp.maximum(rows, 1e-30),
                      jnp.exp(params.log_transitions))
    occupancy = gamma.sum((0, 1))  # [K]
    if kind == "bernoulli":
        on = jnp.einsum("ntk,ntc->kc", gamma, observations)
        emission = jnp.where(occupancy[:, None] > 0, on / jnp.maximum(occupancy[:, None], 1e-30),
                             params.emission)
    else:
        P = params.emission.shape[-1]
        pat = jax.nn.one_hot(pattern_index(observations), P)  # [N, T, P]
        on = jnp.einsum("ntk,ntp->kp", gamma, pat)
        emission = jnp.where(occupancy[:, None] > 0, on / jnp.maximum(occupancy[:, None], 1e-30),
                             params.emission)
    return HMMParams(initial, trans, emission), loglik


def _dirichlet_ones(key, shape):
    """Dirichlet(1, ..., 1) over the last axis as normalised Exponential(1) draws (jax's
    general Dirichlet sampler costs seconds of compile time)."""
    e = jax.random.exponential(key, shape)
    return e / e.sum(-1, keepdims=True)


def random_params(key, num_states: int, num_actions: int, num_channels: int,
                  kind: str = "bernoulli") -> HMMParams:
    """An EM start: near-uniform initial distribution, sticky random transition rows,
    random emissions."""
    k1, k2, k3 = jax.random.split(key, 3)
    init = 0.5 / num_states + 0.5 * _dirichlet_ones(k1, (num_states,))
    trans = 0.5 * _dirichlet_ones(k2, (num_actions, num_states, num_states))
    trans = trans + 0.5 * jnp.eye(num_states)
    if kind == "bernoulli":
        emission = jax.random.uniform(k3, (num_states, num_channels), minval=0.02, maxval=0.5)
    else:
        emission = _dirichlet_ones(k3, (num_states, 2**num_channels))
    return HMMParams(init, trans, emission)


def parallel_scan(scan: str) -> bool:
    """``imitation.indirect.scan`` -> whether the forward-backward passes are associative scans:
    ``parallel`` yes, ``sequential`` no, ``auto`` where JAX's default backend is not the CPU."""
    if scan not in SCANS:
        raise ValueError(f"imitation.indirect.scan={scan!r}: must be one of {', '.join(SCANS)}")
    return scan == "parallel" or (scan == "auto" and jax.default_backend() != "cpu")


EM_TOL = 1e-5
"""Default stopping tolerance of :func:`fit_em`: a restart stops once one EM step gains less than
this much log-likelihood per fitted second (coded second of a session with weight 1).
``tests/test_imitation_models.py`` shows on a small case that the best restart's log-likelihood
then stays within :data:`EM_TOL_BOUND` per fitted second of the unstopped EM's."""

EM_TOL_BOUND = 1e-3
"""The bound, per fitted second, that :data:`EM_TOL` keeps the best restart's log-likelihood
within of the unstopped EM's (same starts, same iteration cap)."""


def fit_em(key: jax.Array, observations: jax.Array, action: jax.Array, mask: jax.Array,
           weight: jax.Array, num_states: int, num_actions: int,
           num_iters: int, num_restarts: int, kind: str = "bernoulli",
           init: HMMParams | None = None, tol: float = EM_TOL, parallel: bool = False):
    """EM from ``num_restarts`` random starts (vmapped), at most ``num_iters`` steps each;
    returns (best params, log-likelihood traces [restarts, iters + 1], index of the best
    restart).

    observations [N, T, C] 0/1, action [N, T] int, mask [N, T] bool, weight [N] (0/1: the
    sessions fitted). ``init``: start from these parameters instead of random ones: one start
    (leaves shaped as :class:`HMMParams`), or several (a leading start axis on every leaf);
    ``key`` and ``num_restarts`` are then unused.

    Each restart stops after the first step whose log-likelihood gain (over the step before)
    is below ``tol`` per fitted second (``tol = 0``: every restart runs all ``num_iters``
    steps; default :data:`EM_TOL`; an array may be traced). ``traces[r, i]`` is the
    log-likelihood before step ``i`` (NaN for steps restart ``r`` did not take:
    :func:`em_iterations` counts them) and ``traces[r, -1]`` that of its final parameters,
    which pick the best restart. The loop is a ``lax.while_loop``: vmapped (over restarts, and
    over whatever its caller vmaps), it runs until the last lane stops, the stopped lanes kept
    as they are (JAX's batching of a while loop selects the old carry where a lane's condition
    is false), so every restart's result is the one it would have alone, and the time is that
    of the slowest lane. ``parallel``: each E-step's forward-backward by associative scans
    (:func:`hmm_smoother`), the same steps to float32 rounding."""
    if not isinstance(tol, jax.core.Tracer) and not (np.all(np.isfinite(tol))
                                                     and np.all(np.asarray(tol) >= 0)):
        raise ValueError(f"fit_em tol={tol!r}: must be a finite number >= 0 (log-likelihood "
                         "gain per fitted second; 0 = never stop early)")
    C = observations.shape[-1]
    if init is None:
        starts = jax.vmap(lambda k: random_params(k, num_states, num_actions, C, kind))(
            jax.random.split(key, num_restarts))
    else:
        starts = _check_init(init, num_states, num_actions, C, kind)
    # a gain below this stops the restart; tol = 0: none does
    threshold = jnp.where(tol > 0, tol * jnp.sum(weight[:, None] * mask), -jnp.inf)

    def run(p0):
        def cond(carry):
            i, _, _, stop = carry
            return (i < num_iters) & ~stop

        def body(carry):
            i, p, trace, _ = carry
            p, ll = em_step(p, observations, action, mask, weight, kind, parallel)
            gain = ll - trace[jnp.maximum(i - 1, 0)]
            stop = (i > 0) & (gain < threshold)
            return i + 1, p, trace.at[i].set(ll), stop

        trace0 = jnp.full(num_iters + 1, jnp.nan, jnp.float32)
        _, p, trace, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), p0, trace0,
                                                         jnp.bool_(False)))
        final = jnp.sum(weight * log_marginals(p, observations, action, mask, kind, parallel))
        return p, trace.at[num_iters].set(final)

    params, traces = jax.vmap(run)(starts)
    best = jnp.argmax(traces[:, -1])
    return jax.tree.map(lambda x: x[best], params), traces, best


def em_iterations(traces: jax.Array) -> jax.Array:
    """EM steps each restart took, from :func:`fit_em`'s traces [..., iters + 1] -> [...] int."""
    return jnp.sum(~jnp.isnan(traces[..., :-1]), -1)


def _check_init(init: HMMParams, K: int, A: int, C: int, kind: str) -> HMMParams:
    """``init`` with a leading start axis, its shapes checked (a ValueError names the field)."""
    emission = (K, C) if kind == "bernoulli" else (K, 2**C)
    shapes = {"initial": (K,), "transitions": (A, K, K), "emission": emission}
    single = jnp.ndim(init.initial) == 1
    lead = () if single else tuple(jnp.shape(init.initial))[:1]
    for name, shape in shapes.items():
        got = tuple(jnp.shape(getattr(init, name)))
        if got != lead + shape:
            raise ValueError(f"fit_em init.{name} has shape {got}: must be {shape} (one start) "
                             f"or (starts, {', '.join(map(str, shape))}) with as many starts "
                             "as init.initial")
    return jax.tree.map(lambda x: jnp.asarray(x)[None], init) if single else init


def prior_beliefs(params: HMMParams, observations, action, mask, kind: str = "bernoulli",
                  parallel: bool = False):
    """p(z_{t-1} = s | history before t) (the initial distribution at t = 0), the belief a
    robot acts on at t, batched over sessions -> [N, T, K] (``parallel``: :func:`hmm_filter`'s
    associative scan)."""

    def one(log_initial, transitions, ll, m):
        _, filt, _ = hmm_filter(log_initial, transitions, ll, m, parallel)
        return jnp.concatenate([jnp.exp(log_initial)[None], jnp.exp(filt[:-1])], 0)

    return _over_sessions(one, params, observations, action, mask, kind)


def action_probabilities(params: HMMParams, policy, observations, action, mask,
                         kind: str = "bernoulli", parallel: bool = False):
    """P(model picks a at t) = sum_s p(z_{t-1} = s | history) [policy(s) = a] (initial
    distribution at t = 0), batched over sessions -> [N, T, A]."""
    A = params.log_transitions.shape[0]
    beliefs = prior_beliefs(params, observations, action, mask, kind, parallel)
    return beliefs @ jax.nn.one_hot(policy, A)  # [K, A]
