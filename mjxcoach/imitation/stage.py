"""``python train.py imitation``: learn a teaching policy from (simulated or coded) sessions.

Default: a simulated cohort (8 children, about 4 minutes each, the ground-truth teacher of
``imitation.teacher``), written as ``sessions.csv`` in the coded-sessions schema. ``--data FILE``
analyses real coded sessions instead (the loader's counted fixes are reported).

Writes ``table1.csv`` (``action, direct, indirect``), ``table2.csv`` (``action, first,
second``), ``ridge_sweep.csv``, ``rhythm.json``, ``loop.csv`` (closing the loop, simulated teacher),
``models/`` (direct and indirect models fitted on every session), figures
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


def fig4_kernels(sessions, path, channel: int = 4, num_scales: int = 16, seconds: int = 120):
    """One channel's binary series (stem plot) and its 16 box-kernel features (the paper's Fig. 4;
    default channel: teacher or robot said the name)."""
    import matplotlib.pyplot as plt

    s = data_lib.Sessions(*map(jnp.asarray, sessions))
    x = np.asarray(features_lib.channels(s.observations, s.action))[0, :seconds, channel]
    seconds = x.shape[0]  # sessions shorter than the requested window (tiny test configs)
    f = np.asarray(features_lib.history_features(jnp.asarray(x)[:, None], num_scales))
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    axes[0].stem(np.arange(seconds), x, basefmt=" ")
    axes[0].set_ylabel(features_lib.GROUP_LABELS[channel], fontsize=8)
    for w in range(num_scales):
        axes[1].plot(f[:, w], color=plt.cm.viridis(w / num_scales), lw=1)
    axes[1].set_ylabel("box kernels 1..16 s")
    axes[1].set_xlabel("second")
    return save_figure(fig, path)


def fig5_relationships(rel: dict, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(rel), figsize=(4 * len(rel), 3.2))
    for ax, (_, r) in zip(np.atleast_1d(axes), rel.items()):
        ax.plot(r["seconds"], r["model"], "o-", label="direct model (LOCO)")
        ax.plot(r["seconds"], r["coded"], "s--", alpha=0.7, label="coded rate")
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
        for name in ("demonstrations", "direct", "indirect", "baseline"):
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


def _policy_note(policy) -> str:
    """A warning where the deployable indirect policy never chooses no action."""
    policy = np.asarray(policy)
    if (policy == data_lib.ACTIONS.index("none")).any():
        return ""
    return (" The deployable indirect policy takes an action in every HMM state, so the robot "
            "acts every second; its Table I entries for the actions it never takes are n/a.")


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

    t1 = pd.DataFrame([dict(action=a, direct=ev.table1[a]["direct"],
                            indirect=ev.table1[a]["indirect"])
                       for a in (*data_lib.ACTIONS, "Average")])
    t1.loc[t1.action == "Average", "action"] = "average"
    t1.to_csv(run.path / "table1.csv", index=False)
    t2 = pd.DataFrame([dict(action=a, first=_group_label(f), second=_group_label(s))
                       for a, (f, s) in ev.table2.items()])
    t2.to_csv(run.path / "table2.csv", index=False)
    sweep = pd.DataFrame([dict(ridge=r, **dict(zip(data_lib.ACTIONS, v)),
                               average=evaluate_lib.mean_of_defined(v))
                          for r, v in ev.ridge_sweep.items()])
    sweep.to_csv(run.path / "ridge_sweep.csv", index=False)
    rhythm = json_safe(ev.rhythm)  # NaN (no full window) -> None, null in the JSON
    run.write_json("rhythm.json", rhythm)
    run.write_json("relationships.json", ev.relationships)
    oracle = None
    if truth is not None:
        oracle = evaluate_lib.table1_correlations(truth.policy_probs, sessions,
                                                  float(c.evaluate.smooth_sigma_s))
    run.log(stage="imitation", **{f"table1_{r.action}_{m}": float(getattr(r, m))
                                  for r in t1.itertuples() for m in ("direct", "indirect")},
            rhythm_direct=rhythm["direct"], rhythm_indirect=rhythm["indirect"],
            rhythm_baseline=rhythm["baseline"])

    fig4_kernels(sessions, run.figures / "fig4_kernels.png", num_scales=int(c.direct.num_scales))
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
    md_t1 = t1.copy()
    md_t1["action"] = list(data_lib.ACTION_LABELS) + ["Average"]
    if oracle is not None:
        md_t1["ground-truth policy"] = list(oracle) + [evaluate_lib.mean_of_defined(oracle)]
    md_t2 = t2.copy()
    md_t2["action"] = list(data_lib.ACTION_LABELS)
    loop_cols = ["model", "iteration", "intervention_rate", "robot_action_rate",
                 "robot_matches_wanted", "rhythm_cosine", "rhythm_cosine_demeaned"]
    sel = ev.selection_scores
    lines = [
        f"Data: {source}.", *notes, "",
        "## Table I: leave-one-child-out correlation with the smoothed (2 s) actions", "",
        _md_table(md_t1), "",
        ("The target is the triad's action in each second, teacher or robot merged as in the "
         "model's 5 actions (the robot's reminder counts as a repeat); n/a: the model never "
         "varies its prediction, or the action is never coded (the average skips these). "
         f"Direct model ridge {c.direct.ridge} (sum of cross-entropy + ridge/2 |W|^2); sweep in "
         "[ridge_sweep.csv](ridge_sweep.csv) (not used to pick the ridge). "
         + ("The ground-truth column correlates the simulator's own teaching policy with the "
            "same smoothed actions: the ceiling for any model." if oracle is not None else "")),
        "",
        "## Table II: sequential feature-group selection (action vs rest)", "",
        _md_table(md_t2), "",
        "First-round LOCO correlation of the chosen group: " + ", ".join(
            f"{a} {_fmt(np.max(sel[i, 0], initial=-np.inf, where=~np.isnan(sel[i, 0])))}"
            for i, a in enumerate(data_lib.ACTIONS)) + ".",
        "",
        "## Rhythm (cosine of action/no-action power spectra, 2-minute windows)", "",
        f"direct {_fmt(rhythm['direct'], 4)}, indirect {_fmt(rhythm['indirect'], 4)}, "
        f"fixed-frequency baseline {_fmt(rhythm['baseline'], 4)} (paper: 0.9687, 0.9420, "
        f"0.9115); without each window's mean: direct {_fmt(rhythm['direct_demeaned'], 4)}, "
        f"indirect {_fmt(rhythm['indirect_demeaned'], 4)}, baseline "
        f"{_fmt(rhythm['baseline_demeaned'], 4)}. {rhythm['num_windows']} windows. "
        + ("" if rhythm["num_windows"] else
           f"No session lasts `imitation.evaluate.rhythm_window_s` = "
           f"{c.evaluate.rhythm_window_s} s, so the rhythm is not computed (n/a). ")
        + "[rhythm.json](rhythm.json)", "",
        "![spectra](figures/spectra.png)", "",
        "## Learned relationships (Fig. 5) and the kernels (Fig. 4)", "",
        "Each action is drawn against its most salient channel, the first feature group "
        "Table II selects for it: "
        + "; ".join(f"{a}: {r['channel']}" for a, r in ev.relationships.items()) + ".", "",
        "![fig5](figures/fig5_relationships.png)", "",
        "![fig4](figures/fig4_kernels.png)", "",
        f"Indirect policies per fold (action per HMM state): "
        f"{json.dumps([[data_lib.ACTIONS[a] for a in p] for p in ev.indirect_policies[:3]])} "
        f"... (reward `{c.indirect.reward}`)." + _policy_note(policy), "",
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
