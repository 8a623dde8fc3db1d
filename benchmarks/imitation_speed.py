"""RUBI evaluation speed: the full evaluation in JAX vs the same work in a Python loop.

The full evaluation of one cohort (8 children, about 4 minutes each, the quick preset):

* direct: leave-one-child-out multinomial ridge logistic regression (8 fits, 128 features);
* indirect: leave-one-child-out action-conditioned HMM (EM from ``restarts`` starts x ``em_iters``
  steps), Viterbi, eq. 2 reward, policy iteration, held-out action probabilities;
* Table II: sequential group selection, 2 rounds x 5 actions x 8 groups x 8 folds binary fits.

``jax`` runs the library's jitted functions (compile time reported apart). ``reference`` does the
same fits with scikit-learn's ``LogisticRegression`` (lbfgs, same objective and tolerance) in a
Python loop, and the HMM with NumPy (hmmlearn has no action-conditioned transitions): the
forward-backward is a Python loop over seconds, vectorised over restarts and sessions, started
from the same initial parameters as JAX. Both sides then compute Table I with the same code;
the benchmark prints their largest difference (a correctness check).

``--cohorts K`` also runs K simulated cohorts (simulation + direct LOCO + indirect LOCO + selection
+ Table I) as one jitted call: ``mjxcoach.imitation.sweep``, the cohort axis split over
``--devices`` devices (default all; K must be a multiple), vmapped on each in batches of
``--cohort-batch`` (the GPU sweep). Its row keeps the seconds of that call, the compile time apart,
and the EM steps of the indirect fits (each restart stops on convergence,
``iohmm.EM_TOL``): counted after the timed call on the first ``--em-sample`` cohorts, per restart
and per vmapped while loop (which runs until its slowest lane stops).

    python benchmarks/imitation_speed.py                      # CPU, side by side
    python benchmarks/imitation_speed.py --cohorts 1000 --json    # GPU machine
    python benchmarks/imitation_speed.py --no-reference --cohorts 1000 --devices 8 --json
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import logsumexp as np_logsumexp
from suite import write_rows  # beside this script

from mjxcoach import config as config_lib
from mjxcoach import sharding as sharding_lib
from mjxcoach.imitation import evaluate as E
from mjxcoach.imitation import features as F
from mjxcoach.imitation import iohmm, logistic, planning, triad
from mjxcoach.imitation import sweep as sweep_lib
from mjxcoach.imitation.data import NUM_ACTIONS, Sessions
from mjxcoach.io.rundir import json_safe


def _jax_fns(c, C):
    d, ind, ev = c.direct, c.indirect, c.evaluate
    bs = int(ev.batch_size)
    direct = E._direct_loco_fn(C, logistic.Solver.from_config(d), bs)
    indirect = E._indirect_loco_fn(C, E.IndirectSpec.from_config(ind), bs)
    select = E._selection_fn(C, int(d.num_scales), int(ev.selection_newton_iters), bs,
                             E.config_sigma(ev))

    def run(s, key):
        feats = F.session_features(s, int(d.num_scales), d.kernel)
        p_dir, _, _ = direct(feats, s.action, s.mask, s.child, jnp.array([d.ridge], jnp.float32))
        p_ind, _, _, _ = indirect(key, s.observations, s.action, s.teacher_action, s.mask,
                                  s.child, planning.Planning.from_config(ind))
        first, second, _ = select(feats, E.target_action(s, ev.target), s.mask, s.child,
                                  jnp.float32(ev.selection_ridge))
        return p_dir[0], p_ind, first, second

    return run


def em_iterations(c, keys, cohort_batch: int):
    """The EM steps of the sweep's indirect fits on the cohorts of ``keys`` (keys split as
    ``sweep.make_cohort_eval`` and the indirect LOCO split them, so these are the sweep's own
    fits) -> [cohorts, folds, restarts] int."""
    ind = c.indirect
    C = int(c.cohort.num_children)
    simulate = triad.make_simulate(c, triad.fixed_frequency_robot(), tight=True)  # as the sweep
    period = jnp.float32(c.robot.reminder_period_s)

    def one(key):
        k_sim, k_eval = jax.random.split(key)
        s, _ = simulate(k_sim, period)
        k_ind, _ = jax.random.split(k_eval)

        def fold(args):
            child, k = args
            weight = (s.child != child).astype(jnp.float32)
            _, traces, _ = iohmm.fit_em(k, s.observations, s.action, s.mask, weight,
                                        int(ind.num_states), NUM_ACTIONS, int(ind.em_iters),
                                        int(ind.restarts), ind.emission,
                                        parallel=iohmm.parallel_scan(ind.scan))
            return iohmm.em_iterations(traces)

        # the sweep's folds: the held-out ones (fold keys split as for C + 1 folds)
        return jax.vmap(fold)((jnp.arange(C), jax.random.split(k_ind, C + 1)[:C]))

    batch = cohort_batch if cohort_batch > 0 else len(keys)
    return np.asarray(jax.jit(lambda k: sharding_lib.padded_map(one, k, batch))(keys))


def loop_steps(steps, cohort_batch: int, fold_batch: int):
    """Steps the sweep's EM while loops run: a vmapped loop runs until its slowest lane stops;
    its lanes are a batch of cohorts x a batch of folds (``evaluate.batch_size``, 0 = all) x
    the restarts. ``steps`` [cohorts, folds, restarts] -> the mean over loops of their slowest
    lane (over the cohorts given, the last batches as they come)."""
    n, folds, _ = steps.shape
    cb = cohort_batch if cohort_batch > 0 else n
    fb = fold_batch if fold_batch > 0 else folds
    return float(np.mean([steps[i:i + cb, j:j + fb].max() for i in range(0, n, cb)
                          for j in range(0, folds, fb)]))


# ---------------------------------------------------------------- reference (Python loop)


def _np_forward_backward(log_init, log_trans_t, ll):
    """[B] log-space forward-backward, Python loop over t. log_trans_t [B, T, K, K]."""
    B, T, K = ll.shape
    alpha = np.zeros((B, T, K))
    norms = np.zeros((B, T))
    a = log_init + ll[:, 0]  # log_init [B, K]
    c = np_logsumexp(a, -1)
    alpha[:, 0], norms[:, 0] = a - c[:, None], c
    for t in range(1, T):
        a = np_logsumexp(alpha[:, t - 1, :, None] + log_trans_t[:, t], axis=1) + ll[:, t]
        c = np_logsumexp(a, -1)
        alpha[:, t], norms[:, t] = a - c[:, None], c
    beta = np.zeros((B, T, K))
    for t in range(T - 2, -1, -1):
        m = log_trans_t[:, t + 1] + (ll[:, t + 1] + beta[:, t + 1])[:, None, :]
        beta[:, t] = np_logsumexp(m, axis=2) - norms[:, t + 1, None]
    gamma = alpha + beta
    gamma = np.exp(gamma - np_logsumexp(gamma, -1, keepdims=True))
    xi = np.exp(alpha[:, :-1, :, None] + log_trans_t[:, 1:] + (ll[:, 1:] + beta[:, 1:])[:, :, None]
                - norms[:, 1:, None, None])
    return norms.sum(1), alpha, gamma, xi


def _np_step_trans(log_trans, action, mask):
    K = log_trans.shape[-1]
    eye = np.where(np.eye(K, dtype=bool), 0.0, -1e30)
    return np.where(mask[..., None, None], log_trans[action], eye)


def _np_ll(emission, obs):
    p = np.clip(emission, 1e-6, 1 - 1e-6)
    return obs @ np.log(p).T + (1 - obs) @ np.log1p(-p).T


def _np_indirect_fold(p0s, obs, action, t_act, mask, weight, K, iters, ind):
    """EM for all restarts at once (the batch = restarts x sessions), then the planning
    (``ind``: the imitation.indirect section)."""
    R = len(p0s)
    N, T, _ = obs.shape
    li = np.stack([np.asarray(p.log_initial, np.float64) for p in p0s])
    lt = np.stack([np.asarray(p.log_transitions, np.float64) for p in p0s])
    em = np.stack([np.asarray(p.emission, np.float64) for p in p0s])
    rep = lambda x: np.repeat(x[None], R, 0).reshape(R * N, *x.shape[1:])
    obs_b, mask_b = rep(obs), rep(mask)
    w = (weight[:, None] * mask)[None].repeat(R, 0)  # [R, N, T]
    onehot = np.eye(NUM_ACTIONS)[action] * weight[:, None, None]
    logliks = np.zeros((R, iters + 1))
    for it in range(iters + 1):
        ll = np.einsum("rntc,rkc->rntk", obs_b.reshape(R, N, T, -1), np.log(np.clip(em, 1e-6, 1)))
        ll += np.einsum("rntc,rkc->rntk", 1 - obs_b.reshape(R, N, T, -1),
                        np.log1p(-np.clip(em, 0, 1 - 1e-6)))
        ll = np.where(mask_b.reshape(R, N, T)[..., None], ll, 0.0).reshape(R * N, T, K)
        ltt = np.stack([_np_step_trans(lt[r], action, mask) for r in range(R)]).reshape(
            R * N, T, K, K)
        marg, _, g, xi = _np_forward_backward(np.repeat(li, N, 0), ltt, ll)
        logliks[:, it] = (marg.reshape(R, N) * weight).sum(1)
        xi = xi.reshape(R, N, T - 1, K, K) * mask[None, :, 1:, None, None]
        counts = np.einsum("nta,rntij->raij", onehot[:, 1:], xi)
        if it == iters:
            break
        g = g.reshape(R, N, T, K) * w[..., None]
        init = g[:, :, 0].sum(1)
        li = np.log(np.maximum(init / init.sum(-1, keepdims=True), 1e-30))
        rows = counts.sum(-1, keepdims=True)
        lt = np.log(np.maximum(np.where(rows > 0, counts / np.maximum(rows, 1e-30), np.exp(lt)),
                               1e-30))
        occ = g.sum((1, 2))
        on = np.einsum("rntk,ntc->rkc", g, obs)
        em = np.where(occ[..., None] > 0, on / np.maximum(occ[..., None], 1e-30), em)
    best = int(np.argmax(logliks[:, -1]))
    li, lt, em, counts = li[best], lt[best], em[best], counts[best]
    # Viterbi (Python loop over t) per session
    paths = np.zeros((N, T), int)
    for n in range(N):
        ltt = _np_step_trans(lt, action[n], mask[n])
        ll = np.where(mask[n][:, None], _np_ll(em, obs[n]), 0.0)
        delta, back = li + ll[0], np.zeros((T, K), int)
        for t in range(1, T):
            sc = delta[:, None] + ltt[t]
            back[t], delta = sc.argmax(0), sc.max(0) + ll[t]
        z = int(delta.argmax())
        for t in range(T - 1, -1, -1):
            paths[n, t] = z
            z = back[t, z]
    r = np.asarray(planning.reward_eq2(jnp.asarray(paths), jnp.asarray(t_act),
                                       jnp.asarray(mask * weight[:, None], jnp.float32), K,
                                       ind.reward, ind.pairing))
    P = np.exp(lt)
    P = P / P.sum(-1, keepdims=True)
    # each action's rows toward the no-action rows (transition_prior), acting charged its cost
    none, alpha, n = NUM_ACTIONS - 1, float(ind.transition_prior), counts.sum(-1, keepdims=True)
    shrunk = np.where(n + alpha > 0, (counts + alpha * P[none]) / np.maximum(n + alpha, 1e-30), P)
    P = np.concatenate([shrunk[:none], P[none:]], 0)
    rsa = np.einsum("ask,k->sa", P, r) - float(ind.action_cost) * (np.arange(NUM_ACTIONS) != none)
    gamma = float(ind.gamma)
    policy = np.full(K, NUM_ACTIONS - 1)
    for _ in range(100):  # policy iteration
        Ppi = P[policy, np.arange(K)]
        v = np.linalg.solve(np.eye(K) - gamma * Ppi, rsa[np.arange(K), policy])
        q = rsa + gamma * np.einsum("ask,k->sa", P, v)
        new = np.where(q[np.arange(K), policy] >= q.max(1) - 1e-6, policy, q.argmax(1))
        if np.array_equal(new, policy):
            break
        policy = new
    # held-out action probabilities from the filter
    probs = np.zeros((N, T, NUM_ACTIONS))
    onehot_pi = np.eye(NUM_ACTIONS)[policy]
    for n in range(N):
        ltt = _np_step_trans(lt, action[n], mask[n])
        ll = np.where(mask[n][:, None], _np_ll(em, obs[n]), 0.0)
        _, alpha, _, _ = _np_forward_backward(li[None], ltt[None], ll[None])
        belief = np.concatenate([np.exp(li)[None], np.exp(alpha[0, :-1])], 0)
        probs[n] = belief @ onehot_pi
    return probs


def reference(c, s: Sessions, key):
    """The same evaluation with scikit-learn (logistic) and NumPy loops (HMM)."""
    from sklearn.linear_model import LogisticRegression

    d, ind, ev = c.direct, c.indirect, c.evaluate
    C = int(s.child.max()) + 1
    S = int(d.num_scales)
    feats = np.asarray(F.session_features(Sessions(*map(jnp.asarray, s)), S, d.kernel))
    N, T, D = feats.shape
    mask, action, child = s.mask, s.action, s.child
    p_dir = np.zeros((N, T, NUM_ACTIONS))
    for fold in range(C):
        train = mask & (child[:, None] != fold)
        m = LogisticRegression(C=1.0 / d.ridge, tol=float(d.tol), max_iter=int(d.max_iter))
        m.fit(feats[train], action[train])
        held = child == fold
        p_dir[held] = m.predict_proba(feats[held].reshape(-1, D)).reshape(-1, T, NUM_ACTIONS)

    keys = jax.random.split(key, C + 1)  # as the jitted LOCO call splits it
    p_ind = np.zeros((N, T, NUM_ACTIONS))
    for fold in range(C):
        restarts = jax.random.split(keys[fold], int(ind.restarts))
        p0s = [iohmm.random_params(k, int(ind.num_states), NUM_ACTIONS, 4, ind.emission)
               for k in restarts]
        weight = (child != fold).astype(np.float64)
        probs = _np_indirect_fold(p0s, s.observations.astype(np.float64), action,
                                  s.teacher_action, mask, weight, int(ind.num_states),
                                  int(ind.em_iters), ind)
        p_ind[child == fold] = probs[child == fold]

    G = F.NUM_CHANNELS
    groups = feats.reshape(N, T, G, S)
    sigma = E.config_sigma(ev)
    wanted = np.asarray(E.target_action(s, ev.target))
    first, second = np.zeros(NUM_ACTIONS, int), np.zeros(NUM_ACTIONS, int)
    for a in range(NUM_ACTIONS):
        y = (wanted == a).astype(int)
        target = np.asarray(E.gaussian_smooth(jnp.asarray(y, jnp.float32), jnp.asarray(mask),
                                              sigma))
        chosen = []
        for _round in range(2):
            scores = np.full(G, -np.inf)
            for g in range(G):
                if g in chosen:
                    continue
                x = np.concatenate([groups[:, :, h] for h in (*chosen, g)], -1)
                p = np.zeros((N, T))
                for fold in range(C):
                    train = mask & (child[:, None] != fold)
                    if len(set(y[train])) < 2:
                        continue
                    m = LogisticRegression(C=1.0 / ev.selection_ridge, tol=1e-6, max_iter=1000)
                    m.fit(x[train], y[train])
                    held = child == fold
                    p[held] = m.predict_proba(x[held].reshape(-1, x.shape[-1]))[:, 1].reshape(
                        -1, T)
                w = mask.astype(np.float64)
                scores[g] = float(E.weighted_corr(jnp.asarray(p), jnp.asarray(target),
                                                  jnp.asarray(w)))
            chosen.append(int(np.nanargmax(scores)))
        first[a], second[a] = chosen
    return p_dir, p_ind, first, second


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="quick")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--repeats", type=int, default=3, help="timed JAX runs (after compiling)")
    p.add_argument("--no-reference", action="store_true", help="skip the Python-loop side")
    p.add_argument("--cohorts", type=int, default=0, help="also sweep this many cohorts")
    p.add_argument("--cohort-batch", type=int, default=50,
                   help="cohorts vmapped at once per device (0 = all)")
    p.add_argument("--em-sample", type=int, default=100,
                   help="cohorts of the sweep whose EM steps are counted afterwards (0 = none)")
    p.add_argument("--devices", type=int, default=None,
                   help="devices the cohort sweep is split over (default all)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="also write all rows as JSON to this file")
    args = p.parse_args(argv)
    config = config_lib.get_config(args.preset, args.overrides)
    c = config.imitation
    sessions, _ = triad.simulate_cohort(c, jax.random.key(0))
    C = int(sessions.child.max()) + 1
    s = Sessions(*map(jnp.asarray, sessions))
    key = jax.random.key(1)
    sigma = E.config_sigma(c.evaluate)
    run = _jax_fns(c, C)

    t0 = time.perf_counter()
    out = jax.block_until_ready(run(s, key))
    first_call = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(run(s, key))
        times.append(time.perf_counter() - t0)
    jax_s = float(np.median(times))
    p_dir, p_ind, first, second = map(np.asarray, out)
    t1 = lambda probs: E.table1_correlations(probs, sessions, sigma, c.evaluate.target).tolist()
    rows = [dict(benchmark="imitation_speed", side="jax", seconds=jax_s,
                 compile_and_first_s=first_call,
                 table1_direct=t1(p_dir),
                 table1_indirect=t1(p_ind),
                 first=first.tolist(), second=second.tolist())]
    try:
        import sklearn  # noqa: F401
    except ImportError:
        print("scikit-learn is not installed: skipping the reference side", file=sys.stderr)
        args.no_reference = True
    if not args.no_reference:
        t0 = time.perf_counter()
        r_dir, r_ind, r_first, r_second = reference(c, sessions, key)
        ref_s = time.perf_counter() - t0
        rows.append(dict(benchmark="imitation_speed", side="reference (sklearn + numpy loop)",
                         seconds=ref_s,
                         table1_direct=t1(r_dir),
                         table1_indirect=t1(r_ind),
                         first=r_first.tolist(), second=r_second.tolist(),
                         speedup=ref_s / jax_s,
                         max_prob_diff_direct=float(np.abs(r_dir - p_dir)[sessions.mask].max()),
                         max_prob_diff_indirect=float(
                             np.abs(r_ind - p_ind)[sessions.mask].max()),
                         same_selection=bool(np.array_equal(r_first, first)
                                             and np.array_equal(r_second, second))))
    if args.cohorts:
        n_devices = sweep_lib.check_num_cohorts(args.cohorts, args.devices, "--cohorts").size
        sweep = sweep_lib.make_sweep(c, args.cohorts, args.cohort_batch, args.devices,
                                     field="--cohorts")
        keys = jax.random.split(jax.random.key(2), args.cohorts)
        t0 = time.perf_counter()
        compiled = sweep.compile(keys)  # ahead of time: the one timed call runs the sweep once
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = jax.block_until_ready(compiled(keys))
        sweep_s = time.perf_counter() - t0
        res = sweep_lib.SweepMetrics(*(np.asarray(x) for x in jax.device_get(res)))
        summary = sweep_lib.summarize(res)  # over the cohorts that coded each action
        em = {}
        if args.em_sample > 0:  # after the timed call: counted on the sweep's first cohorts
            sample = min(args.em_sample, args.cohorts)
            steps = em_iterations(c, keys[:sample], args.cohort_batch)
            em = dict(em_sample=sample, em_iters_mean=float(steps.mean()),
                      em_iters_max=int(steps.max()),
                      em_loop_steps_mean=loop_steps(steps, min(args.cohort_batch, sample),
                                                    int(c.evaluate.batch_size)))
        rows.append(dict(benchmark="imitation_speed", side=f"jax sweep x{args.cohorts}",
                         seconds=sweep_s, compile_s=compile_s,
                         cohorts_per_s=args.cohorts / sweep_s, devices=n_devices,
                         cohort_batch=args.cohort_batch,
                         fold_batch=int(c.evaluate.batch_size),
                         direct_solver=logistic.Solver.from_config(c.direct).name,
                         em_cap=int(c.indirect.em_iters), em_tol=iohmm.EM_TOL, **em,
                         table1_direct_mean=summary["table1_direct"]["mean"],
                         table1_direct_sd=summary["table1_direct"]["std"],
                         table1_indirect_mean=summary["table1_indirect"]["mean"],
                         feedback_first_is_correct_touch=float(
                             (np.asarray(res.table2_first)[:, 3] == 0).mean())))
    meta = dict(device=str(jax.devices()[0]), backend=jax.default_backend(),
                cpu=platform.processor() or platform.machine(), jax=jax.__version__,
                date=datetime.datetime.now().isoformat(timespec="seconds"),
                children=C, coded_seconds=int(sessions.mask.sum()), preset=args.preset)
    for r in rows:
        r.update(meta)
        if args.json:
            print(json.dumps(json_safe(r)))
    if args.out:
        write_rows(args.out, json_safe({"benchmark": "imitation_speed", "rows": rows}))
    if not args.json:
        print(f"{'side':<36} {'seconds':>9}  notes")
        for r in rows:
            note = ""
            if "speedup" in r:
                note = (f"jax is {r['speedup']:.1f}x faster; max |dP| direct "
                        f"{r['max_prob_diff_direct']:.1e}, indirect "
                        f"{r['max_prob_diff_indirect']:.1e}; same Table II: "
                        f"{r['same_selection']}")
            elif "cohorts_per_s" in r:
                note = f"{r['cohorts_per_s']:.1f} cohorts/s after a {r['compile_s']:.1f} s compile"
                if "em_iters_mean" in r:
                    note += (f"; EM steps per restart (tol {r['em_tol']:g}/s, cap "
                             f"{r['em_cap']}) mean {r['em_iters_mean']:.1f}, max "
                             f"{r['em_iters_max']}, {r['em_loop_steps_mean']:.1f} per vmapped "
                             f"loop (first {r['em_sample']} cohorts)")
            elif "compile_and_first_s" in r:
                note = f"first call (compile) {r['compile_and_first_s']:.1f} s"
            print(f"{r['side']:<36} {r['seconds']:>9.2f}  {note}")
        print(f"device {meta['device']}, {meta['date']}")
    return rows


if __name__ == "__main__":
    main()
