"""Evaluation of the paper's section VI: Table I, Table II, Fig. 5 and the rhythm of teaching.

* Table I: leave-one-child-out (LOCO). Each child's probabilities come from the model fitted on the
  other children; per action, the Pearson correlation, pooled over every real second of every
  held-out child, between P(action) and the joint action's 0/1 series smoothed by a Gaussian
  kernel of standard deviation ``smooth_sigma_s`` = 2 s (truncated at 4 sigma, within a session).
* Table II: for each action versus the rest, a binary logistic model on one feature group (one
  channel over its 16 scales); the group with the best LOCO correlation is the first, then the
  second group that does best together with the first.
* Fig. 5: P(action) of the direct model and the coded rate against the time since the last event
  of the action's most salient channel: the first group Table II selects for it (the paper's
  channel if none is selected).
* Rhythm: the power spectrum |FFT|^2 of the binary action / no-action series over non-overlapping
  2-minute windows, averaged over windows; cosine similarity of the demonstrations' spectrum with
  each model's (from action series sampled from its LOCO probabilities) and with the robot's
  fixed-frequency baseline. As in the paper the spectra keep the 0-frequency term (which alone
  makes any two spectra similar); ``*_demeaned`` values drop each window's mean first.

The model fits are jitted once per shape and run over folds, ridges and candidate groups with
``lax.map`` in batches of ``batch_size`` (vmapped inside a batch; 0 = all at once, the GPU choice).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.imitation import features as features_lib
from mjxcoach.imitation import iohmm, logistic, planning
from mjxcoach.imitation.data import ACTIONS, FEEDBACK, HINT, NONE, NUM_ACTIONS, REPEAT, Sessions


class Evaluation(NamedTuple):
    direct_probs: np.ndarray  # [N, T, 5] LOCO
    indirect_probs: np.ndarray  # [N, T, 5] LOCO
    table1: dict  # action -> {"direct": r, "indirect": r}; plus "Average"
    ridge_sweep: dict  # ridge -> [5] direct correlations
    table2: dict  # action -> (first group, second group) indices into features.GROUP_LABELS
    selection_scores: np.ndarray  # [5, 2, 8] LOCO correlation of each candidate group per round
    rhythm: dict
    relationships: dict  # Fig. 5 curves
    indirect_policies: np.ndarray  # [C, K] the policy fitted for each fold
    indirect_rewards: np.ndarray  # [C, K]
    direct_model: logistic.LogisticParams  # fitted on every session (the deployable model)
    indirect_model: tuple  # (HMMParams, policy [K]) fitted on every session


def _batched_map(f, xs, batch_size: int):
    if batch_size <= 0:
        return jax.vmap(f)(xs)
    return jax.lax.map(f, xs, batch_size=batch_size)


def gaussian_smooth(x, mask, sigma: float):
    """[N, T] series -> smoothed [N, T] (zero outside the mask; kernel sums to 1)."""
    half = max(int(np.ceil(4 * sigma)), 1)
    k = jnp.exp(-0.5 * (jnp.arange(-half, half + 1) / sigma) ** 2)
    k = k / k.sum()
    xm = jnp.where(mask, x, 0.0)
    out = jax.vmap(lambda s: jnp.convolve(s, k, mode="same"))(xm)
    return jnp.where(mask, out, 0.0)


def weighted_corr(a, b, w):
    """Pearson correlation of a and b with weights w (all [...]) -> scalar; NaN where either
    side is constant (a weighted standard deviation below 1e-6): a model that never changes its
    prediction, or an action that is never coded, has no correlation, not a zero one."""
    tot = jnp.maximum(w.sum(), 1e-12)
    ma, mb = (w * a).sum() / tot, (w * b).sum() / tot
    cov = (w * (a - ma) * (b - mb)).sum()
    va, vb = (w * (a - ma) ** 2).sum(), (w * (b - mb) ** 2).sum()
    defined = (va > 1e-12 * tot) & (vb > 1e-12 * tot)
    return jnp.where(defined, cov / jnp.sqrt(jnp.maximum(va * vb, 1e-30)), jnp.nan)


def _held_out(per_fold, child):
    """[C, N, T, ...] predictions of each fold -> [N, T, ...] each session's own fold."""
    return per_fold[child, jnp.arange(child.shape[0])]


@functools.cache
def _direct_loco_fn(C: int, max_iter: int, tol: float, batch_size: int):
    """Folds 0..C-1 hold out that child; fold C holds out none (the deployable model)."""

    @jax.jit
    def run(feats, action, mask, child, ridges):
        N, T, D = feats.shape
        x = feats.reshape(N * T, D)
        y = action.reshape(-1)

        def one(args):
            fold, ridge = args
            w = (mask & (child[:, None] != fold)).reshape(-1).astype(x.dtype)
            params, info = logistic.fit(x, y, w, ridge, NUM_ACTIONS, max_iter, tol)
            return logistic.predict_proba(params, feats), params, info.num_iter

        R = ridges.shape[0]
        folds = jnp.tile(jnp.arange(C + 1), R)
        rs = jnp.repeat(ridges, C + 1)
        probs, params, iters = _batched_map(one, (folds, rs), batch_size)
        probs = probs.reshape(R, C + 1, N, T, NUM_ACTIONS)[:, :C]
        full = jax.tree.map(lambda a: a.reshape(R, C + 1, *a.shape[1:])[:, C], params)
        return jax.vmap(lambda p: _held_out(p, child))(probs), full, iters.reshape(R, C + 1)

    return run


@functools.cache
def _selection_fn(C: int, S: int, newton_iters: int, batch_size: int, sigma: float):
    """Sequential group selection for all 5 actions (one-vs-rest), both rounds."""
    G = features_lib.NUM_CHANNELS

    @jax.jit
    def run(feats, action, mask, child, ridge):
        N, T, D = feats.shape
        groups = feats.reshape(N, T, G, S)
        targets = jax.nn.one_hot(action, NUM_ACTIONS)  # [N, T, 5]
        smooth = jax.vmap(lambda a: gaussian_smooth(targets[..., a], mask, sigma))(
            jnp.arange(NUM_ACTIONS))  # [5, N, T]

        def score(a, g1, g2):
            """LOCO correlation of the binary model for action a on groups g1 (+ g2 if >= 0)."""
            x2 = jnp.where(g2 >= 0, groups[:, :, jnp.maximum(g2, 0)], 0.0)
            x = jnp.concatenate([groups[:, :, g1], x2], -1)  # [N, T, 2S]
            y = (action == a).astype(jnp.int32).reshape(-1)
            xf = x.reshape(N * T, 2 * S)

            def fold(c):
                w = (mask & (child[:, None] != c)).reshape(-1).astype(xf.dtype)
                beta, b = logistic.fit_binary(xf, y, w, ridge, newton_iters)
                return jax.nn.sigmoid(x @ beta + b)

            per_fold = jax.vmap(fold)(jnp.arange(C))
            p = _held_out(per_fold, child)
            return weighted_corr(p, smooth[a], mask.astype(p.dtype))

        def round_scores(first):
            a_idx = jnp.repeat(jnp.arange(NUM_ACTIONS), G)
            g_idx = jnp.tile(jnp.arange(G), NUM_ACTIONS)
            if first is None:
                g1, g2 = g_idx, jnp.full_like(g_idx, -1)
            else:
                g1, g2 = first[a_idx], g_idx
            out = _batched_map(lambda t: score(*t), (a_idx, g1, g2), batch_size)
            return out.reshape(NUM_ACTIONS, G)

        def pick(scores):  # -1 where no group has a defined score (e.g. the action never occurs)
            best = jnp.argmax(jnp.nan_to_num(scores, nan=-2.0), -1)
            return jnp.where(jnp.all(jnp.isnan(scores), -1), -1, best)

        s1 = round_scores(None)
        first = pick(s1)
        s2 = round_scores(jnp.maximum(first, 0))
        s2 = jnp.where((jax.nn.one_hot(first, G) > 0) | (first[:, None] < 0), jnp.nan, s2)
        second = pick(s2)
        return first, second, jnp.stack([s1, s2], 1)

    return run


def fit_indirect(key, obs, action, teacher_action, mask, weight, gamma, K: int, iters: int,
                 restarts: int, kind: str, reward: str):
    """The indirect approach on weighted sessions: EM for the action-conditioned HMM, Viterbi
    paths, the reward of eq. 2, the MDP of the learned transitions, policy iteration.
    Returns (HMM params, policy (K,), reward (K,))."""
    params, _, _ = iohmm.fit_em(key, obs, action, mask, weight, K, NUM_ACTIONS, iters, restarts,
                                kind)
    path = iohmm.viterbi_paths(params, obs, action, mask, kind)
    r = planning.reward_eq2(path, teacher_action, mask * weight[:, None], K, reward)
    P = jnp.exp(params.log_transitions)
    P = P / P.sum(-1, keepdims=True)
    policy, _, _ = planning.policy_iteration(P, planning.state_action_reward(P, r), gamma)
    return params, policy, r


@functools.cache
def _indirect_loco_fn(C: int, K: int, iters: int, restarts: int, kind: str, reward: str,
                      batch_size: int):
    """Folds 0..C-1 hold out that child; fold C holds out none (the deployable model)."""

    @jax.jit
    def run(key, obs, action, teacher_action, mask, child, gamma):
        def fold(args):
            c, k = args
            weight = (child != c).astype(jnp.float32)
            params, policy, r = fit_indirect(k, obs, action, teacher_action, mask, weight, gamma,
                                             K, iters, restarts, kind, reward)
            probs = iohmm.action_probabilities(params, policy, obs, action, mask, kind)
            return probs, params, policy, r

        keys = jax.random.split(key, C + 1)
        probs, params, policies, rewards = _batched_map(fold, (jnp.arange(C + 1), keys),
                                                        batch_size)
        full = jax.tree.map(lambda a: a[C], (params, policies))
        return _held_out(probs[:C], child), policies[:C], rewards[:C], full

    return run


def _num_children(sessions: Sessions) -> int:
    return int(np.max(np.asarray(sessions.child))) + 1


def mean_of_defined(x) -> float:
    """Mean over the non-NaN entries (NaN if none): Table I's average skips undefined cells."""
    x = np.asarray(x, np.float64)
    return float(np.mean(x[~np.isnan(x)])) if np.any(~np.isnan(x)) else float("nan")


def table1_jax(probs, action, mask, sigma: float):
    """[N, T, 5] probabilities -> [5] pooled correlations with the smoothed actions (jittable)."""
    targets = jax.nn.one_hot(action, NUM_ACTIONS)
    w = mask.astype(jnp.float32)
    return jnp.stack([weighted_corr(probs[..., a], gaussian_smooth(targets[..., a], mask, sigma), w)
                      for a in range(NUM_ACTIONS)])


def table1_correlations(probs, sessions: Sessions, sigma: float):
    """Table I column as numpy: [N, T, 5] probabilities -> [5]."""
    return np.asarray(table1_jax(jnp.asarray(probs, jnp.float32), jnp.asarray(sessions.action),
                                 jnp.asarray(sessions.mask), sigma), np.float64)


def power_spectrum(binary, mask, window: int, demean: bool = False):
    """[N, T] 0/1 (numpy), mask -> mean |rfft|^2 over the full non-overlapping windows."""
    specs = []
    for n in range(binary.shape[0]):
        L = int(mask[n].sum())
        for start in range(0, L - window + 1, window):
            w = binary[n, start:start + window].astype(np.float64)
            if demean:
                w = w - w.mean()
            specs.append(np.abs(np.fft.rfft(w)) ** 2)
    return np.mean(specs, 0) if specs else np.full(window // 2 + 1, np.nan)


def cosine(a, b) -> float:
    """Cosine similarity; NaN where a spectrum is undefined (no full window) or zero (a series
    with no rhythm, e.g. a robot that acts every second, once each window's mean is removed)."""
    norm = np.linalg.norm(a) * np.linalg.norm(b)
    if not np.isfinite(norm) or norm < 1e-30:
        return float("nan")
    return float(a @ b / norm)


def rhythm(sessions: Sessions, model_probs: dict, window: int, samples: int, seed: int = 0):
    """Cosine similarity of the action/no-action spectra: demonstrations vs each model and vs the
    robot's fixed-frequency baseline."""
    mask = np.asarray(sessions.mask)
    demo = (np.asarray(sessions.action) != NONE) & mask
    base = (np.asarray(sessions.robot_action) != NONE) & mask
    rng = np.random.default_rng(seed)
    out, spectra = {}, {}
    for demean in (False, True):
        sfx = "_demeaned" if demean else ""
        spectra["demonstrations" + sfx] = power_spectrum(demo, mask, window, demean)
        spectra["baseline" + sfx] = power_spectrum(base, mask, window, demean)
        for name, probs in model_probs.items():
            p_act = 1.0 - np.asarray(probs)[..., NONE]
            draws = [(rng.random(p_act.shape) < p_act) & mask for _ in range(samples)]
            spectra[name + sfx] = np.mean(
                [power_spectrum(d, mask, window, demean) for d in draws], 0)
        for name in ("baseline", *model_probs):
            out[name + sfx] = cosine(spectra["demonstrations" + sfx], spectra[name + sfx])
    out["window_s"] = window
    out["num_windows"] = int(sum(int(m.sum()) // window for m in mask))
    return out, spectra


def seconds_since(x, mask, cap: int = 30):
    """[N, T] 0/1 -> seconds since the channel was last on, strictly before t (cap + 1 if never
    within ``cap``)."""
    N, T = x.shape
    out = np.full((N, T), cap + 1)
    for n in range(N):
        last = -10**9
        for t in range(T):
            out[n, t] = min(t - last, cap + 1)
            if x[n, t] and mask[n, t]:
                last = t
    return out


# Fig. 5's three actions; each is drawn against its most salient channel, the first feature group
# Table II selects for it; the paper's channel where no group was selected (an action never coded)
FIG5 = ((REPEAT, "Repeat object name"), (FEEDBACK, "Give feedback"), (HINT, "Give a hint"))
PAPER_SALIENT = {REPEAT: 4, FEEDBACK: 0, HINT: 0}  # name said, correct answer, correct answer


def salient_channels(table2_first) -> dict:
    """action -> channel for Fig. 5: Table II's first group (``table2_first[action]``), or the
    paper's channel (:data:`PAPER_SALIENT`) where it is -1."""
    return {a: int(table2_first[a]) if int(table2_first[a]) >= 0 else PAPER_SALIENT[a]
            for a, _ in FIG5}


def relationships(probs, sessions: Sessions, channels: dict | None = None, cap: int = 30):
    """Fig. 5 curves: for each action of :data:`FIG5` and its channel (``channels``, default
    :data:`PAPER_SALIENT`), mean model P(action) and the coded rate per value of 'seconds since
    the channel was last on'."""
    channels = PAPER_SALIENT if channels is None else channels
    chans = np.asarray(features_lib.channels(sessions.observations, sessions.action))
    mask = np.asarray(sessions.mask)
    act = np.asarray(sessions.action)
    out = {}
    for a, title in FIG5:
        c = channels[a]
        since = seconds_since(chans[..., c] > 0, mask, cap)
        xs, model, coded, count = [], [], [], []
        for v in range(1, cap + 2):
            sel = (since == v) & mask
            if sel.sum() == 0:
                continue
            xs.append(v)
            model.append(float(np.asarray(probs)[..., a][sel].mean()))
            coded.append(float((act[sel] == a).mean()))
            count.append(int(sel.sum()))
        label = features_lib.GROUP_LABELS[c]
        out[ACTIONS[a]] = dict(title=title, xlabel=f"s since: {label}", channel=label,
                               seconds=xs, model=model, coded=coded, count=count)
    return out


def evaluate(config, sessions: Sessions, key) -> Evaluation:
    """Everything of section VI for one cohort. ``config`` is the imitation section."""
    d, ind, ev = config.direct, config.indirect, config.evaluate
    S = int(d.num_scales)
    C = _num_children(sessions)
    bs = int(ev.batch_size)
    s = Sessions(*map(jnp.asarray, sessions))
    feats = features_lib.session_features(s, S)
    ridges = tuple(sorted(set(float(r) for r in d.ridges) | {float(d.ridge)}))

    direct_all, direct_full, _ = _direct_loco_fn(C, int(d.max_iter), float(d.tol), bs)(
        feats, s.action, s.mask, s.child, jnp.asarray(ridges, jnp.float32))
    direct_all = np.asarray(direct_all)
    i_ridge = ridges.index(float(d.ridge))
    direct = direct_all[i_ridge]
    direct_model = jax.tree.map(lambda a: np.asarray(a[i_ridge]), direct_full)
    k_ind, _ = jax.random.split(key)
    indirect, policies, rewards, (hmm_full, policy_full) = _indirect_loco_fn(
        C, int(ind.num_states), int(ind.em_iters), int(ind.restarts), ind.emission, ind.reward,
        bs)(k_ind, s.observations, s.action, s.teacher_action, s.mask, s.child,
            jnp.float32(ind.gamma))
    indirect = np.asarray(indirect)
    first, second, scores = _selection_fn(C, S, int(ev.selection_newton_iters), bs,
                                          float(ev.smooth_sigma_s))(
        feats, s.action, s.mask, s.child, jnp.float32(ev.selection_ridge))

    sigma = float(ev.smooth_sigma_s)
    r_dir = table1_correlations(direct, sessions, sigma)
    r_ind = table1_correlations(indirect, sessions, sigma)
    table1 = {a: {"direct": float(r_dir[i]), "indirect": float(r_ind[i])}
              for i, a in enumerate(ACTIONS)}
    # the average over the actions that have a correlation (an action never coded has none)
    table1["Average"] = {"direct": mean_of_defined(r_dir), "indirect": mean_of_defined(r_ind)}
    sweep = {r: table1_correlations(direct_all[i], sessions, sigma).tolist()
             for i, r in enumerate(ridges)}
    table2 = {a: (int(first[i]), int(second[i])) for i, a in enumerate(ACTIONS)}
    rh, spectra = rhythm(sessions, {"direct": direct, "indirect": indirect},
                         int(ev.rhythm_window_s), int(ev.rhythm_samples))
    rh["spectra"] = {k: v.tolist() for k, v in spectra.items()}
    return Evaluation(direct, indirect, table1, sweep, table2, np.asarray(scores), rh,
                      relationships(direct, sessions, salient_channels(first)),
                      np.asarray(policies), np.asarray(rewards),
                      direct_model, (jax.tree.map(np.asarray, hmm_full), np.asarray(policy_full)))
