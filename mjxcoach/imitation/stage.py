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
``sweep.json`` (mean and std across cohorts).
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from tqdm import tqdm

from mjxcoach.config import ConfigError
from mjxcoach.imitation import data as data_lib
from mjxcoach.imitation import evaluate as evaluate_lib
from mjxcoach.imitation import features as features_lib
from mjxcoach.imitation import loop as loop_lib
from mjxcoach.imitation import sweep as sweep_lib
from mjxcoach.imitation import triad
from mjxcoach.io.checkpoints import save_pytree
from mjxcoach.io.figures import save_figure
from mjxcoach.io.rundir import json_safe


def _md_table(df: pd.DataFrame, floatfmt: str = ".4f") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = [("n/a" if np.isnan(v) else format(v, floatfmt)) if isinstance(v, float)
                 else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fig4_kernels(sessions, path, channel: int = 4, num_scales: int = 16, seconds: int = 120,
                 kernel: str = "box"):
    """One channel's binary series (stem plot) and its 16 kernel features (the paper's Fig. 4;
    default channel: teacher or robot said the name)."""
    import matplotlib.pyplot as plt

    s = data_lib.Sessions(*map(jnp.asarray, sessions))
    x = np.asarray(features_lib.channels(s.observations, s.action))[0, :seconds, channel]
    seconds = x.shape[0]  # sessions shorter than the requested window (tiny test configs)
    f = np.asarray(features_lib.history_features(jnp.asarray(x)[:, None], num_scales, kernel))
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    axes[0].stem(np.arange(seconds), x, basefmt=" ")
    axes[0].set_ylabel(features_lib.GROUP_LABELS[channel], fontsize=8)
    for w in range(num_scales):
        axes[1].plot(f[:, w], color=plt.cm.viridis(w / num_scales), lw=1)
    axes[1].set_ylabel(f"{kernel} kernels 1..{num_scales} s")
    axes[1].set_xlabel("second")
    return save_figure(fig, path)


def fig5_relationships(rel: dict, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(rel), figsize=(4 * len(rel), 3.2))
    for ax, (_, r) in zip(np.atleast_1d(axes), rel.items()):
        ax.plot(r["seconds"], r["model"], "o-", label="direct model (LOCO)")
        ax.plot(r["seconds"], r["coded"], "s--", alpha=0.7, label="coded rate (target)")
        ax.set_title(r["title"])
        ax.set_xlabel(r["xlabel"], fontsize=8)
        ax.set_ylabel("P(action)")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    return save_figure(fig, path)


def fig_spectra(spectra: dict, window: int, path):
    import matplotlib.pyplot as plt

    freq = np.fft.rfftfreq(window, d=1.0)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
    for ax, sfx in zip(axes, ("", "_demeaned")):
        for name in ("demonstrations", "direct", "indirect", "baseline", "coin_flip"):
            ax.semilogy(freq[1:], np.maximum(spectra[name + sfx][1:], 1e-6), label=name)
        ax.set_xlabel("frequency (1/s)")
        ax.set_title("power spectrum" + (" (window mean removed)" if sfx else ""))
    axes[0].legend(fontsize=7)
    return save_figure(fig, path)


def fig_loop(df: pd.DataFrame, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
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

    def cell(m, i=None):
        t = summary[f"table1_{m}"]
        mean, std = (t["average_mean"], t["average_std"]) if i is None else (t["mean"][i],
                                                                            t["std"][i])
        return "n/a" if mean is None else f"{mean:.3f} ± {std:.3f}"

    names = (("direct", "direct"), ("indirect", "indirect"), ("truth", "ground-truth policy"))
    table = pd.DataFrame([{"action": label, **{title: cell(m, i) for m, title in names}}
                          for i, label in enumerate(data_lib.ACTION_LABELS)]
                         + [{"action": "Average", **{title: cell(m) for m, title in names}}])
    modes = ", ".join(f"{a}: {_group_label(g)} ({share:.0%})" for a, g, share in zip(
        actions, summary["table2_first_mode"], summary["table2_first_mode_share"]))
    return [f"## Sweep over {n} simulated cohorts (Table I, mean ± std across cohorts)", "",
            _md_table(table), "",
            f"Each cohort: a fresh simulated cohort ({c.cohort.num_children} children, the "
            f"fixed-frequency robot, the teacher `imitation.teacher`), direct and indirect LOCO "
            f"as above. Table II, the most frequent first group per action (share of cohorts): "
            f"{modes}. Per cohort: [sweep.csv](sweep.csv); summary: [sweep.json](sweep.json).",
            ""]


def _group_label(g: int) -> str:
    """Table II cell: a feature group, or n/a where no group has a correlation (-1)."""
    return features_lib.GROUP_LABELS[g] if g >= 0 else "n/a (action never coded)"


def _fmt(x, digits: int = 3) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def table1_frame(ev, oracle=None, oracle_other=None) -> pd.DataFrame:
    """table1.csv: per action (and ``average``) the direct and indirect LOCO correlations against
    the target, the ground truth's (simulated cohorts), the same against the other target
    (``*_<other>``), and the paper's Table I (``paper_*``)."""
    other = evaluate_lib.other_target(ev.target)
    rows = []
    for i, a in enumerate((*data_lib.ACTIONS, "Average")):
        row = dict(action=a.lower(), direct=ev.table1[a]["direct"],
                   indirect=ev.table1[a]["indirect"])
        if oracle is not None:
            row["truth"] = (evaluate_lib.mean_of_defined(oracle) if a == "Average"
                            else float(oracle[i]))
        row[f"direct_{other}"] = ev.table1_other[a]["direct"]
        row[f"indirect_{other}"] = ev.table1_other[a]["indirect"]
        if oracle_other is not None:
            row[f"truth_{other}"] = (evaluate_lib.mean_of_defined(oracle_other) if a == "Average"
                                     else float(oracle_other[i]))
        row["paper_direct"], row["paper_indirect"] = evaluate_lib.PAPER_TABLE1[a]
        rows.append(row)
    return pd.DataFrame(rows)


def table1_markdown(t1: pd.DataFrame, target: str, other: str) -> pd.DataFrame:
    names = {"direct": "direct", "indirect": "indirect", "truth": "ground-truth policy",
             f"direct_{other}": f"direct ({other})", f"indirect_{other}": f"indirect ({other})",
             f"truth_{other}": f"ground truth ({other})", "paper_direct": "paper direct",
             "paper_indirect": "paper indirect"}
    md = t1.rename(columns=names)
    md["action"] = list(data_lib.ACTION_LABELS) + ["Average"]
    return md


def _teacher_rules(c) -> list[str]:
    """The simulated teacher's rules, the cohort's ground truth, as the report states them."""
    t, r = c.teacher, c.robot
    return [
        "## The simulated teacher (the cohort's ground truth)", "",
        "Each second the robot says the name every "
        f"{r.reminder_period_s} s (random phase), and the teacher wants an action by the first "
        "of these rules that fires (each with its probability, else the next is tried): "
        f"(1) feedback the second after a correct touch (p = {t.feedback_prob}); "
        f"(2) a hint when no correct answer for {t.hint_after_s} s and no hint in the last "
        f"{t.hint_gap_s} s (p = {t.hint_prob} per second); "
        f"(3) the name again right after it was said (p = {t.double_repeat_prob}); "
        f"(4) a question after a wrong touch (p = {t.ask_after_wrong_prob}); "
        f"(5) the name (p = {t.repeat_prob}) or (6) a question (p = {t.ask_prob}) at any "
        "second. She acts herself only where she wants an action the robot is not taking "
        "(`imitation.teacher`, `mjxcoach.imitation.triad.teacher_policy`).", "",
        "These rules are what a model of this cohort can recover. Recovering them (Table I "
        "against the ground-truth ceiling, Table II against rules 1-4, Fig. 5 against rules 1-3) "
        "checks that the pipeline is correct; it is not evidence for the paper's findings, "
        "which come from one real teacher.", ""]


def _rhythm_lines(rhythm: dict, c) -> list[str]:
    cell = lambda k: _fmt(rhythm.get(k), 4)
    table = pd.DataFrame([
        {"measure": "without each window's mean", "direct": cell("direct_demeaned"),
         "indirect": cell("indirect_demeaned"), "fixed-frequency baseline":
             cell("baseline_demeaned"), "coin flip": cell("coin_flip_demeaned"),
         "paper (direct / indirect / baseline)": "not reported"},
        {"measure": "as in the paper (0-frequency term kept)", "direct": cell("direct"),
         "indirect": cell("indirect"), "fixed-frequency baseline": cell("baseline"),
         "coin flip": cell("coin_flip"), "paper (direct / indirect / baseline)": " / ".join(
             f"{v:.4f}" for v in evaluate_lib.PAPER_RHYTHM.values())}])
    return [
        "## Rhythm (cosine of action/no-action power spectra, 2-minute windows)", "",
        _md_table(table), "",
        "Demonstrations: the target's action / no-action series (action rate "
        f"{_fmt(rhythm.get('action_rate'), 3)}). The coin flip acts in each second "
        "independently at that rate (its expected spectrum, in closed form): a model with no "
        "rhythm. The first row leads: with the 0-frequency term kept, a spectrum is mostly its "
        "mean, so any two sparse series look alike (the coin flip's score there). "
        f"{rhythm['num_windows']} windows. "
        + ("" if rhythm["num_windows"] else
           f"No session lasts `imitation.evaluate.rhythm_window_s` = "
           f"{c.evaluate.rhythm_window_s} s, so the rhythm is not computed (n/a). ")
        + "[rhythm.json](rhythm.json)", "",
        "![spectra](figures/spectra.png)", ""]


def _indirect_lines(diag: dict, c, ev) -> list[str]:
    """The deployable indirect model per hidden state, its acting share and its sensitivity."""
    ind = c.indirect
    names = data_lib.OBSERVATIONS
    em = np.asarray(diag["emission"])
    states = pd.DataFrame([{
        "state": k, "share of seconds": diag["occupancy"][k],
        "emits": (", ".join(f"{names[j]} {em[k, j]:.2f}" for j in np.argsort(-em[k])[:2])
                  if em.ndim == 2 and em.shape[1] == len(names) else "categorical"),
        "reward R(s)": diag["reward"][k], "policy": data_lib.ACTIONS[diag["policy"][k]],
        "seconds of each action (repeat/ask/hint/feedback/none)": " / ".join(
            f"{x:.0f}" for x in diag["action_seconds"][k])} for k in range(len(diag["policy"]))])
    grid = pd.DataFrame(diag["grid"])
    mine = grid[(grid.reward == ind.reward) & (grid.pairing == ind.pairing)
                & (grid.action_cost == float(ind.action_cost))]
    cells = mine.assign(cell=[f"{a:.2f} ({''.join(x[0] for x in p)})"
                              for a, p in zip(mine.acting_share, mine.policy)])
    pivot = cells.pivot(index="prior", columns="gamma", values="cell").reset_index()
    pivot["prior"] = [f"{x:g}" for x in pivot.prior]
    pivot.columns = ["transition prior"] + [f"gamma {g:g}" for g in pivot.columns[1:]]
    at = grid[(grid.prior == float(ind.transition_prior)) & (grid.gamma == float(ind.gamma))]
    readings = ", ".join(f"{r.reward}/{r.pairing}/cost {r.action_cost:g}: {r.acting_share:.2f} "
                         f"({''.join(x[0] for x in r.policy)})" for r in at.itertuples())
    share, demo = diag["acting_share"], diag["demonstrations_rate"]
    return [
        "## The indirect model (deployable: fitted on every session)", "",
        _md_table(states, ".3f"), "",
        f"Reward `{ind.reward}` (`imitation.indirect.reward`: `no_intervention` is eq. 2 as "
        "the paper's text reads it three times, \"low rewards to states in which the teacher "
        "was likely to act\"; `as_printed` is the printed formula's sign, which rewards making "
        f"her step in), pairing `{ind.pairing}`, discount {ind.gamma}, transition prior "
        f"{ind.transition_prior} pseudo-seconds toward the no-action rows, action cost "
        f"{ind.action_cost} (`mjxcoach.imitation.planning`). Played on its filtered belief, "
        "as deployed, the "
        f"policy acts in **{share:.1%}** of the seconds; the demonstrations' action rate is "
        f"{demo:.1%} ({ev.target} actions; merged {diag['merged_rate']:.1%}), a ratio of "
        f"{share / demo if demo else float('nan'):.2f}. Per fold (action per state): "
        f"{json.dumps([[data_lib.ACTIONS[a] for a in p] for p in ev.indirect_policies[:3]])} "
        "...", "",
        "Why the policy acts as it does: the same HMM re-planned under each transition prior "
        f"and discount at action cost {ind.action_cost} (share of seconds acting, and the "
        "policy's action per state by initial: r(epeat) a(sk) h(int) f(eedback) n(one)); the "
        "whole grid, both readings, pairings and costs, is "
        "[indirect_grid.csv](indirect_grid.csv):", "",
        _md_table(pivot), "",
        f"At prior {ind.transition_prior} and discount {ind.gamma}, by reading/pairing/cost: "
        f"{readings}. With prior 0 the planner trusts transition rows the data barely (or "
        "never) shows; with cost 0 it acts wherever an action's row looks better by any "
        "amount. [indirect.json](indirect.json)", ""]


def run(config, run, options) -> str:
    c = config.imitation
    num_cohorts = int(c.sweep.num_cohorts)
    if num_cohorts:  # a cohort count that does not split over the devices fails now, not later
        sweep_lib.check_num_cohorts(num_cohorts, options.devices)
    key = jax.random.key(int(config.seed))
    k_data, k_eval, k_loop = jax.random.split(key, 3)
    notes = []
    truth = None
    if options.data:
        try:
            sessions, info = data_lib.load_sessions(options.data, strict=bool(c.data.strict))
        except data_lib.DataError as e:
            raise ConfigError(f"--data: {e}") from None
        if len(info.child_ids) < 2:
            raise ConfigError(f"--data: {options.data} holds {len(info.child_ids)} child; "
                              "leave-one-child-out needs at least 2")
        source = (f"coded sessions `{options.data}`: {len(info.child_ids)} children, "
                  f"{len(info.session_ids)} sessions, {info.num_rows} s")
        notes.append(f"Seconds with more than one teacher action (kept the most specific, "
                     f"feedback > hint > ask > repeat; `--set imitation.data.strict=true` makes "
                     f"them errors): {info.num_teacher_conflicts}; seconds "
                     f"where the robot said the name during another teacher action: "
                     f"{info.num_robot_overlaps}.")
        child_ids = info.child_ids
    else:
        sessions, truth = triad.simulate_cohort(c, k_data)
        child_ids = None
        data_lib.write_sessions(run.path / "sessions.csv", sessions)
        n_sec = int(np.asarray(sessions.mask).sum())
        source = (f"simulated cohort: {c.cohort.num_children} children, {n_sec} s in all "
                  f"([sessions.csv](sessions.csv)); ground-truth teacher `imitation.teacher`")
    steps = 4 + len(c.loop.models) * int(c.loop.iterations) + (num_cohorts > 0)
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
    t2 = pd.DataFrame([dict(action=a, first=_group_label(f), second=_group_label(s),
                            **{f"first_{other}": _group_label(ev.table2_other[a][0]),
                               f"second_{other}": _group_label(ev.table2_other[a][1]),
                               "paper_first": _group_label(evaluate_lib.PAPER_TABLE2[a][0]),
                               "paper_second": _group_label(evaluate_lib.PAPER_TABLE2[a][1])})
                       for a, (f, s) in ev.table2.items()])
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
    run.log(stage="imitation", target=ev.target,
            **{f"table1_{r.action}_{m}": float(getattr(r, m))
               for r in t1.itertuples() for m in ("direct", "indirect")},
            rhythm_direct=rhythm["direct_demeaned"], rhythm_indirect=rhythm["indirect_demeaned"],
            rhythm_baseline=rhythm["baseline_demeaned"],
            rhythm_coin_flip=rhythm["coin_flip_demeaned"],
            indirect_acting_share=diag["acting_share"],
            demonstrations_action_rate=diag["demonstrations_rate"])

    fig4_kernels(sessions, run.figures / "fig4_kernels.png", num_scales=int(c.direct.num_scales),
                 kernel=c.direct.kernel)
    fig5_relationships(ev.relationships, run.figures / "fig5_relationships.png")
    fig_spectra({k: np.asarray(v, float) for k, v in rhythm["spectra"].items()},
                int(c.evaluate.rhythm_window_s), run.figures / "spectra.png")

    sweep_lines = []
    if num_cohorts:
        bar.set_postfix_str(f"sweep over {num_cohorts} cohorts")
        # its own key stream, so the three above (and their results) stay as without a sweep
        sweep_lines = sweep_cohorts(c, jax.random.fold_in(key, 3), run, options.devices)
        bar.update(1)

    bar.set_postfix_str("deployable models")
    hmm, policy = ev.indirect_model
    save_pytree(run.sub("models") / "direct", ev.direct_model._asdict())
    save_pytree(run.sub("models") / "indirect", {"hmm": hmm._asdict(), "policy": policy})
    bar.update(1)

    bar.set_postfix_str("closing the loop")
    baseline = (sessions, truth) if truth is not None else None
    rows = []
    for model in c.loop.models:
        rows += loop_lib.close_the_loop(c, k_loop, model, baseline=baseline, progress=bar)
    loop_df = pd.DataFrame(rows)
    loop_df.to_csv(run.path / "loop.csv", index=False)
    for r in rows:
        run.log(stage="imitation_loop", **r)
    fig_loop(loop_df, run.figures / "loop.png")
    bar.update(1)
    bar.close()

    # ---------------------------------------------------------------- report section
    loop_cols = ["model", "iteration", "intervention_rate", "robot_action_rate",
                 "robot_matches_wanted", "rhythm_cosine", "rhythm_cosine_demeaned"]
    sel = ev.selection_scores
    md_t2 = t2.copy()
    md_t2["action"] = list(data_lib.ACTION_LABELS)
    what = {"teacher": "the teacher's own actions (the paper's target: \"the actual actions of "
                       "the teacher\")",
            "merged": "the triad's merged action (teacher or robot, the 5 actions the models "
                      "are fitted to; the robot's reminder counts as a repeat)"}
    lines = [
        f"Data: {source}.", *notes, "",
        *(_teacher_rules(c) if truth is not None else []),
        "## Table I: leave-one-child-out correlation with the smoothed actions", "",
        _md_table(table1_markdown(t1, ev.target, other)), "",
        (f"Target: {what[ev.target]}, smoothed by a Gaussian of sigma {sigma:.2f} s "
         f"(`imitation.evaluate.smooth_width` = {c.evaluate.smooth_width}, width "
         f"{c.evaluate.smooth_width_s} s); the `({other})` columns score the same "
         f"probabilities against {what[other]} (`imitation.evaluate.target`). n/a: the model "
         "never varies its prediction, or the action is never coded (the average skips these). "
         f"Direct model ridge {c.direct.ridge} (sum of cross-entropy + ridge/2 |W|^2), "
         f"`{c.direct.kernel}` kernels; sweep in "
         "[ridge_sweep.csv](ridge_sweep.csv) (not used to pick the ridge). "
         + ("The ground-truth columns correlate the simulator's own teaching policy with the "
            "same smoothed actions: what knowing the teacher's rules scores (not a bound: the "
            "smoothing can favour a blurrier prediction than the rules' second-exact one). "
            if oracle is not None else "")
         + "The paper's columns are its Table I (8 children, one teacher)."),
        "",
        "## Table II: sequential feature-group selection (action vs rest)", "",
        _md_table(md_t2), "",
        f"`first`, `second`: selected against {ev.target} actions; `*_{other}`: against "
        f"{other} actions; `paper_*`: the paper's Table II. First-round LOCO correlation of the "
        "chosen group: " + ", ".join(
            f"{a} {_fmt(np.max(sel[i, 0], initial=-np.inf, where=~np.isnan(sel[i, 0])))}"
            for i, a in enumerate(data_lib.ACTIONS)) + ".",
        "",
        *_rhythm_lines(rhythm, c),
        "## Learned relationships (Fig. 5) and the kernels (Fig. 4)", "",
        "Each action is drawn against its most salient channel, the first feature group "
        "Table II selects for it: "
        + "; ".join(f"{a}: {r['channel']}" for a, r in ev.relationships.items()) + ".", "",
        "![fig5](figures/fig5_relationships.png)", "",
        "![fig4](figures/fig4_kernels.png)", "",
        *_indirect_lines(diag, c, ev),
        *sweep_lines,
        "## Closing the loop (simulated teacher intervenes where the robot departs)", "",
        *([f"With `--data` there is no model of the teacher to deploy against, so this section "
           f"runs on a **simulated** cohort (`imitation.cohort`, teacher `imitation.teacher`), "
           f"not on `{options.data}`.", ""] if options.data else []),
        _md_table(loop_df[loop_cols], ".3f"), "",
        "![loop](figures/loop.png)", "",
    ]
    base = loop_df[loop_df.iteration == 0].iloc[0]
    first_int = base.intervention_rate
    for model, g in loop_df.groupby("model"):
        last = g.iloc[-1]
        verdict = ("falls" + (" to zero" if last.intervention_rate == 0 else
                              " but does not reach zero")
                   if last.intervention_rate < first_int else "does not fall")
        if last.intervention_rate < first_int and (last.robot_matches_wanted
                                                   <= base.robot_matches_wanted):
            # she only steps in for a missing or different action; a robot that acts when
            # she wants none lowers the rate without following her policy
            verdict += ("; it falls only because the robot over-acts, not because it follows "
                        f"her policy better (her wanted action in {last.robot_matches_wanted:.0%}"
                        f" of the seconds, the fixed-frequency robot's "
                        f"{base.robot_matches_wanted:.0%})")
        lines.append(f"{model}: the intervention rate {verdict}: {first_int:.3f} with the "
                     f"fixed-frequency robot, {last.intervention_rate:.3f} after {len(g) - 1} "
                     f"iteration(s), while the robot acts in {last.robot_action_rate:.0%} of "
                     f"the seconds (the teacher wants an action in "
                     f"{last.wanted_action_rate:.0%}) and takes her wanted action in "
                     f"{last.robot_matches_wanted:.0%}.")
    del child_ids
    return "\n".join(lines)
