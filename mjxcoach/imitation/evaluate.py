"""Evaluation of the paper's section VI: Table I, Table II, Fig. 5 and the rhythm of teaching.

**The target** (``evaluate.target``): one label for training and scoring. The paper scores its
models against "a smoothed version of the actual actions of the teacher" (section VI-A);
``teacher`` (default) is that: the teacher's own actions, without the robot's reminders, and the
direct model is fitted to the same labels. ``merged`` is the triad's merged action, teacher or
robot (section V: "five possible actions that can be performed by either the teacher or RUBI"),
whose "repeat" is mostly the robot's own 10 s clock: the direct model is then fitted to and scored
against that. The features see the merged action channels either way (the history of what was
done, by whom ever). Table I and Table II also score against the other target (``*_other``), with
the models as fitted; Fig. 5 and the rhythm follow the target. The indirect model's HMM moves on
the merged action (the robot's actions move the triad too) and its reward reads the teacher's own
(eq. 2's Omega), whatever the target.

* Table I: leave-one-child-out (LOCO). Each child's probabilities come from the model fitted on the
  other children; per action, the Pearson correlation, pooled over every real second of every
  held-out child, between P(action) and the target's 0/1 series smoothed by a Gaussian kernel
  (truncated at 4 sigma, within a session). "Temporal smoothing is performed using a Gaussian
  kernel of width 2 seconds": ``evaluate.smooth_width`` reads that width as the kernel's
  standard deviation (``sigma``, default: the bandwidth of a Gaussian smoothing kernel, as kernel
  smoothing names it) or as its full width at half maximum (``fwhm``: sigma = 2 s / 2.355).
* Table I's indirect columns: ``indirect``, each child's probabilities from the policy planned
  with the settings chosen without that child (:mod:`~mjxcoach.imitation.planning_cv`, nested
  cross-validation), and ``plain_mdp``, the paper's MDP (no transition prior, no action cost) on
  the same HMMs.
* Table II: for each action versus the rest, a binary logistic model on one feature group (one
  channel over its 16 scales); the group with the best LOCO correlation is the first, then the
  second group that does best together with the first.
* Fig. 5: P(action) of the direct model and the target's rate against the time since the last
  event of the action's most salient channel: the first group Table II selects for it (the
  paper's channel if none is selected).
* Rhythm: the power spectrum |FFT|^2 of the target's binary action / no-action series over
  non-overlapping 2-minute windows, averaged over windows; cosine similarity of the
  demonstrations' spectrum with each model's (from action series sampled from its LOCO
  probabilities), with the robot's fixed-frequency baseline and with a **coin flip** at the
  demonstrations' action rate (independent seconds: its expected spectrum is flat, computed in
  closed form). The lead measure drops each window's mean first (``*_demeaned``): the paper's
  spectra keep the 0-frequency term, which alone makes any two sparse series similar (a coin
  flip scores above the paper's baseline on it), so that measure is reported second, beside the
  paper's three numbers. A spectrum averaged over windows has no phase: it cannot tell whether
  an action comes at the right moment. **Timing** (:func:`timing`) can: for each child channel,
  the target's action rate 1..10 s after the channel comes on (a lag profile) against each
  model's held-out P(action) there, scored as ``1 - SSE(model) / SSE(coin flip)`` (the coin
  flip's profile is flat at her rate). The verdict (:func:`rhythm_verdict`) says, per model and
  measure, whether it beats the coin flip.

The model fits are jitted once per shape and run over folds, ridges and candidate groups with
``lax.map`` in batches of ``batch_size`` (vmapped inside a batch; 0 = all at once, the GPU choice).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from mjxcoach.imitation import features as features_lib
from mjxcoach.imitation import iohmm, logistic, planning, planning_cv
from mjxcoach.imitation.data import (
    ACTIONS,
    FEEDBACK,
    HINT,
    NONE,
    NUM_ACTIONS,
    OBSERVATIONS,
    REPEAT,
    Sessions,
)

TARGETS = ("teacher", "merged")
SMOOTH_WIDTHS = ("sigma", "fwhm")


class Evaluation(NamedTuple):
    direct_probs: np.ndarray  # [N, T, 5] LOCO
    indirect_probs: np.ndarray  # [N, T, 5] held out: the deployable procedure (nested CV)
    plain_probs: np.ndarray  # [N, T, 5] LOCO: the paper's plain MDP on the same HMMs
    target: str  # what Table I / II score against (TARGETS); the other is in *_other
    table1: dict  # action -> {"direct": r, "indirect": r, "plain_mdp": r}; plus "Average"
    table1_other: dict  # the same against the other target
    ridge_sweep: dict  # ridge -> [5] direct correlations
    table2: dict  # action -> (first group, second group) indices into features.GROUP_LABELS
    table2_other: dict  # the same against the other target
    selection_scores: np.ndarray  # [5, 2, 8] LOCO correlation of each candidate group per round
    rhythm: dict
    relationships: dict  # Fig. 5 curves
    indirect_policies: np.ndarray  # [C, K] the procedure's policy for each fold
    indirect_rewards: np.ndarray  # [C, K]
    direct_model: logistic.LogisticParams  # fitted on every session (the deployable model)
    indirect_model: tuple  # (HMMParams, policy [K], its action probabilities as deployed [K, A])
    # fitted on every session
    indirect_diagnostics: dict  # what the deployable indirect model is (indirect_diagnostics)
    indirect_cv: planning_cv.IndirectCV  # the nested cross-validation of its planning


def smoothing_sigma(width: float, kind: str = "sigma") -> float:
    """The Gaussian's standard deviation for a smoothing width read as ``kind``
    (:data:`SMOOTH_WIDTHS`): the width itself, or a full width at half maximum."""
    if kind not in SMOOTH_WIDTHS:
        raise ValueError(f"smooth_width {kind!r}: must be one of {', '.join(SMOOTH_WIDTHS)}")
    return float(width) if kind == "sigma" else float(width) / (2.0 * np.sqrt(2.0 * np.log(2.0)))


def config_sigma(ev) -> float:
    """Table I's smoothing sigma from the ``imitation.evaluate`` section."""
    return smoothing_sigma(float(ev.smooth_width_s), ev.smooth_width)


def target_action(sessions: Sessions, target: str = "teacher"):
    """The [N, T] action series the direct model is fitted to and Table I scores against
    (:data:`TARGETS`)."""
    if target not in TARGETS:
        raise ValueError(f"target {target!r}: must be one of {', '.join(TARGETS)}")
    return sessions.teacher_action if target == "teacher" else sessions.action


def truth_probs(truth, target: str = "teacher"):
    """The simulator's ground-truth probabilities of ``target``'s action (a ``triad.Truth``):
    the teacher's own policy, or the merged one."""
    return truth.teacher_probs if target == "teacher" else truth.policy_probs


def other_target(target: str) -> str:
    return TARGETS[1 - TARGETS.index(target)]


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
def _direct_loco_fn(C: int, solver: logistic.Solver, batch_size: int, full: bool = True):
    """Folds 0..C-1 hold out that child; fold C holds out none (the deployable model), each
    fitted by ``solver``.
    ``full=False``: the held-out folds alone (the deployable model and its slot in the
    returned iterations are left out, as None and absent)."""
    F = C + 1 if full else C

    @jax.jit
    def run(feats, action, mask, child, ridges):
        N, T, D = feats.shape
        x = feats.reshape(N * T, D)
        y = action.reshape(-1)

        def one(args):
            fold, ridge = args
            w = (mask & (child[:, None] != fold)).reshape(-1).astype(x.dtype)
            params, info = solver.fit(x, y, w, ridge, NUM_ACTIONS)
            return logistic.predict_proba(params, feats), params, info.num_iter

        R = ridges.shape[0]
        folds = jnp.tile(jnp.arange(F), R)
        rs = jnp.repeat(ridges, F)
        probs, params, iters = _batched_map(one, (folds, rs), batch_size)
        probs = probs.reshape(R, F, N, T, NUM_ACTIONS)[:, :C]
        deployable = (jax.tree.map(lambda a: a.reshape(R, F, *a.shape[1:])[:, C], params)
                      if full else None)
        return (jax.vmap(lambda p: _held_out(p, child))(probs), deployable,
                iters.reshape(R, F))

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

        def score(a, g1, g2=None):
            """LOCO correlation of the binary model for action a on group g1 (and g2)."""
            x = groups[:, :, g1] if g2 is None else jnp.concatenate(
                [groups[:, :, g1], groups[:, :, g2]], -1)  # [N, T, S or 2S]
            y = (action == a).astype(jnp.int32).reshape(-1)
            xf = x.reshape(N * T, x.shape[-1])

            def fold(c):
                w = (mask & (child[:, None] != c)).reshape(-1).astype(xf.dtype)
                beta, b = logistic.fit_binary(xf, y, w, ridge, newton_iters)
                return jax.nn.sigmoid(x @ beta + b)

            per_fold = jax.vmap(fold)(jnp.arange(C))
            p = _held_out(per_fold, child)
            return weighted_corr(p, smooth[a], mask.astype(p.dtype))

        def round_scores(first):
            """The first round fits each group alone (S features); the second pairs each
            action's first group with each of the G - 1 others (2 S features), the first
            group's own cell NaN."""
            if first is None:
                a_idx = jnp.repeat(jnp.arange(NUM_ACTIONS), G)
                g_idx = jnp.tile(jnp.arange(G), NUM_ACTIONS)
                out = _batched_map(lambda t: score(*t), (a_idx, g_idx), batch_size)
                return out.reshape(NUM_ACTIONS, G)
            a_idx = jnp.repeat(jnp.arange(NUM_ACTIONS), G - 1)
            g1 = first[a_idx]
            g_idx = (g1 + 1 + jnp.tile(jnp.arange(G - 1), NUM_ACTIONS)) % G
            out = _batched_map(lambda t: score(*t), (a_idx, g1, g_idx), batch_size)
            return jnp.full((NUM_ACTIONS, G), jnp.nan).at[a_idx, g_idx].set(out)

        def pick(scores):  # -1 where no group has a defined score (e.g. the action never occurs)
            best = jnp.argmax(jnp.nan_to_num(scores, nan=-2.0), -1)
            return jnp.where(jnp.all(jnp.isnan(scores), -1), -1, best)

        s1 = round_scores(None)
        first = pick(s1)
        s2 = round_scores(jnp.maximum(first, 0))
        s2 = jnp.where(first[:, None] < 0, jnp.nan, s2)
        second = pick(s2)
        return first, second, jnp.stack([s1, s2], 1)

    return run


class IndirectSpec(NamedTuple):
    """The static settings of the indirect approach (``imitation.indirect``); the planning
    ones (:class:`~mjxcoach.imitation.planning.Planning`) are traced instead."""

    num_states: int
    em_iters: int
    restarts: int
    emission: str
    reward: str
    pairing: str
    parallel: bool = False  # the forward-backward passes as associative scans (``scan``)

    @classmethod
    def from_config(cls, ind) -> IndirectSpec:
        return cls(int(ind.num_states), int(ind.em_iters), int(ind.restarts), ind.emission,
                   ind.reward, ind.pairing, iohmm.parallel_scan(ind.scan))


def fit_indirect(key: jax.Array, obs: jax.Array, action: jax.Array, teacher_action: jax.Array,
                 mask: jax.Array, weight: jax.Array, plan: planning.Planning,
                 spec: IndirectSpec) -> tuple[iohmm.HMMParams, jax.Array, jax.Array, jax.Array]:
    """The indirect approach on weighted sessions: EM for the action-conditioned HMM, Viterbi
    paths, the reward of eq. 2, the MDP of the learned transitions (each action's rows shrunk
    toward the no-action rows, acting charged its cost), policy iteration, the Boltzmann policy
    at ``plan.temperature``.
    Returns (HMM params, deterministic policy (K,), reward (K,), the deployed policy's action
    probabilities (K, A); at temperature 0 the policy's one-hot)."""
    K, kind, par = spec.num_states, spec.emission, spec.parallel
    params, _, _ = iohmm.fit_em(key, obs, action, mask, weight, K, NUM_ACTIONS, spec.em_iters,
                                spec.restarts, kind, parallel=par)
    path = iohmm.viterbi_paths(params, obs, action, mask, kind)
    r = planning.reward_eq2(path, teacher_action, mask * weight[:, None], K, spec.reward,
                            spec.pairing)
    counts = iohmm.expected_counts(params, obs, action, mask, weight, kind, par)
    policy, probs = planning.plan_soft(params.transitions, counts, r, plan)
    return params, policy, r, probs


@functools.cache
def _indirect_loco_fn(C: int, spec: IndirectSpec, batch_size: int, full: bool = True):
    """Folds 0..C-1 hold out that child; fold C holds out none (the deployable model).
    ``full=False``: the held-out folds alone (the deployable model returned as None); each
    fold's key is the same either way."""
    F = C + 1 if full else C

    @jax.jit
    def run(key, obs, action, teacher_action, mask, child, plan):
        def fold(args):
            c, k = args
            weight = (child != c).astype(jnp.float32)
            params, policy, r, soft = fit_indirect(k, obs, action, teacher_action, mask, weight,
                                                   plan, spec)
            probs = iohmm.prior_beliefs(params, obs, action, mask, spec.emission,
                                        spec.parallel) @ soft
            return probs, params, policy, r

        keys = jax.random.split(key, C + 1)[:F]
        probs, params, policies, rewards = _batched_map(fold, (jnp.arange(F), keys),
                                                        batch_size)
        deployable = jax.tree.map(lambda a: a[C], (params, policies)) if full else None
        return _held_out(probs[:C], child), policies[:C], rewards[:C], deployable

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


def table1_correlations(probs: jax.Array | np.ndarray, sessions: Sessions, sigma: float,
                        target: str = "teacher") -> np.ndarray:
    """Table I column as numpy: [N, T, 5] probabilities -> [5], against ``target``."""
    action = jnp.asarray(target_action(sessions, target))
    return np.asarray(table1_jax(jnp.asarray(probs, jnp.float32), action,
                                 jnp.asarray(sessions.mask), sigma), np.float64)


def table1(probs: dict, sessions: Sessions, sigma: float, target: str) -> dict:
    """Table I against ``target`` for named [N, T, 5] probabilities: action -> {name: r}, plus
    "Average" over the actions that have a correlation (an action never coded has none)."""
    cols = {name: table1_correlations(p, sessions, sigma, target) for name, p in probs.items()}
    out = {a: {name: float(r[i]) for name, r in cols.items()} for i, a in enumerate(ACTIONS)}
    out["Average"] = {name: mean_of_defined(r) for name, r in cols.items()}
    return out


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


def coin_flip_spectrum(rate: float, window: int, demean: bool = False) -> np.ndarray:
    """The expected |rfft|^2 of ``window`` independent Bernoulli(rate) seconds: ``window *
    rate (1 - rate)`` at every frequency, plus ``(window * rate)^2`` at 0 unless ``demean``
    (removing the window's mean zeroes the 0-frequency term and leaves the others)."""
    spec = np.full(window // 2 + 1, window * rate * (1.0 - rate))
    spec[0] = 0.0 if demean else spec[0] + (window * rate) ** 2
    return spec


def rhythm(sessions: Sessions, model_probs: dict, window: int, samples: int, seed: int = 0,
           target: str = "teacher"):
    """Cosine similarity of the action/no-action spectra: the demonstrations (``target``'s
    series) vs each model, the robot's fixed-frequency baseline and a coin flip at the
    demonstrations' action rate."""
    mask = np.asarray(sessions.mask)
    demo = (np.asarray(target_action(sessions, target)) != NONE) & mask
    base = (np.asarray(sessions.robot_action) != NONE) & mask
    rate = float(demo[mask].mean()) if mask.any() else float("nan")
    rng = np.random.default_rng(seed)
    out, spectra = {}, {}
    for demean in (False, True):
        sfx = "_demeaned" if demean else ""
        spectra["demonstrations" + sfx] = power_spectrum(demo, mask, window, demean)
        spectra["baseline" + sfx] = power_spectrum(base, mask, window, demean)
        spectra["coin_flip" + sfx] = coin_flip_spectrum(rate, window, demean)
        for name, probs in model_probs.items():
            p_act = 1.0 - np.asarray(probs)[..., NONE]
            draws = [(rng.random(p_act.shape) < p_act) & mask for _ in range(samples)]
            spectra[name + sfx] = np.mean(
                [power_spectrum(d, mask, window, demean) for d in draws], 0)
        for name in ("baseline", "coin_flip", *model_probs):
            out[name + sfx] = cosine(spectra["demonstrations" + sfx], spectra[name + sfx])
    out["window_s"] = window
    out["action_rate"] = rate
    out["num_windows"] = int(sum(int(m.sum()) // window for m in mask))
    out["timing"] = timing(sessions, model_probs, target)
    out["verdict"] = rhythm_verdict(out, tuple(model_probs))
    return out, spectra


TIMING_LAGS = 10  # seconds after each child event the timing profile looks at


def event_onsets(observations, mask):
    """[N, T, 4] child channels -> [N, T, 4] bool: the second a channel comes on (it was off,
    or the session starts, the second before)."""
    on = (np.asarray(observations) > 0) & np.asarray(mask)[..., None]
    before = np.concatenate([np.zeros_like(on[:, :1]), on[:, :-1]], 1)
    return on & ~before


def lag_profile(series, onsets, mask, max_lag: int = TIMING_LAGS):
    """Mean of ``series`` [N, T] (0/1 actions or P(action)) ``lag`` seconds after each onset
    of each child channel (``onsets`` [N, T, E]), lag 1..max_lag, over the real seconds ->
    (profile [E, L], counts [E, L]); NaN where no onset is followed by a real second."""
    series, mask = np.asarray(series, np.float64), np.asarray(mask)
    E = onsets.shape[-1]
    prof, counts = np.full((E, max_lag), np.nan), np.zeros((E, max_lag), np.int64)
    for e in range(E):
        for lag in range(1, max_lag + 1):
            src = onsets[:, :-lag, e] & mask[:, lag:]
            counts[e, lag - 1] = src.sum()
            if counts[e, lag - 1]:
                prof[e, lag - 1] = series[:, lag:][src].mean()
    return prof, counts


def timing_skill(profile, demo, counts, rate: float) -> float:
    """1 - SSE(profile) / SSE(coin flip): the count-weighted squared error of a lag profile
    against the demonstrations', relative to a coin flip's (the flat profile at ``rate``). > 0:
    closer to her timing after the child's events than acting at her rate with no timing."""
    ok = np.isfinite(profile) & np.isfinite(demo) & (counts > 0)
    if not ok.any():
        return float("nan")
    w = counts[ok]
    sse = np.sum(w * (profile[ok] - demo[ok]) ** 2)
    coin = np.sum(w * (rate - demo[ok]) ** 2)
    return float(1.0 - sse / coin) if coin > 0 else float("nan")


def timing(sessions: Sessions, model_probs: dict, target: str = "teacher",
           max_lag: int = TIMING_LAGS) -> dict:
    """The timing-aware comparison: per child channel, the rate at which the target acts 1..max_lag
    s after the channel comes on, against each model's P(action) there (its held-out
    probabilities), the fixed-frequency robot's actions and a coin flip at the target's rate,
    each scored by :func:`timing_skill`."""
    mask = np.asarray(sessions.mask)
    demo = (np.asarray(target_action(sessions, target)) != NONE) & mask
    rate = float(demo[mask].mean()) if mask.any() else float("nan")
    onsets = event_onsets(sessions.observations, mask)
    d, counts = lag_profile(demo, onsets, mask, max_lag)
    series = {"baseline": (np.asarray(sessions.robot_action) != NONE) & mask,
              **{name: 1.0 - np.asarray(p)[..., NONE] for name, p in model_probs.items()}}
    profiles = {name: lag_profile(x, onsets, mask, max_lag)[0] for name, x in series.items()}
    profiles["coin_flip"] = np.full_like(d, rate)
    return dict(lags=list(range(1, max_lag + 1)), events=list(OBSERVATIONS), rate=rate,
                demonstrations=d.tolist(), counts=counts.tolist(),
                profiles={k: v.tolist() for k, v in profiles.items()},
                skill={k: timing_skill(v, d, counts, rate) for k, v in profiles.items()})


def rhythm_verdict(rh: dict, names) -> dict:
    """Per model (``names``, plus the fixed-frequency baseline): does it beat the coin flip on
    the demeaned spectrum, on the paper's spectrum (higher cosine), on the timing after child
    events (skill > 0)? None where a measure is undefined."""
    def beats(a, b):
        return None if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)) \
            else bool(a > b)

    return {n: {"spectrum_demeaned": beats(rh.get(f"{n}_demeaned"), rh.get("coin_flip_demeaned")),
                "spectrum": beats(rh.get(n), rh.get("coin_flip")),
                "timing": beats(rh["timing"]["skill"].get(n), 0.0)}
            for n in (*names, "baseline")}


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


# the paper's numbers, for the side-by-side tables of the report
PAPER_TABLE1 = {  # Table I: action -> (direct, indirect)
    "repeat": (0.3118, 0.0014), "ask": (0.2259, -0.0014), "hint": (0.2247, -0.0037),
    "feedback": (0.3463, -0.0343), "none": (0.3472, 0.0699), "Average": (0.2912, 0.0201)}
PAPER_TABLE2 = {  # Table II: action -> (first, second) indices into features.GROUP_LABELS
    "repeat": (4, 1), "ask": (5, 4), "hint": (6, 7), "feedback": (0, 1), "none": (4, 0)}
PAPER_RHYTHM = {"direct": 0.9687, "indirect": 0.9420, "baseline": 0.9115}

# Fig. 5's three actions; each is drawn against its most salient channel, the first feature group
# Table II selects for it; the paper's channel where no group was selected (an action never coded)
FIG5 = ((REPEAT, "Repeat object name"), (FEEDBACK, "Give feedback"), (HINT, "Give a hint"))
PAPER_SALIENT = {REPEAT: 4, FEEDBACK: 0, HINT: 0}  # name said, correct answer, correct answer


def salient_channels(table2_first) -> dict:
    """action -> channel for Fig. 5: Table II's first group (``table2_first[action]``), or the
    paper's channel (:data:`PAPER_SALIENT`) where it is -1."""
    return {a: int(table2_first[a]) if int(table2_first[a]) >= 0 else PAPER_SALIENT[a]
            for a, _ in FIG5}


def relationships(probs, sessions: Sessions, channels: dict | None = None, cap: int = 30,
                  target: str = "teacher"):
    """Fig. 5 curves: for each action of :data:`FIG5` and its channel (``channels``, default
    :data:`PAPER_SALIENT`), mean model P(action) and the coded rate of ``target``'s action per
    value of 'seconds since the channel was last on'."""
    channels = PAPER_SALIENT if channels is None else channels
    chans = np.asarray(features_lib.channels(sessions.observations, sessions.action))
    mask = np.asarray(sessions.mask)
    act = np.asarray(target_action(sessions, target))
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


def indirect_diagnostics(imitation, sessions: Sessions, hmm: iohmm.HMMParams, policy,
                         chosen=None, plain_policy=None, policy_probs=None) -> dict:
    """What the deployable indirect model (fitted on every session) is made of, and how its
    policy moves with the planning choices: per hidden state its share of the Viterbi seconds,
    emission, reward, policy action, probability of acting as deployed and the seconds of each
    action seen in it; the expected share of seconds it acts in (on its belief, as deployed)
    beside the demonstrations' action rate; and policy + acting share re-planned on the same
    HMM for each transition prior, discount, reward reading and pairing
    (:func:`sensitivity_grid`). ``policy``: the deterministic policy [K]; ``policy_probs``: the
    deployed policy's action probabilities [K, A] (default the policy's one-hot); ``chosen``:
    the (transition prior, action cost, discount, temperature) the policy was planned with
    (default the configured ones), the grid's extra point; ``plain_policy``: the paper's plain
    MDP on the same HMM, reported beside it."""
    ind = imitation.indirect
    kind, K = ind.emission, int(ind.num_states)
    s = Sessions(*map(jnp.asarray, sessions))
    weight = jnp.ones(s.mask.shape[0], jnp.float32)
    path, counts = _viterbi_and_counts(kind)(hmm, s.observations, s.action, s.mask, weight)
    mask = np.asarray(s.mask)
    occupancy = np.bincount(np.asarray(path)[mask], minlength=K) / max(mask.sum(), 1)
    reward = planning.reward_eq2(path, s.teacher_action, s.mask.astype(jnp.float32), K,
                                 ind.reward, ind.pairing)
    demo = float((np.asarray(target_action(sessions, imitation.evaluate.target)) != NONE)[mask]
                 .mean())
    belief = belief_share(hmm, s, kind)  # the policy does not move the belief: once
    if chosen is None:
        chosen = tuple(float(ind[f]) for f in planning_cv.SETTING)
    if policy_probs is None:
        policy_probs = np.eye(NUM_ACTIONS)[np.asarray(policy)]
    plain = {} if plain_policy is None else dict(
        plain_policy=np.asarray(plain_policy).tolist(),
        plain_acting_share=acting_share(belief, plain_policy),
        plain_verdict=planning_cv.policy_verdict(plain_policy))
    return dict(
        setting=dict(zip(planning_cv.SETTING, map(float, chosen))),
        verdict=planning_cv.policy_verdict(policy_probs), **plain,
        occupancy=occupancy.tolist(), emission=np.asarray(hmm.emission).tolist(),
        reward=np.asarray(reward).tolist(), policy=np.asarray(policy).tolist(),
        policy_probs=np.asarray(policy_probs).tolist(),
        state_acting=planning_cv.acting_probability(policy_probs).tolist(),
        action_seconds=np.asarray(counts.sum(-1)).T.tolist(),  # [K, A]
        acting_share=acting_share(belief, policy_probs),
        demonstrations_rate=demo,
        merged_rate=float((np.asarray(sessions.action) != NONE)[mask].mean()),
        grid=sensitivity_grid(imitation, s, hmm, path, counts, belief, chosen))


# the planning choices the sensitivity grid re-plans with (the HMM stays as fitted)
GRID_PRIORS = (0.0, 1.0, 10.0, 100.0)
GRID_GAMMAS = (0.0, 0.5, 0.9)
GRID_COSTS = (0.0, 0.05)


def sensitivity_grid(imitation, s: Sessions, hmm, path, counts, belief,
                     chosen=None) -> list[dict]:
    """Policy and acting share of the deployable HMM re-planned under every transition prior of
    :data:`GRID_PRIORS`, discount of :data:`GRID_GAMMAS` and action cost of :data:`GRID_COSTS`
    (each plus the one planned with, ``chosen`` = (prior, cost, discount, temperature), default
    the configured ones), reward reading and pairing, each played at the chosen temperature
    (the deterministic policy's action per state, the expected acting share of the Boltzmann
    one); ``belief``: its :func:`belief_share` on ``s``."""
    ind = imitation.indirect
    K = int(ind.num_states)
    chosen = dict(zip(planning_cv.SETTING, chosen)) if chosen else {}
    grid = lambda values, key: sorted(set(values) | {float(chosen.get(key, getattr(ind, key)))})
    temperature = float(chosen.get("temperature", ind.temperature))
    rows = []
    for reward in planning.REWARDS:
        for pairing in planning.PAIRINGS:
            r = planning.reward_eq2(path, s.teacher_action, s.mask.astype(jnp.float32), K,
                                    reward, pairing)
            for prior in grid(GRID_PRIORS, "transition_prior"):
                for cost in grid(GRID_COSTS, "action_cost"):
                    for gamma in grid(GRID_GAMMAS, "gamma"):
                        pol, soft = _plan(hmm.transitions, counts, r, planning.Planning(
                            *map(jnp.float32, (gamma, prior, cost, temperature))))
                        rows.append(dict(
                            reward=reward, pairing=pairing, prior=prior, action_cost=cost,
                            gamma=gamma, temperature=temperature,
                            policy=[ACTIONS[a] for a in np.asarray(pol)],
                            acting_share=acting_share(belief, soft)))
    return rows


_plan = jax.jit(planning.plan_soft)


@functools.cache
def _viterbi_and_counts(kind: str):
    @jax.jit
    def run(hmm, obs, action, mask, weight):
        return (iohmm.viterbi_paths(hmm, obs, action, mask, kind),
                iohmm.expected_counts(hmm, obs, action, mask, weight, kind))

    return run


@functools.cache
def _beliefs_fn(kind: str):
    return jax.jit(lambda hmm, obs, action, mask: iohmm.prior_beliefs(hmm, obs, action, mask,
                                                                      kind))


def belief_share(hmm, sessions: Sessions, kind: str = "bernoulli") -> np.ndarray:
    """[K]: the mean over real seconds of the belief a deployed robot acts on (it plays the
    policy's action of a state drawn from it each second)."""
    beliefs = _beliefs_fn(kind)(hmm, jnp.asarray(sessions.observations),
                                jnp.asarray(sessions.action), jnp.asarray(sessions.mask))
    return np.asarray(beliefs)[np.asarray(sessions.mask)].mean(0)


def acting_share(belief: np.ndarray, policy) -> float:
    """The expected share of seconds a robot playing ``policy`` (deterministic [K] or action
    probabilities [K, A]) takes an action, from its :func:`belief_share`."""
    return float(np.sum(np.asarray(belief) * planning_cv.acting_probability(policy)))


def held_out_models(imitation: ml_collections.ConfigDict, sessions: Sessions, key: jax.Array,
                    ridges=None):
    """The held-out fits every evaluation of a cohort rests on: the direct model's LOCO at each
    ridge of ``ridges`` (default ``direct.ridges`` and ``direct.ridge``; sorted, once each)
    and the indirect nested cross-validation (:func:`planning_cv.nested_cv`, on the first half
    of ``split(key)``). -> (ridges, direct LOCO probabilities [R, N, T, 5], the direct models
    fitted on every child (leaves [R, ...]), IndirectCV)."""
    d, ind, ev = imitation.direct, imitation.indirect, imitation.evaluate
    C, bs = _num_children(sessions), int(ev.batch_size)
    s = Sessions(*map(jnp.asarray, sessions))
    feats = features_lib.session_features(s, int(d.num_scales), d.kernel)
    ridges = tuple(sorted({float(r) for r in ((*d.ridges, d.ridge) if ridges is None
                                              else ridges)}))
    probs, full, _ = _direct_loco_fn(C, logistic.Solver.from_config(d), bs)(
        feats, jnp.asarray(target_action(s, ev.target)), s.mask, s.child,
        jnp.asarray(ridges, jnp.float32))
    k_ind, _ = jax.random.split(key)
    cv = planning_cv.nested_cv(k_ind, s, IndirectSpec.from_config(ind), ind, bs)
    return ridges, np.asarray(probs), jax.tree.map(np.asarray, full), cv


def evaluate(imitation: ml_collections.ConfigDict, sessions: Sessions,
             key: jax.Array) -> Evaluation:
    """Everything of section VI for one cohort. ``imitation`` is the imitation section."""
    d, ev = imitation.direct, imitation.evaluate
    S = int(d.num_scales)
    C = _num_children(sessions)
    bs = int(ev.batch_size)
    target, other = ev.target, other_target(ev.target)
    sigma = config_sigma(ev)
    s = Sessions(*map(jnp.asarray, sessions))
    feats = features_lib.session_features(s, S, d.kernel)
    ridges, direct_all, direct_full, cv = held_out_models(imitation, sessions, key)
    i_ridge = ridges.index(float(d.ridge))
    direct = direct_all[i_ridge]
    direct_model = jax.tree.map(lambda a: a[i_ridge], direct_full)
    indirect, plain = cv.probs, cv.plain_probs
    hmm_full, policy_full = cv.hmm, cv.policy
    select = _selection_fn(C, S, int(ev.selection_newton_iters), bs, sigma)
    selections = {t: select(feats, jnp.asarray(target_action(s, t)), s.mask, s.child,
                            jnp.float32(ev.selection_ridge)) for t in (target, other)}
    first, _, scores = selections[target]

    models = {"direct": direct, "indirect": indirect, "plain_mdp": plain}
    child = np.asarray(sessions.child)
    for f in cv.folds:  # each fold's Table I average on its own held-out child
        sel = child == f["child"]
        one = Sessions(*(np.asarray(x)[sel] for x in sessions))
        f["table1_average"], f["plain_table1_average"] = (
            mean_of_defined(table1_correlations(p[sel], one, sigma, target))
            for p in (indirect, plain))
    sweep = {r: table1_correlations(direct_all[i], sessions, sigma, target).tolist()
             for i, r in enumerate(ridges)}
    table2 = {t: {a: (int(f[i]), int(sc[i])) for i, a in enumerate(ACTIONS)}
              for t, (f, sc, _) in selections.items()}
    rh, spectra = rhythm(sessions, models, int(ev.rhythm_window_s), int(ev.rhythm_samples),
                         target=target)
    rh["spectra"] = {k: v.tolist() for k, v in spectra.items()}
    hmm_full = jax.tree.map(np.asarray, hmm_full)
    return Evaluation(direct, indirect, plain, target, table1(models, sessions, sigma, target),
                      table1(models, sessions, sigma, other), sweep, table2[target],
                      table2[other], np.asarray(scores), rh,
                      relationships(direct, sessions, salient_channels(first), target=target),
                      cv.fold_policies, cv.fold_rewards,
                      direct_model, (hmm_full, np.asarray(policy_full), cv.policy_probs),
                      indirect_diagnostics(imitation, sessions, hmm_full, np.asarray(policy_full),
                                           cv.settings[cv.chosen], cv.plain_policy,
                                           cv.policy_probs), cv)
