"""RUBI models against oracles: scikit-learn's LogisticRegression, hmmlearn's CategoricalHMM,
brute-force enumeration of HMM paths and of deterministic MDP policies."""

import functools
import itertools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach import config as config_lib
from mjxcoach.imitation import iohmm, logistic, planning

# ---------------------------------------------------------------- logistic (direct approach)


@pytest.fixture(scope="module")
def logistic_problem():
    rng = np.random.default_rng(0)
    n, d, k = 300, 6, 5
    x = rng.random((n, d)).astype(np.float32)  # features in [0, 1] like the box kernels
    w_true = rng.normal(0, 1.5, (d, k))
    logits = x @ w_true
    y = np.argmax(logits + rng.gumbel(size=(n, k)), -1)  # a draw from softmax(logits)
    assert len(set(y)) == k
    return x, y


@pytest.fixture(scope="module", params=["lbfgs", "newton"])
def fit_jit(request):
    """Both solvers of the direct model, to a tight tolerance (L-BFGS) or enough steps."""
    solver = logistic.Solver(request.param, max_iter=1000, tol=1e-7, newton_iters=20)
    return jax.jit(lambda x, y, w, ridge: solver.fit(x, y, w, ridge, 5))


def test_logistic_matches_sklearn(logistic_problem, fit_jit):
    from sklearn.linear_model import LogisticRegression

    x, y = logistic_problem
    ridge = 2.0
    params, info = fit_jit(x, y, jnp.ones(len(y)), ridge)
    sk = LogisticRegression(C=1.0 / ridge, tol=1e-10, max_iter=10_000).fit(x, y)
    # sklearn: sum CE + 1/(2C) |W|^2, intercept free; ours: same with lambda = 1/C
    np.testing.assert_allclose(np.asarray(params.weights), sk.coef_.T, atol=2e-3)
    np.testing.assert_allclose(np.asarray(params.bias) - params.bias.mean(),
                               sk.intercept_ - sk.intercept_.mean(), atol=2e-3)
    np.testing.assert_allclose(np.asarray(logistic.predict_proba(params, x)),
                               sk.predict_proba(x), atol=2e-4)
    assert float(info.grad_norm) < 1e-5


def test_logistic_sample_weights_and_ridge(logistic_problem, fit_jit):
    """0/1 sample weights (the folds) match sklearn's sample_weight; a larger ridge shrinks."""
    from sklearn.linear_model import LogisticRegression

    x, y = logistic_problem
    w = (np.arange(len(y)) % 3 != 0).astype(np.float32)
    ours, _ = fit_jit(x, y, w, 0.5)
    sk = LogisticRegression(C=2.0, tol=1e-10, max_iter=10_000).fit(x, y, sample_weight=w)
    np.testing.assert_allclose(np.asarray(logistic.predict_proba(ours, x)), sk.predict_proba(x),
                               atol=2e-4)
    big, _ = fit_jit(x, y, w, 50.0)
    assert np.abs(big.weights).sum() < 0.5 * np.abs(ours.weights).sum()


# ---------------------------------------------------------------- HMM inference


def _tiny_hmm(seed, K=3, P=4, T=6, A=1):
    rng = np.random.default_rng(seed)
    init = rng.dirichlet(np.ones(K))
    trans = rng.dirichlet(np.ones(K), size=(A, K))
    emis = rng.dirichlet(np.ones(P), size=K)
    obs = rng.integers(0, P, T)
    act = rng.integers(0, A, T)
    return init, trans, emis, obs, act


def _brute_force(init, trans, emis, obs, act):
    """Enumerate all K^T paths: log p(x), the best path, and p(z_t = k | x)."""
    K, T = len(init), len(obs)
    probs, paths = [], list(itertools.product(range(K), repeat=T))
    for z in paths:
        p = init[z[0]] * emis[z[0], obs[0]]
        for t in range(1, T):
            p *= trans[act[t], z[t - 1], z[t]] * emis[z[t], obs[t]]
        probs.append(p)
    probs = np.array(probs)
    marg = np.zeros((T, K))
    for p, z in zip(probs, paths):
        marg[np.arange(T), z] += p
    return np.log(probs.sum()), np.array(paths[int(np.argmax(probs))]), marg / probs.sum()


@functools.partial(jax.jit, static_argnames="parallel")
def _infer(log_init, log_trans, log_emis, obs, act, mask, parallel=False):
    ll = log_emis[:, obs].T
    lt = iohmm.step_transitions(log_trans, act, mask)
    return (iohmm.hmm_smoother(log_init, lt, ll, mask, parallel),
            iohmm.hmm_viterbi(log_init, lt, ll, mask),
            iohmm.hmm_filter(log_init, lt, ll, mask, parallel))


def _ours(init, trans, emis, obs, act, mask=None, parallel=False, with_filter=False):
    mask = jnp.ones(len(obs), bool) if mask is None else mask
    post, path, filt = _infer(jnp.log(jnp.asarray(init, jnp.float32)),
                              jnp.log(jnp.asarray(trans, jnp.float32)),
                              jnp.log(jnp.asarray(emis, jnp.float32)), jnp.asarray(obs),
                              jnp.asarray(act), mask, parallel)
    return (post, np.asarray(path)) + ((filt,) if with_filter else ())


@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("seed, A", [(0, 1), (1, 1), (2, 3)])
def test_inference_matches_brute_force(seed, A, parallel):
    """Both passes, sequential and associative, against all K^T paths enumerated."""
    init, trans, emis, obs, act = _tiny_hmm(seed, A=A)
    log_p, best, marg = _brute_force(init, trans, emis, obs, act)
    post, path, (log_p_filter, filtered, norms) = _ours(init, trans, emis, obs, act,
                                                        parallel=parallel, with_filter=True)
    np.testing.assert_allclose(float(post.log_marginal), log_p, rtol=1e-5)
    np.testing.assert_allclose(float(log_p_filter), log_p, rtol=1e-5)
    np.testing.assert_array_equal(path, best)
    np.testing.assert_allclose(np.exp(np.asarray(post.smoothed)), marg, atol=1e-5)
    # pair marginals sum to the smoothed marginals
    xi = np.asarray(post.transitions)
    np.testing.assert_allclose(xi[1:].sum(-1), marg[:-1], atol=1e-5)
    # the last filtered marginal is the last smoothed one; the normalisers sum to log p(x)
    np.testing.assert_allclose(np.exp(np.asarray(filtered[-1])), marg[-1], atol=1e-5)
    np.testing.assert_allclose(float(np.sum(norms)), log_p, rtol=1e-5)


@pytest.mark.parametrize("parallel", [False, True])
def test_padding_changes_nothing(parallel):
    init, trans, emis, obs, act = _tiny_hmm(3, A=2, T=6)
    post, path = _ours(init, trans, emis, obs, act, parallel=parallel)
    obs_p = np.concatenate([obs, [0, 1, 2]])
    act_p = np.concatenate([act, [1, 0, 1]])
    mask = jnp.arange(9) < 6
    post_p, path_p = _ours(init, trans, emis, obs_p, act_p, mask, parallel=parallel)
    np.testing.assert_allclose(float(post_p.log_marginal), float(post.log_marginal), rtol=1e-6)
    np.testing.assert_array_equal(path_p[:6], path)
    np.testing.assert_allclose(np.asarray(post_p.smoothed[:6]), np.asarray(post.smoothed),
                               atol=1e-5)
    assert np.all(np.asarray(post_p.transitions[6:]) == 0)


def _brute_force_counts(init, trans, emis, obs, act):
    """Enumerate all K^T paths: the expected seconds of each (action, state before, after)."""
    K, T, A = len(init), len(obs), trans.shape[0]
    counts, total = np.zeros((A, K, K)), 0.0
    for z in itertools.product(range(K), repeat=T):
        p = init[z[0]] * emis[z[0], obs[0]]
        for t in range(1, T):
            p *= trans[act[t], z[t - 1], z[t]] * emis[z[t], obs[t]]
        for t in range(1, T):
            counts[act[t], z[t - 1], z[t]] += p
        total += p
    return counts / total


@pytest.mark.parametrize("parallel", [False, True])
def test_e_step_statistics_match_brute_force(parallel):
    """The E-step's expected transition counts and log-likelihood (the sequential one sums the
    counts without per-second arrays) against all K^T paths enumerated, over two sessions: the
    same one twice, the second padded and weighted one half."""
    init, trans, emis, obs, act = _tiny_hmm(4, A=3, T=6)
    log_p, _, _ = _brute_force(init, trans, emis, obs, act)
    counts = _brute_force_counts(init, trans, emis, obs, act)
    bits = np.stack([obs % 2, obs // 2], -1).astype(np.float32)  # pattern = bit 0 + 2 bit 1
    pad = np.zeros((3, 2), np.float32)
    observations = jnp.asarray(np.stack([np.concatenate([bits, pad]),
                                         np.concatenate([bits, pad + 1])]))
    action = jnp.asarray(np.stack([np.concatenate([act, [0, 0, 0]]),
                                   np.concatenate([act, [2, 1, 2]])]))
    mask = jnp.asarray(np.stack([np.arange(9) < 6] * 2))
    params = iohmm.HMMParams(*(jnp.asarray(x, jnp.float32) for x in (init, trans, emis)))
    weight = jnp.asarray([1.0, 0.5])
    ours = iohmm.expected_counts(params, observations, action, mask, weight, "categorical",
                                 parallel)
    np.testing.assert_allclose(np.asarray(ours), 1.5 * counts, atol=1e-5)
    _, loglik = iohmm.em_step(params, observations, action, mask, weight, "categorical",
                              parallel)
    np.testing.assert_allclose(float(loglik), 1.5 * log_p, rtol=1e-5)
    marginals = iohmm.log_marginals(params, observations, action, mask, "categorical", parallel)
    np.testing.assert_allclose(np.asarray(marginals), [log_p, log_p], rtol=1e-5)


@pytest.mark.parametrize("extreme", [False, True])
def test_parallel_passes_equal_the_sequential_ones_on_a_long_session(extreme):
    """A session as long as the paper's, padded: the associative passes (log space) give the
    sequential ones' (probabilities, scaled per second) log-likelihood, filtered, smoothed and
    pair marginals. ``extreme``: 2,000 s, near-deterministic transitions with exact zeros, a
    certain first state, and per-second likelihoods spread over 80 nats (8 channels at the
    emission clip) and all below exp(-120), where a pass without each second's shift would
    underflow to 0."""
    rng = np.random.default_rng(11)
    T, K, A = (2000, 4, 5) if extreme else (270, 4, 3)
    init, trans = rng.dirichlet(np.ones(K)), rng.dirichlet(np.ones(K), size=(A, K))
    ll = np.log(rng.uniform(0.01, 0.3, (T, K)))
    if extreme:
        init = np.eye(K)[0]
        trans = rng.dirichlet(np.full(K, 0.05), size=(A, K))
        trans[0, 0] = np.eye(K)[0]
        p = rng.choice([1e-6, 0.5, 1 - 1e-6], size=(K, 8))
        bits = rng.integers(0, 2, (T, 8))
        # and every state's likelihood far below 1 (as over many channels): exp(ll) is 0
        ll = bits @ np.log(p).T + (1 - bits) @ np.log1p(-p).T - 120.0
    mask = jnp.arange(T) < T - 30
    lt = iohmm.step_transitions(jnp.log(jnp.maximum(jnp.asarray(trans, jnp.float32), 1e-30)),
                                jnp.asarray(rng.integers(0, A, T)), mask)
    args = (jnp.log(jnp.maximum(jnp.asarray(init, jnp.float32), 1e-30)), lt,
            jnp.asarray(ll, jnp.float32), mask)
    smooth = jax.jit(iohmm.hmm_smoother, static_argnames="parallel")
    seq, par = (smooth(*args, parallel=v) for v in (False, True))
    np.testing.assert_allclose(float(par.log_marginal), float(seq.log_marginal), rtol=1e-6)
    for name in ("filtered", "smoothed"):
        np.testing.assert_allclose(np.exp(np.asarray(getattr(par, name))),
                                   np.exp(np.asarray(getattr(seq, name))), atol=1e-5)
    np.testing.assert_allclose(np.asarray(par.transitions), np.asarray(seq.transitions),
                               atol=1e-3 if extreme else 1e-5)


def test_e_step_statistics_hold_on_a_long_extreme_session():
    """The E-step with both passes in one scan (the backward one normalised by its own sum)
    against the log-space associative passes on 2,000 s with exact-zero transitions, a
    certain first state and 8 channels at the emission clip (per-second likelihoods spread
    over 110 nats), padded: the same counts, smoothed marginals and log-likelihood."""
    rng = np.random.default_rng(5)
    T, K, A, C = 2000, 4, 5, 8
    trans = rng.dirichlet(np.full(K, 0.05), size=(A, K))
    trans[0, 0] = np.eye(K)[0]
    params = iohmm.HMMParams(jnp.asarray(np.eye(K)[0], jnp.float32),
                             jnp.asarray(trans, jnp.float32),
                             jnp.asarray(rng.choice([1e-6, 0.5, 1 - 1e-6], size=(K, C)),
                                         jnp.float32))
    obs = jnp.asarray(rng.integers(0, 2, (1, T, C)), jnp.float32)
    act = jnp.asarray(rng.integers(0, A, (1, T)))
    mask = jnp.arange(T)[None] < T - 30
    stats = jax.jit(iohmm._statistics, static_argnums=(5, 6))
    (lm_s, g_s, n_s), (lm_p, g_p, n_p) = (stats(params, obs, act, mask, jnp.ones(1),
                                                "bernoulli", v) for v in (False, True))
    assert np.all(np.isfinite(np.asarray(n_s))) and np.all(np.isfinite(np.asarray(g_s)))
    np.testing.assert_allclose(np.asarray(lm_s), np.asarray(lm_p), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(g_s), np.asarray(g_p), atol=1e-4)
    np.testing.assert_allclose(np.asarray(n_s), np.asarray(n_p), rtol=1e-3, atol=1e-2)
    np.testing.assert_allclose(np.asarray(n_s).sum(), float(mask.sum()) - 1, rtol=1e-5)


def test_parallel_em_equals_the_sequential_em():
    """EM with associative-scan E-steps takes the sequential EM's steps (the same
    log-likelihood trace, restart and fit to float32 rounding)."""
    rng = np.random.default_rng(12)
    N, T, K, A = 2, 30, 3, 2
    bits = (rng.random((N, T, 4)) < [0.3, 0.1, 0.2, 0.05]).astype(np.float32)
    act = rng.integers(0, A, (N, T)).astype(np.int32)
    mask = np.arange(T)[None] < np.array([[30], [24]])
    fit = jax.jit(iohmm.fit_em, static_argnums=(5, 6, 7, 8), static_argnames="parallel")
    args = (jax.random.key(3), bits, act, mask, jnp.ones(N), K, A, 6, 2)
    (p_seq, tr_seq, b_seq), (p_par, tr_par, b_par) = (fit(*args, parallel=v)
                                                      for v in (False, True))
    np.testing.assert_allclose(np.asarray(tr_par), np.asarray(tr_seq), rtol=1e-5)
    assert int(b_par) == int(b_seq)
    for a, b in zip(p_par, p_seq):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-4)


def test_scan_choice_resolves_by_backend_and_names_its_field():
    assert iohmm.parallel_scan("parallel") and not iohmm.parallel_scan("sequential")
    assert iohmm.parallel_scan("auto") == (jax.default_backend() != "cpu")
    with pytest.raises(ValueError, match="imitation.indirect.scan='fast'.*auto, sequential"):
        iohmm.parallel_scan("fast")


@pytest.mark.parametrize("backend, auto", [("cpu", "lbfgs"), ("gpu", "newton"), ("tpu", "newton")])
def test_solver_choice_resolves_by_backend_and_names_its_field(monkeypatch, backend, auto):
    monkeypatch.setattr(jax, "default_backend", lambda: backend)
    direct = config_lib.get_config("quick").imitation.direct
    assert direct.solver == "auto"
    assert logistic.Solver.from_config(direct).name == auto
    direct.solver = "newton"
    assert logistic.Solver.from_config(direct).name == "newton"
    with pytest.raises(ValueError, match="imitation.direct.solver='sgd'.*auto, lbfgs, newton"):
        logistic.solver_name("sgd")


def test_one_action_equals_hmmlearn():
    from hmmlearn.hmm import CategoricalHMM

    init, trans, emis, _, _ = _tiny_hmm(4, K=3, P=16, T=2)
    rng = np.random.default_rng(5)
    obs = rng.integers(0, 16, 80)
    ref = CategoricalHMM(n_components=3, init_params="", params="")
    ref.startprob_, ref.transmat_, ref.emissionprob_ = init, trans[0], emis
    post, path = _ours(init, trans, emis, obs, np.zeros(80, int))
    np.testing.assert_allclose(float(post.log_marginal), ref.score(obs[:, None]), rtol=1e-5)
    np.testing.assert_array_equal(path, ref.decode(obs[:, None])[1])


def test_em_step_equals_hmmlearn_and_never_decreases():
    """Categorical emissions over the 2^4 patterns, one action: one EM step = hmmlearn's
    Baum-Welch step; with 3 actions and Bernoulli emissions the EM log-likelihood trace never
    decreases (float32 slack)."""
    from hmmlearn.hmm import CategoricalHMM

    rng = np.random.default_rng(6)
    N, T, K = 3, 40, 2
    bits = (rng.random((N, T, 4)) < [0.3, 0.1, 0.2, 0.05]).astype(np.float32)
    act = np.zeros((N, T), np.int32)
    mask = np.ones((N, T), bool)
    p0 = iohmm.random_params(jax.random.key(0), K, 1, 4, "categorical")
    p1, ll0 = jax.jit(iohmm.em_step, static_argnames="kind")(p0, bits, act, mask, jnp.ones(N),
                                                             kind="categorical")
    ref = CategoricalHMM(n_components=K, n_features=16, n_iter=1, init_params="",
                         params="ste", tol=0.0)
    # HMMParams holds probabilities, as hmmlearn does (and their floored logs for inference)
    ref.startprob_ = np.asarray(p0.initial, np.float64)
    ref.transmat_ = np.asarray(p0.transitions[0], np.float64)
    ref.emissionprob_ = np.asarray(p0.emission, np.float64)
    np.testing.assert_allclose(np.asarray(p0.log_transitions), np.log(p0.transitions), rtol=1e-6)
    ref.startprob_ /= ref.startprob_.sum()
    ref.transmat_ /= ref.transmat_.sum(1, keepdims=True)
    ref.emissionprob_ /= ref.emissionprob_.sum(1, keepdims=True)
    pat = np.asarray(iohmm.pattern_index(jnp.asarray(bits.reshape(-1, 4))))
    ref.fit(pat[:, None], lengths=[T] * N)
    np.testing.assert_allclose(np.asarray(p1.transitions[0]), ref.transmat_, atol=1e-4)
    np.testing.assert_allclose(np.asarray(p1.emission), ref.emissionprob_, atol=1e-4)
    np.testing.assert_allclose(np.asarray(p1.initial), ref.startprob_, atol=1e-4)
    np.testing.assert_allclose(float(ll0), ref.monitor_.history[0], rtol=1e-5)

    # EM never decreases the likelihood: 3 actions, Bernoulli emissions, 12 steps
    act3 = rng.integers(0, 3, (N, T)).astype(np.int32)
    step = jax.jit(iohmm.em_step, static_argnames="kind")
    p = iohmm.random_params(jax.random.key(1), K, 3, 4, "bernoulli")
    trace = []
    for _ in range(12):
        p, ll = step(p, bits, act3, mask, jnp.ones(N), kind="bernoulli")
        trace.append(float(ll))
    assert np.all(np.diff(trace) >= -1e-4 * np.abs(trace[1:])), trace
    assert trace[-1] > trace[0] + 1.0

    # fit_em from given starting parameters is em_step iterated from them (one start, or two;
    # tol = 0: never stopped early)
    start = iohmm.random_params(jax.random.key(1), K, 3, 4, "bernoulli")
    fit = functools.partial(iohmm.fit_em, None, bits, act3, mask, jnp.ones(N), K, 3, 12, 0,
                            "bernoulli", tol=0.0)
    best, traces, index = fit(init=start)
    chex.assert_trees_all_close(best, p, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(traces[0, :12]), trace, rtol=1e-5)
    other = iohmm.random_params(jax.random.key(2), K, 3, 4, "bernoulli")
    _, two, index = fit(init=jax.tree.map(lambda a, b: jnp.stack([a, b]), other, start))
    np.testing.assert_allclose(np.asarray(two[1]), np.asarray(traces[0]), rtol=1e-5)
    assert int(index) == int(np.argmax(np.asarray(two[:, -1])))
    with pytest.raises(ValueError, match=r"init\.transitions has shape \(2, 2, 2\): must be "
                       r"\(3, 2, 2\)"):
        fit(init=start._replace(transitions=start.transitions[:2]))


@functools.cache
def _fit_em_jit():
    return jax.jit(iohmm.fit_em, static_argnames=("num_states", "num_actions", "num_iters",
                                                  "num_restarts", "kind"))


def _stop_step(trace, threshold):
    """Brute force on an unstopped trace L(p_0), L(p_1), ...: the EM steps a restart stopped at
    ``threshold`` takes (it stops after the first step i >= 1 with L(p_i) - L(p_{i-1}) below it,
    having computed p_{i+1})."""
    for i in range(1, len(trace) - 1):
        if trace[i] - trace[i - 1] < threshold:
            return i + 1
    return len(trace) - 1


def test_stopped_em_is_the_unstopped_one_cut_short_within_its_bound():
    """8 restarts, 3 actions, Bernoulli emissions, at most 60 steps: each restart of the stopped
    EM (tol = EM_TOL, 1e-5 per fitted second) is the unstopped one cut at the first step whose
    gain is below the tolerance (brute force on the unstopped trace), and the
    best restart's log-likelihood stays within EM_TOL_BOUND (1e-3) per fitted second of the
    unstopped EM's. Each final log-likelihood being the unstopped trace's at the restart's own
    stop shows that no lane moved after it stopped. Bad tolerances are refused."""
    rng = np.random.default_rng(16)
    N, T, K, A, R, cap = 4, 50, 3, 3, 8, 60
    bits = (rng.random((N, T, 4)) < [0.4, 0.15, 0.25, 0.1]).astype(np.float32)
    act = rng.integers(0, A, (N, T)).astype(np.int32)
    mask = np.ones((N, T), bool)
    mask[3, 35:] = False
    weight = jnp.asarray([1.0, 1.0, 0.0, 1.0])  # session 2 held out
    seconds = float(np.sum(np.asarray(weight)[:, None] * mask))
    fit = _fit_em_jit()
    args = (jax.random.key(4), bits, act, mask, weight)
    kw = dict(num_states=K, num_actions=A, num_iters=cap, num_restarts=R, kind="bernoulli")
    _, full, _ = fit(*args, **kw, tol=0.0)
    best, traces, index = fit(*args, **kw, tol=iohmm.EM_TOL)
    full, traces = np.asarray(full, np.float64), np.asarray(traces, np.float64)
    assert np.all(np.asarray(iohmm.em_iterations(full)) == cap)
    steps = np.asarray(iohmm.em_iterations(traces))
    # L(p_0 .. p_cap) of each unstopped restart: its trace's steps, then its final value
    for r in range(R):
        want = _stop_step(full[r], iohmm.EM_TOL * seconds)
        assert steps[r] == want, (r, steps[r], want)
        np.testing.assert_allclose(traces[r, :want], full[r, :want], rtol=1e-6)
        assert np.all(np.isnan(traces[r, want:cap]))
        # the stopped restart's parameters are p_want: their log-likelihood is the trace's
        np.testing.assert_allclose(traces[r, -1], full[r, want], rtol=1e-6)
    assert int(index) == int(np.argmax(traces[:, -1]))
    # here the best stopped restart stopped early, and is not the unstopped EM's best (the
    # stop changes which of two close optima wins): the bound is on the likelihood, not on
    # the parameters
    assert steps[int(index)] < cap and int(index) != int(np.argmax(full[:, -1]))
    gap = (full[:, -1].max() - traces[:, -1].max()) / seconds
    assert 0 < gap < iohmm.EM_TOL_BOUND, gap
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"fit_em tol=.*must be a finite number >= 0"):
            iohmm.fit_em(*args, **kw, tol=bad)


def test_stopped_em_equals_hmmlearn_at_the_same_tolerance():
    """One action, categorical emissions: hmmlearn stops after the step whose gain in total
    log-likelihood is below its ``tol``; with tol = EM_TOL x the fitted seconds both take the
    same steps and end at the same parameters."""
    from hmmlearn.hmm import CategoricalHMM

    rng = np.random.default_rng(8)
    N, T, K, cap = 3, 40, 2, 60
    bits = (rng.random((N, T, 4)) < [0.3, 0.1, 0.2, 0.05]).astype(np.float32)
    act = np.zeros((N, T), np.int32)
    mask = np.ones((N, T), bool)
    p0 = iohmm.random_params(jax.random.key(4), K, 1, 4, "categorical")
    best, traces, _ = _fit_em_jit()(None, bits, act, mask, jnp.ones(N), num_states=K,
                                     num_actions=1, num_iters=cap, num_restarts=0,
                                     kind="categorical", tol=iohmm.EM_TOL, init=p0)
    ref = CategoricalHMM(n_components=K, n_features=16, n_iter=cap, init_params="",
                         params="ste", tol=iohmm.EM_TOL * N * T)
    ref.startprob_ = np.asarray(p0.initial, np.float64) / float(p0.initial.sum())
    tm = np.asarray(p0.transitions[0], np.float64)
    ref.transmat_ = tm / tm.sum(1, keepdims=True)
    em = np.asarray(p0.emission, np.float64)
    ref.emissionprob_ = em / em.sum(1, keepdims=True)
    pat = np.asarray(iohmm.pattern_index(jnp.asarray(bits.reshape(-1, 4))))
    ref.fit(pat[:, None], lengths=[T] * N)
    steps = int(iohmm.em_iterations(traces)[0])
    assert steps == len(ref.monitor_.history) < cap
    np.testing.assert_allclose(np.asarray(traces[0, :steps]), ref.monitor_.history, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(best.transitions[0]), ref.transmat_, atol=1e-4)
    np.testing.assert_allclose(np.asarray(best.emission), ref.emissionprob_, atol=1e-4)
    np.testing.assert_allclose(np.asarray(best.initial), ref.startprob_, atol=1e-4)


# ---------------------------------------------------------------- planning


def test_reward_eq2_hand_worked():
    # state 0 visited 4 s, teacher idle in 3 of them -> 3/4 (the text's reading), 1 - 3/4 (the
    # formula as printed); state 1: idle 1 of 2 -> 0.5; state 2 never visited: the overall rate
    path = jnp.array([[0, 0, 0, 0, 1, 1]])
    omega = jnp.array([[4, 4, 4, 2, 4, 3]])
    r = planning.reward_eq2(path, omega, jnp.ones((1, 6)), 3)
    np.testing.assert_allclose(np.asarray(r), [0.75, 0.5, 4 / 6])
    printed = planning.reward_eq2(path, omega, jnp.ones((1, 6)), 3, kind="as_printed")
    np.testing.assert_allclose(np.asarray(printed), [0.25, 0.5, 2 / 6])
    # paired with the state before: (V_0..V_4) = 0 0 0 0 1 with Omega_1..5 = 4 4 2 4 3 ->
    # state 0 idle in 3 of 4 (seconds 1, 2, 4), state 1 in 0 of 1 (second 5)
    before = planning.reward_eq2(path, omega, jnp.ones((1, 6)), 3, pairing="before")
    np.testing.assert_allclose(np.asarray(before), [0.75, 0.0, 3 / 5])
    with pytest.raises(ValueError, match="must be one of no_intervention, as_printed"):
        planning.reward_eq2(path, omega, jnp.ones((1, 6)), 3, kind="eq2")


def test_shrunk_transitions_and_counts_by_hand():
    # 2 states, actions repeat (0) and none (4): none's row of state 0 is (0.8, 0.2); repeat was
    # seen 2 s in state 0, both to state 1; with alpha = 2: (0 + 2 * 0.8, 2 + 2 * 0.2) / 4
    P = jnp.tile(jnp.eye(2), (5, 1, 1)).at[4, 0].set(jnp.array([0.8, 0.2]))
    counts = jnp.zeros((5, 2, 2)).at[0, 0, 1].set(2.0)
    out = np.asarray(planning.shrink_transitions(P, counts, 2.0))
    np.testing.assert_allclose(out[0, 0], [0.4, 0.6])
    np.testing.assert_allclose(out[1, 0], [0.8, 0.2])  # never seen: the no-action row
    np.testing.assert_allclose(out[4], np.asarray(P[4]))  # no action's rows are kept
    np.testing.assert_allclose(np.asarray(planning.shrink_transitions(P, counts, 0.0))[1],
                               np.eye(2))  # alpha 0, never seen: the estimate as it is
    # the E-step's expected counts, normalised, are the next EM transitions
    init, trans, emis, obs, act = _tiny_hmm(2, K=3, P=2, T=6, A=2)
    params = iohmm.HMMParams(jnp.asarray(init), jnp.asarray(trans),
                             jnp.asarray(emis[:, :1]))
    o = jnp.asarray(obs % 2, jnp.float32)[None, :, None]
    a, m, w = jnp.asarray(act)[None], jnp.ones((1, 6), bool), jnp.ones(1)
    n = np.asarray(iohmm.expected_counts(params, o, a, m, w))
    nxt, _ = iohmm.em_step(params, o, a, m, w)
    seen = n.sum(-1) > 0
    np.testing.assert_allclose((n / np.maximum(n.sum(-1, keepdims=True), 1e-30))[seen],
                               np.asarray(nxt.transitions)[seen], atol=1e-5)
    assert n.sum() == pytest.approx(5.0, abs=1e-4)  # one transition per second after the first


def test_action_cost_keeps_the_robot_idle_where_acting_buys_little():
    # state 0 -> acting reaches state 1 (reward 1) with p 0.55 instead of 0.5: worth 0.05 now
    P = jnp.tile(jnp.array([[0.5, 0.5], [0.5, 0.5]]), (5, 1, 1)).at[0, 0].set(
        jnp.array([0.45, 0.55]))
    r = jnp.array([0.0, 1.0])
    free = planning.policy_iteration(P, planning.state_action_reward(P, r), 0.0)[0]
    costly = planning.policy_iteration(P, planning.state_action_reward(P, r, 0.1), 0.0)[0]
    assert list(np.asarray(free)) == [0, 4] and list(np.asarray(costly)) == [4, 4]
    np.testing.assert_allclose(np.asarray(planning.state_action_reward(P, r, 0.1))[0],
                               [0.45, 0.4, 0.4, 0.4, 0.5])


def test_boltzmann_policy_by_hand():
    """The deployed policy: softmax(Q / T) per state, computed here from its definition; the
    one-hot of the deterministic policy at T = 0, which keeps policy iteration's tie on "no
    action" where a softmax (or its T -> 0 limit) splits it."""
    q = jnp.array([[1.0, 0.9, 0.9, 0.9, 1.0],   # acting ties with doing nothing
                   [0.2, 0.5, 0.1, 0.3, 0.4]])
    policy = jnp.array([4, 1])
    T = 0.1
    e = np.exp(np.asarray(q) / T)
    np.testing.assert_allclose(np.asarray(planning.boltzmann(q, policy, T)),
                               e / e.sum(-1, keepdims=True), rtol=1e-5)
    # row 1: exp(0) / (exp(0) + exp(-0.1/T) * 3 + exp(-0.4/T))... the best action's share
    assert float(planning.boltzmann(q, policy, T)[1, 1]) == pytest.approx(
        1 / (1 + np.exp(-1) + np.exp(-2) + np.exp(-3) + np.exp(-4)), rel=1e-5)
    np.testing.assert_array_equal(np.asarray(planning.boltzmann(q, policy, 0.0)),
                                  np.eye(5)[[4, 1]])
    cold = np.asarray(planning.boltzmann(q, policy, 1e-4))
    np.testing.assert_allclose(cold[0], [0.5, 0, 0, 0, 0.5], atol=1e-6)  # the tie split


_plan_values, _plan_soft = jax.jit(planning.plan_values), jax.jit(planning.plan_soft)


@pytest.mark.parametrize("seed", [0, 1])
def test_plan_values_satisfy_bellman_optimality(seed):
    """plan_values' Q is the fixed point Q = R + gamma P max_a Q of the planned (shrunk, costed)
    MDP, its policy the greedy one; plan_soft at T = 0 deploys that policy."""
    rng = np.random.default_rng(seed)
    K, A, gamma = 3, 5, 0.8
    P = jnp.asarray(rng.dirichlet(np.ones(K), size=(A, K)), jnp.float32)
    counts = jnp.asarray(rng.random((A, K, K)) * 3, jnp.float32)
    r = jnp.asarray(rng.random(K), jnp.float32)
    plan = planning.Planning(*map(jnp.float32, (gamma, 2.0, 0.05, 0.0)))
    policy, q = _plan_values(P, counts, r, plan)
    Ps = planning.shrink_transitions(P, counts, 2.0)
    rsa = planning.state_action_reward(Ps, r, 0.05)
    bellman = rsa + gamma * jnp.einsum("ask,k->sa", Ps, q.max(-1))
    np.testing.assert_allclose(np.asarray(q), np.asarray(bellman), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(q)[np.arange(K), np.asarray(policy)],
                                  np.asarray(q).max(-1))
    _, probs = _plan_soft(P, counts, r, plan)
    np.testing.assert_array_equal(np.asarray(probs), np.eye(A)[np.asarray(policy)])


@pytest.mark.parametrize("seed", [0, 1])
def test_policy_iteration_is_optimal_by_enumeration(seed):
    rng = np.random.default_rng(seed)
    K, A, gamma = 3, 4, 0.9
    P = jnp.asarray(rng.dirichlet(np.ones(K) * 0.5, size=(A, K)), jnp.float32)
    R = planning.state_action_reward(P, jnp.asarray(rng.random(K), jnp.float32), 0.05 * seed)
    policy, v, _ = planning.policy_iteration(P, R, gamma)
    values = [np.asarray(planning.policy_evaluation(P, R, jnp.array(pi), gamma))
              for pi in itertools.product(range(A), repeat=K)]
    best = np.max(values, axis=0)  # the optimal V is the pointwise max over policies
    np.testing.assert_allclose(np.asarray(v), best, atol=1e-4)
    vi_policy, vi_v = planning.value_iteration(P, R, gamma, tol=1e-7)
    np.testing.assert_allclose(np.asarray(vi_v), best, atol=1e-3)
    np.testing.assert_allclose(
        np.asarray(planning.policy_evaluation(P, R, vi_policy, gamma)), best, atol=1e-4)


def test_soft_policy_likelihood_by_hand():
    """planning_cv.soft_loglik against a loop over seconds: P(a) = (1 - eps) sum_s b(s)
    [pi(s) = a] + eps q(a), q the weighted teacher frequencies (add-one), eps the grid's best on
    the weighted sessions; eps = 1 is the marginal, so no policy scores below it in training."""
    from mjxcoach.imitation import planning_cv

    rng = np.random.default_rng(0)
    N, T, K, A = 3, 7, 3, 5
    beliefs = rng.dirichlet(np.ones(K), (N, T)).astype(np.float32)
    policies = np.array([[4, 3, 4], [0, 1, 2], [4, 4, 4]], np.int32)
    soft = rng.dirichlet(np.ones(A), (K,)).astype(np.float32)  # a Boltzmann-like policy
    teacher = rng.integers(0, A, (N, T)).astype(np.int32)
    mask = np.ones((N, T), bool)
    mask[2, 5:] = False
    weight = np.array([1.0, 1.0, 0.0], np.float32)
    ll, eps, marg = planning_cv.soft_loglik(jnp.asarray(beliefs), jnp.asarray(policies),
                                            jnp.asarray(teacher), jnp.asarray(mask),
                                            jnp.asarray(weight))
    counts = np.bincount(teacher[:2][mask[:2]], minlength=A)
    q = (counts + 1) / (counts.sum() + A)
    probs = np.concatenate([np.eye(A, dtype=np.float32)[policies], soft[None]])
    soft_ll, soft_eps, _ = planning_cv.soft_loglik(
        jnp.asarray(beliefs), jnp.asarray(probs), jnp.asarray(teacher), jnp.asarray(mask),
        jnp.asarray(weight))
    # a deterministic policy [K] and its one-hot [K, A] are the same policy
    np.testing.assert_allclose(np.asarray(soft_ll)[:3], np.asarray(ll), rtol=1e-6)
    ll, eps = soft_ll, soft_eps
    for g, pol in enumerate(probs):
        def per_session(e, pol=pol):
            return np.array([sum(np.log((1 - e) * sum(beliefs[n, t, s] * pol[s, teacher[n, t]]
                                                       for s in range(K))
                                        + e * q[teacher[n, t]])
                                 for t in range(T) if mask[n, t]) for n in range(N)])
        train = [per_session(e)[:2].sum() for e in planning_cv.EPSILONS]
        best = planning_cv.EPSILONS[int(np.argmax(train))]
        assert float(eps[g]) == pytest.approx(best)
        np.testing.assert_allclose(np.asarray(ll[g]), per_session(best), rtol=1e-5)
        assert max(train) >= per_session(1.0)[:2].sum() - 1e-9
    np.testing.assert_allclose(np.asarray(marg), [sum(np.log(q[teacher[n, t]]) for t in range(T)
                                                       if mask[n, t]) for n in range(N)],
                               rtol=1e-5)


@pytest.mark.slow  # two nested cross-validations (one compile)
def test_nested_cv_never_sees_the_held_out_child():
    """Child 0's held-out policy, setting and probabilities come from fits and choices that
    weight it zero: changing its teacher actions changes none of them, while the deployable
    choice's scores (which do score child 0) move."""
    from mjxcoach.config import get_config
    from mjxcoach.imitation import evaluate, planning_cv, triad

    c = get_config("quick", {
        "imitation.cohort.num_children": 3, "imitation.cohort.session_seconds": (60, 60),
        "imitation.evaluate.rhythm_window_s": 60, "imitation.indirect.num_states": 2,
        "imitation.indirect.em_iters": 3, "imitation.indirect.restarts": 2,
        "imitation.indirect.cv_priors": (0.0, 10.0), "imitation.indirect.cv_costs": (0.0, 0.05),
        "imitation.indirect.cv_gammas": (0.9,),
        "imitation.indirect.cv_temperatures": (0.0, 0.01)}).imitation
    sessions, _ = triad.simulate_cohort(c, jax.random.key(2))
    spec = evaluate.IndirectSpec.from_config(c.indirect)
    a = planning_cv.nested_cv(jax.random.key(0), sessions, spec, c.indirect, 0)
    teacher = np.asarray(sessions.teacher_action).copy()
    teacher[0] = np.where(teacher[0] == 4, 3, 4)  # child 0 (session 0): every second flipped
    b = planning_cv.nested_cv(jax.random.key(0), sessions._replace(teacher_action=teacher), spec,
                              c.indirect, 0)
    assert len(a.settings) == 2 * 2 * 2 + 1 and a.settings[-1] == (0.0, 0.0, 0.9, 0.0)
    assert a.settings[0] == (10.0, 0.05, 0.9, 0.0)  # the most cautious first
    assert a.settings[4] == (10.0, 0.05, 0.9, 0.01)  # then the same at the next temperature
    assert a.fold_chosen[0] == b.fold_chosen[0]
    np.testing.assert_array_equal(a.fold_policies[0], b.fold_policies[0])
    np.testing.assert_array_equal(a.fold_policy_probs[0], b.fold_policy_probs[0])
    # the acting shares are the deployed (Boltzmann) policies' expected ones
    beliefs = np.asarray(iohmm.prior_beliefs(a.hmm, jnp.asarray(sessions.observations),
                                             jnp.asarray(sessions.action),
                                             jnp.asarray(sessions.mask)))
    m = np.asarray(sessions.mask)
    for g in (a.chosen, len(a.settings) - 1):
        share = (beliefs[m] @ (1.0 - a.full_policy_probs[g][:, 4])).mean()
        assert a.full_acting[g] == pytest.approx(share, abs=1e-5)
    np.testing.assert_array_equal(a.policy_probs, a.full_policy_probs[a.chosen])
    np.testing.assert_allclose(a.probs[0], b.probs[0], atol=1e-6)
    assert not np.allclose(a.loco_score, b.loco_score)


def test_planning_settings_and_their_config_errors():
    """The candidates cv plans (temperature outermost, the deterministic ones first), fixed's
    one setting with its temperature, the plain MDP last and deterministic; a bad temperature
    is a one-line error naming the field and what is allowed."""
    from mjxcoach.config import ConfigError, get_config
    from mjxcoach.imitation import planning_cv

    ind = get_config("quick", {"imitation.indirect.cv_priors": (1.0,),
                               "imitation.indirect.cv_costs": (0.0, 0.1),
                               "imitation.indirect.cv_gammas": (0.9,),
                               "imitation.indirect.cv_temperatures": (0.05, 0.0)})
    ind = ind.imitation.indirect
    assert planning_cv.settings(ind) == [(1.0, 0.1, 0.9, 0.0), (1.0, 0.0, 0.9, 0.0),
                                         (1.0, 0.1, 0.9, 0.05), (1.0, 0.0, 0.9, 0.05),
                                         (0.0, 0.0, 0.9, 0.0)]
    fixed = get_config("quick", {"imitation.indirect.planning": "fixed",
                                 "imitation.indirect.temperature": 0.02}).imitation.indirect
    assert planning_cv.settings(fixed) == [(10.0, 0.05, 0.9, 0.02), (0.0, 0.0, 0.9, 0.0)]
    assert planning.Planning.from_config(fixed) == planning_cv.as_planning(
        planning_cv.settings(fixed)[0])
    for override, allowed in (({"imitation.indirect.temperature": -0.1}, r"must be in \[0\.0"),
                              ({"imitation.indirect.cv_temperatures": (0.0, -1.0)},
                               "must be a non-empty tuple of numbers >= 0"),
                              ({"imitation.indirect.cv_temperatures": ()}, "non-empty"),
                              ({"imitation.indirect.planning": "soft"},
                               "must be one of cv, fixed")):
        field = next(iter(override)).replace(".", r"\.")
        with pytest.raises(ConfigError, match=field + ".*" + allowed):
            get_config("quick", override)
