"""``python train.py imitation``: learn a teaching policy from (simulated or coded) sessions.

Default: a simulated cohort (8 children, about 4 minutes each, the ground-truth teacher of
``imitation.teacher``), written as ``sessions.csv`` in the coded-sessions schema. ``--data FILE``
analyses real coded sessions instead (the loader's counted fixes are reported).

Writes ``table1.csv`` (``action, direct, indirect``, against ``imitation.evaluate.target``; with a
simulated cohort ``truth``; the same against the other target as ``*_teacher`` or ``*_merged``; the
paper's as ``paper_*``), ``table2.csv`` (``action, first, second``, the other target's and the
paper's), ``ridge_sweep.csv``, ``rhythm.json``, ``indirect.json`` and ``indirect_grid.csv`` (the
deployable indirect model per hidden state, and its policy re-planned over the planning choices),
``loop.csv`` (closing the loop, simulated teacher), ``models/`` (direct and indirect models fitted
on every session), figures
(``fig4_kernels.png``, ``fig5_relationships.png``, ``spectra.png``, ``loop.png``) and returns the
report section. With ``imitation.sweep.num_cohorts > 0`` it also sweeps that many simulated
cohorts (cohort axis sharded over ``--devices``): ``sweep.csv`` (one row per cohort) and
``sweep.json`` (mean and std across cohorts). The indirect policy's planning settings come from
a nested cross-validation (``indirect_cv.csv``: every setting's LOCO score and its policy on the
HMM fitted on every child; ``indirect_folds.csv``: the held-out folds); on a simulated cohort
``evaluate.fresh_cohorts`` more cohorts repeat the direct and indirect evaluation
(``fresh_cohorts.csv``). The section's text is
:mod:`~mjxcoach.imitation.report`'s.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from tqdm import tqdm

from mjxcoach.config import ConfigError
from mjxcoach.imitation import data as data_lib
from mjxcoach.imitation import evaluate as evaluate_lib
from mjxcoach.imitation import features as features_lib
from mjxcoach.imitation import iohmm, logistic, planning_cv, report, triad
from mjxcoach.imitation import loop as loop_lib
from mjxcoach.imitation import sweep as sweep_lib
from mjxcoach.io.checkpoints import save_pytree
from mjxcoach.io.figures import save_figure
from mjxcoach.io.rundir import json_safe


def fig4_kernels(sessions, path, channel: int = 4, num_scales: int = 16, seconds: int = 120,
                 kernel: str = "box"):
    """One channel's binary series (stem plot) and its 16 kernel features (the paper's Fig. 4;
    default channel: teacher or robot said the name)."""
    import matplotlib
    from matplotlib.figure import Figure

    s = data_lib.Sessions(*map(jnp.asarray, sessions))
    x = np.asarray(features_lib.channels(s.observations, s.action))[0, :seconds, channel]
    seconds = x.shape[0]  # sessions shorter than the requested window (tiny test configs)
    f = np.asarray(features_lib.history_features(jnp.asarray(x)[:, None], num_scales, kernel))
    fig = Figure(figsize=(9, 5))
    axes = fig.subplots(2, 1, sharex=True)
    axes[0].stem(np.arange(seconds), x, basefmt=" ")
    axes[0].set_ylabel(features_lib.GROUP_LABELS[channel], fontsize=8)
    for w in range(num_scales):
        axes[1].plot(f[:, w], color=matplotlib.colormaps["viridis"](w / num_scales), lw=1)
    axes[1].set_ylabel(f"{kernel} kernels 1..{num_scales} s")
    axes[1].set_xlabel("second")
    return save_figure(fig, path)


def fig5_relationships(rel: dict, path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4 * len(rel), 3.2))
    axes = fig.subplots(1, len(rel))
    for ax, (_, r) in zip(np.atleast_1d(axes), rel.items()):
        ax.plot(r["seconds"], r["model"], "o-", label="direct model (LOCO)")
        ax.plot(r["seconds"], r["coded"], "s--", alpha=0.7, label="coded rate (target)")
        ax.set_title(r["title"])
        ax.set_xlabel(r["xlabel"], fontsize=8)
        ax.set_ylabel("P(action)")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    return save_figure(fig, path)


def fig_spectra(spectra: dict, window: int, path):
    from matplotlib.figure import Figure

    freq = np.fft.rfftfreq(window, d=1.0)
    fig = Figure(figsize=(10, 3.2))
    axes = fig.subplots(1, 2)
    for ax, sfx in zip(axes, ("", "_demeaned")):
        for name in ("demonstrations", "direct", "indirect", "plain_mdp", "baseline",
                     "coin_flip"):
            if name + sfx in spectra:
                ax.semilogy(freq[1:], np.maximum(spectra[name + sfx][1:], 1e-6), label=name)
        ax.set_xlabel("frequency (1/s)")
        ax.set_title("power spectrum" + (" (window mean removed)" if sfx else ""))
    axes[0].legend(fontsize=7)
    return save_figure(fig, path)


def fig_timing(timing: dict, path):
    """The lag profiles of the rhythm's timing comparison, one panel per child channel."""
    from matplotlib.figure import Figure

    events = timing["events"]
    fig = Figure(figsize=(3.2 * len(events), 3))
    axes = fig.subplots(1, len(events), sharey=True)
    for e, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(timing["lags"], np.asarray(timing["demonstrations"], float)[e], "ko-",
                label="demonstrations")
        for name in ("direct", "indirect", "plain_mdp", "baseline", "coin_flip"):
            if name in timing["profiles"]:
                ax.plot(timing["lags"], np.asarray(timing["profiles"][name], float)[e],
                        "--" if name == "coin_flip" else "-", label=name)
        ax.set_title(f"after {events[e]}", fontsize=9)
        ax.set_xlabel("s after the channel comes on")
    np.atleast_1d(axes)[0].set_ylabel("P(action)")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    return save_figure(fig, path)


def fig_loop(df: pd.DataFrame, path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.2))
    axes = fig.subplots(1, 2)
    for model, g in df.groupby("model"):
        axes[0].plot(g.iteration, g.intervention_rate, "o-", label=model)
        axes[1].plot(g.iteration, g.rhythm_cosine_demeaned, "o-", label=model)
    axes[0].set_ylabel("teacher intervention rate")
    axes[1].set_ylabel("rhythm cosine (robot vs wanted, demeaned)")
    for ax in axes:
        ax.set_xlabel("iteration (0 = fixed-frequency robot)")
    axes[0].legend()
    return save_figure(fig, path)


def sweep_cohorts(c, key, run, devices: int | None = None) -> list[str]:
    """``c.sweep.num_cohorts`` simulated cohorts (``c``: the imitation section): writes
    ``sweep.csv`` and ``sweep.json``, logs the averages, returns the report lines."""
    n = int(c.sweep.num_cohorts)
    metrics = sweep_lib.run_sweep(c, n, key, devices=devices,
                                  cohort_batch=int(c.sweep.cohort_batch))
    summary = sweep_lib.summarize(metrics)
    actions = data_lib.ACTIONS
    columns = {"direct": metrics.table1_direct, "indirect": metrics.table1_indirect,
               "truth": metrics.table1_truth, "first": metrics.table2_first,
               "second": metrics.table2_second}
    rows = pd.DataFrame({f"{name}_{a}": np.asarray(x)[:, i]
                         for name, x in columns.items() for i, a in enumerate(actions)})
    rows.insert(0, "cohort", np.arange(n))
    rows.to_csv(run.path / "sweep.csv", index=False)
    run.write_json("sweep.json", summary)
    run.log(stage="imitation_sweep", num_cohorts=n,
            **{f"{m}_average_{k}": summary[f"table1_{m}"][f"average_{k}"]
               for m in ("direct", "indirect", "truth") for k in ("mean", "std")})
    return report.sweep_lines(c, n, summary)


def fresh_cohort_rows(c, key, num: int, progress=None) -> list[dict]:
    """``num`` fresh simulated cohorts (``c``: the imitation section; cohort i from
    ``fold_in(key, i)``), each evaluated as the stage's own (``evaluate.held_out_models``: the
    direct LOCO, here at ``direct.ridge`` only, and the indirect nested cross-validation), beside
    the ground-truth policy. Per cohort: the target's action rate, the (expected) acting share
    and verdict of the deployable policy as deployed and of the plain MDP (fitted on every
    child), the states its deterministic policy acts in, the setting chosen and its LOCO score
    (and the marginal's), the setting acting
    nearest the target's rate with its acting share and score, the range of the held-out folds'
    acting shares, and Table I (per action and average) of each model."""
    sigma = evaluate_lib.config_sigma(c.evaluate)
    target = c.evaluate.target
    rows = []
    for i in range(int(num)):
        k_sim, k_eval = jax.random.split(jax.random.fold_in(key, i))
        sessions, truth = triad.simulate_cohort(c, k_sim)
        _, p_dir, _, cv = evaluate_lib.held_out_models(c, sessions, k_eval, (c.direct.ridge,))
        t1 = evaluate_lib.table1(
            {"direct": p_dir[0], "indirect": cv.probs, "plain_mdp": cv.plain_probs,
             "truth": evaluate_lib.truth_probs(truth, target)}, sessions, sigma, target)
        mask = np.asarray(sessions.mask)
        rate = float((np.asarray(evaluate_lib.target_action(sessions, target))
                      != data_lib.NONE)[mask].mean())
        folds = np.array([f["acting_share"] for f in cv.folds])
        near = planning_cv.nearest_rate(cv, rate)
        rows.append(dict(
            cohort=i, target_rate=rate, indirect_acting=float(cv.full_acting[cv.chosen]),
            plain_acting=float(cv.full_acting[-1]),
            indirect_verdict=planning_cv.policy_verdict(cv.policy_probs),
            # the states its deterministic policy acts in (0: only its temperature acts)
            indirect_acting_states=int(np.sum(np.asarray(cv.policy) != data_lib.NONE)),
            plain_verdict=planning_cv.policy_verdict(cv.plain_policy),
            **dict(zip(planning_cv.SETTING, cv.settings[cv.chosen])),
            loco_loglik=float(cv.loco_score[cv.chosen]), marginal_loglik=cv.loco_marginal,
            # the setting acting nearest the teacher's rate on the same HMM, and its score
            **{f"nearest_{f}": v for f, v in zip(planning_cv.SETTING, cv.settings[near])},
            nearest_acting=float(cv.full_acting[near]),
            nearest_loglik=float(cv.loco_score[near]),
            fold_acting_min=float(folds.min()), fold_acting_max=float(folds.max()),
            **{f"table1_{m}_{a.lower()}": t1[a][m]
               for a in (*data_lib.ACTIONS, "Average") for m in t1["Average"]}))
        if progress is not None:
            progress.update(1)
    return rows


def table1_frame(ev, oracle=None, oracle_other=None) -> pd.DataFrame:
    """table1.csv: per action (and ``average``) the direct and indirect LOCO correlations against
    the target, the ground truth's (simulated cohorts), the same against the other target
    (``*_<other>``), and the paper's Table I (``paper_*``)."""
    other = evaluate_lib.other_target(ev.target)
    rows = []
    for i, a in enumerate((*data_lib.ACTIONS, "Average")):
        row = dict(action=a.lower(), direct=ev.table1[a]["direct"],
                   indirect=ev.table1[a]["indirect"], plain_mdp=ev.table1[a]["plain_mdp"])
        if oracle is not None:
            row["truth"] = (evaluate_lib.mean_of_defined(oracle) if a == "Average"
                            else float(oracle[i]))
        row[f"direct_{other}"] = ev.table1_other[a]["direct"]
        row[f"indirect_{other}"] = ev.table1_other[a]["indirect"]
        row[f"plain_mdp_{other}"] = ev.table1_other[a]["plain_mdp"]
        if oracle_other is not None:
            row[f"truth_{other}"] = (evaluate_lib.mean_of_defined(oracle_other) if a == "Average"
                                     else float(oracle_other[i]))
        row["paper_direct"], row["paper_indirect"] = evaluate_lib.PAPER_TABLE1[a]
        rows.append(row)
    return pd.DataFrame(rows)


def table2_frame(ev) -> pd.DataFrame:
    """table2.csv: per action the first and second feature groups selected against the target,
    the same against the other target (``*_<other>``), and the paper's Table II (``paper_*``)."""
    other = evaluate_lib.other_target(ev.target)
    label = report.group_label
    return pd.DataFrame([dict(action=a, first=label(f), second=label(s),
                              **{f"first_{other}": label(ev.table2_other[a][0]),
                                 f"second_{other}": label(ev.table2_other[a][1]),
                                 "paper_first": label(evaluate_lib.PAPER_TABLE2[a][0]),
                                 "paper_second": label(evaluate_lib.PAPER_TABLE2[a][1])})
                         for a, (f, s) in ev.table2.items()])


def run(config, run, options) -> str:
    c = config.imitation
    num_cohorts = int(c.sweep.num_cohorts)
    if num_cohorts:  # a cohort count that does not split over the devices fails now, not later
        sweep_lib.check_num_cohorts(num_cohorts, options.devices)
    key = jax.random.key(int(config.seed))
    k_data, k_eval, k_loop = jax.random.split(key, 3)
    truth = info = num_seconds = None
    if options.data:
        try:
            sessions, info = data_lib.load_sessions(options.data, strict=bool(c.data.strict))
        except data_lib.DataError as e:
            raise ConfigError(f"--data: {e}") from None
        if len(info.child_ids) < 2:
            raise ConfigError(f"--data: {options.data} holds {len(info.child_ids)} child; "
                              "leave-one-child-out needs at least 2")
    else:
        sessions, truth = triad.simulate_cohort(c, k_data)
        data_lib.write_sessions(run.path / "sessions.csv", sessions)
        num_seconds = int(np.asarray(sessions.mask).sum())
    num_fresh = 0 if options.data else int(c.evaluate.fresh_cohorts)
    steps = 4 + len(c.loop.models) * int(c.loop.iterations) + (num_cohorts > 0) + num_fresh
    bar = tqdm(total=steps, desc="imitation", unit="step")
    bar.set_postfix_str("evaluation (LOCO, selection)")
    bar.update(1)
    ev = evaluate_lib.evaluate(c, sessions, k_eval)
    bar.update(1)

    other = evaluate_lib.other_target(ev.target)
    sigma = evaluate_lib.config_sigma(c.evaluate)
    oracle = oracle_other = None
    if truth is not None:
        oracle, oracle_other = (evaluate_lib.table1_correlations(
            evaluate_lib.truth_probs(truth, t), sessions, sigma, t) for t in (ev.target, other))
    t1 = table1_frame(ev, oracle, oracle_other)
    t1.to_csv(run.path / "table1.csv", index=False)
    t2 = table2_frame(ev)
    t2.to_csv(run.path / "table2.csv", index=False)
    sweep = pd.DataFrame([dict(ridge=r, **dict(zip(data_lib.ACTIONS, v)),
                               average=evaluate_lib.mean_of_defined(v))
                          for r, v in ev.ridge_sweep.items()])
    sweep.to_csv(run.path / "ridge_sweep.csv", index=False)
    rhythm = json_safe(ev.rhythm)  # NaN (no full window) -> None, null in the JSON
    run.write_json("rhythm.json", rhythm)
    run.write_json("relationships.json", ev.relationships)
    diag = ev.indirect_diagnostics
    run.write_json("indirect.json", json_safe({k: v for k, v in diag.items() if k != "grid"}))
    grid = pd.DataFrame(diag["grid"])
    grid["policy"] = [" ".join(p) for p in grid.policy]
    grid.to_csv(run.path / "indirect_grid.csv", index=False)
    cv = ev.indirect_cv
    folds = pd.DataFrame(cv.folds)
    folds["verdict"] = [planning_cv.policy_verdict(p) for p in cv.fold_policy_probs]
    folds["plain_verdict"] = [planning_cv.policy_verdict(p) for p in cv.fold_plain_policies]
    for col in ("policy", "plain_policy"):
        folds[col] = [" ".join(p) for p in folds[col]]
    for i, name in enumerate(planning_cv.SETTING):
        folds.insert(1 + i, name, [st[i] for st in folds.setting])
    folds = folds.drop(columns="setting")
    folds.to_csv(run.path / "indirect_folds.csv", index=False)
    pd.DataFrame([dict(zip(planning_cv.SETTING, st), loco_loglik=float(sc),
                       full_acting=float(a_), full_policy=" ".join(
                           data_lib.ACTIONS[x] for x in pol), plain_mdp=i == len(cv.settings) - 1)
                  for i, (st, sc, a_, pol) in enumerate(zip(
                      cv.settings, cv.loco_score, cv.full_acting,
                      cv.full_policies))]).to_csv(run.path / "indirect_cv.csv", index=False)
    run.log(stage="imitation", target=ev.target,
            **{f"table1_{r.action}_{m}": float(getattr(r, m))
               for r in t1.itertuples() for m in ("direct", "indirect")},
            rhythm_direct=rhythm["direct_demeaned"], rhythm_indirect=rhythm["indirect_demeaned"],
            rhythm_baseline=rhythm["baseline_demeaned"],
            rhythm_coin_flip=rhythm["coin_flip_demeaned"],
            **{f"timing_skill_{k}": v for k, v in rhythm["timing"]["skill"].items()},
            indirect_acting_share=diag["acting_share"],
            plain_mdp_acting_share=diag["plain_acting_share"],
            demonstrations_action_rate=diag["demonstrations_rate"],
            # the choices "auto" resolved by device: which fits made the numbers above
            direct_solver=logistic.Solver.from_config(c.direct).name,
            indirect_scan="parallel" if iohmm.parallel_scan(c.indirect.scan) else "sequential")

    fig4_kernels(sessions, run.figures / "fig4_kernels.png", num_scales=int(c.direct.num_scales),
                 kernel=c.direct.kernel)
    fig5_relationships(ev.relationships, run.figures / "fig5_relationships.png")
    fig_spectra({k: np.asarray(v, float) for k, v in rhythm["spectra"].items()},
                int(c.evaluate.rhythm_window_s), run.figures / "spectra.png")
    fig_timing(rhythm["timing"], run.figures / "timing.png")

    fresh_lines = []
    if num_fresh:
        bar.set_postfix_str(f"{num_fresh} fresh cohorts")
        # their own key stream, so the results above stay as without them
        fresh = pd.DataFrame(fresh_cohort_rows(c, jax.random.fold_in(key, 4), num_fresh, bar))
        fresh.to_csv(run.path / "fresh_cohorts.csv", index=False)
        fresh_lines = report.fresh_lines(fresh, c)

    sweep_lines = []
    if num_cohorts:
        bar.set_postfix_str(f"sweep over {num_cohorts} cohorts")
        # its own key stream, so the three above (and their results) stay as without a sweep
        sweep_lines = sweep_cohorts(c, jax.random.fold_in(key, 3), run, options.devices)
        bar.update(1)

    bar.set_postfix_str("deployable models")
    hmm, policy, policy_probs = ev.indirect_model
    save_pytree(run.sub("models") / "direct", ev.direct_model._asdict())
    save_pytree(run.sub("models") / "indirect", {"hmm": hmm._asdict(), "policy": policy,
                                                 "policy_probs": policy_probs})
    bar.update(1)

    bar.set_postfix_str("closing the loop")
    baseline = (sessions, truth) if truth is not None else None
    rows = []
    for model in c.loop.models:
        rows += loop_lib.close_the_loop(c, k_loop, model, baseline=baseline, progress=bar,
                                        plan=cv.chosen_planning())
    loop_df = pd.DataFrame(rows)
    loop_df.to_csv(run.path / "loop.csv", index=False)
    for r in rows:
        run.log(stage="imitation_loop", **r)
    fig_loop(loop_df, run.figures / "loop.png")
    bar.update(1)
    bar.close()

    return "\n".join([
        *report.data_lines(c, options.data, info, num_seconds),
        *(report.teacher_lines(c) if truth is not None else []),
        *report.table1_lines(t1, c, ev.target, sigma, truth=oracle is not None),
        *report.table2_lines(t2, ev.target, ev.selection_scores),
        *report.rhythm_lines(rhythm, c),
        *report.relationship_lines(ev.relationships),
        *report.indirect_lines(diag, c, ev),
        *fresh_lines,
        *sweep_lines,
        *report.loop_lines(loop_df, options.data),
    ])
