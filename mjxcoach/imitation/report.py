"""The imitation stage's report section (``python train.py imitation``), one function per part:
where the sessions come from, the simulated teacher, Table I, Table II, the rhythm, Fig. 4 / 5, the
indirect model, the sweep over cohorts and closing the loop.

Each function takes results the stage has already computed (config values, the tables' frames,
the evaluation result, the loop's rows) and returns markdown: a list of lines (the stage joins
them with newlines) or, for a table, a frame. Nothing here computes a result or writes a file.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from mjxcoach.imitation import data as data_lib
from mjxcoach.imitation import evaluate as evaluate_lib
from mjxcoach.imitation import features as features_lib

# what each Table I target is, as the report names it
TARGETS = {"teacher": "the teacher's own actions (the paper's target: \"the actual actions of "
                      "the teacher\")",
           "merged": "the triad's merged action (teacher or robot; the robot's reminder "
                     "counts as a repeat)"}
LOOP_COLUMNS = ["model", "iteration", "intervention_rate", "robot_action_rate",
                "robot_matches_wanted", "rhythm_cosine", "rhythm_cosine_demeaned"]


def _md_table(df: pd.DataFrame, floatfmt: str = ".4f") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = [("n/a" if np.isnan(v) else format(v, floatfmt)) if isinstance(v, float)
                 else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt(x, digits: int = 3) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def group_label(g: int) -> str:
    """Table II cell: a feature group, or n/a where no group has a correlation (-1)."""
    return features_lib.GROUP_LABELS[g] if g >= 0 else "n/a (action never coded)"


def data_lines(c, data: str | None, info=None, num_seconds: int | None = None) -> list[str]:
    """Where the sessions come from: the coded sessions ``data`` (``info``: what their loader
    counted and fixed) or, without ``data``, the simulated cohort of ``num_seconds`` seconds."""
    if not data:
        return [f"Data: simulated cohort: {c.cohort.num_children} children, {num_seconds} s in "
                f"all ([sessions.csv](sessions.csv)); ground-truth teacher `imitation.teacher`.",
                ""]
    return [f"Data: coded sessions `{data}`: {len(info.child_ids)} children, "
            f"{len(info.session_ids)} sessions, {info.num_rows} s.",
            f"Seconds with more than one teacher action (kept the most specific, "
            f"feedback > hint > ask > repeat; `--set imitation.data.strict=true` makes "
            f"them errors): {info.num_teacher_conflicts}; seconds "
            f"where the robot said the name during another teacher action: "
            f"{info.num_robot_overlaps}.", ""]


def teacher_lines(c) -> list[str]:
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


def table1_markdown(t1: pd.DataFrame, target: str, other: str) -> pd.DataFrame:
    """table1.csv's frame with the report's column names and action labels."""
    names = {"direct": "direct", "indirect": "indirect", "truth": "ground-truth policy",
             f"direct_{other}": f"direct ({other})", f"indirect_{other}": f"indirect ({other})",
             f"truth_{other}": f"ground truth ({other})", "paper_direct": "paper direct",
             "paper_indirect": "paper indirect"}
    md = t1.rename(columns=names)
    md["action"] = list(data_lib.ACTION_LABELS) + ["Average"]
    return md


def table1_lines(t1: pd.DataFrame, c, target: str, sigma: float, truth: bool) -> list[str]:
    """Table I (``t1``: table1.csv's frame) and what it scores; ``truth``: it has the
    ground-truth columns of a simulated cohort."""
    other = evaluate_lib.other_target(target)
    return [
        "## Table I: leave-one-child-out correlation with the smoothed actions", "",
        _md_table(table1_markdown(t1, target, other)), "",
        (f"Target: {TARGETS[target]}, smoothed by a Gaussian of sigma {sigma:.2f} s "
         f"(`imitation.evaluate.smooth_width` = {c.evaluate.smooth_width}, width "
         f"{c.evaluate.smooth_width_s} s); the direct model is fitted to the same labels "
         f"(`imitation.evaluate.target` = {target}). The `({other})` columns score the same "
         f"probabilities against {TARGETS[other]} (`imitation.evaluate.target`). n/a: the model "
         "never varies its prediction, or the action is never coded (the average skips these). "
         f"Direct model ridge {c.direct.ridge} (sum of cross-entropy + ridge/2 |W|^2), "
         f"`{c.direct.kernel}` kernels; sweep in "
         "[ridge_sweep.csv](ridge_sweep.csv) (not used to pick the ridge). "
         + ("The ground-truth columns correlate the simulator's own teaching policy with the "
            "same smoothed actions: what knowing the teacher's rules scores (not a bound: the "
            "smoothing can favour a blurrier prediction than the rules' second-exact one). "
            if truth else "")
         + "The paper's columns are its Table I (8 children, one teacher)."),
        ""]


def table2_lines(t2: pd.DataFrame, target: str, selection_scores) -> list[str]:
    """Table II (``t2``: table2.csv's frame) and each action's first-round LOCO correlation
    (``selection_scores``: the evaluation's, action x round x group)."""
    other = evaluate_lib.other_target(target)
    sel = selection_scores
    md_t2 = t2.copy()
    md_t2["action"] = list(data_lib.ACTION_LABELS)
    return [
        "## Table II: sequential feature-group selection (action vs rest)", "",
        _md_table(md_t2), "",
        f"`first`, `second`: selected against {target} actions; `*_{other}`: against "
        f"{other} actions; `paper_*`: the paper's Table II. First-round LOCO correlation of the "
        "chosen group: " + ", ".join(
            f"{a} {_fmt(np.max(sel[i, 0], initial=-np.inf, where=~np.isnan(sel[i, 0])))}"
            for i, a in enumerate(data_lib.ACTIONS)) + ".",
        ""]


def rhythm_lines(rhythm: dict, c) -> list[str]:
    """The rhythm table (``rhythm``: rhythm.json's dict) and how to read it."""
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


def relationship_lines(relationships: dict) -> list[str]:
    """Fig. 5 (``relationships``: the evaluation's, per action) and Fig. 4."""
    return [
        "## Learned relationships (Fig. 5) and the kernels (Fig. 4)", "",
        "Each action is drawn against its most salient channel, the first feature group "
        "Table II selects for it: "
        + "; ".join(f"{a}: {r['channel']}" for a, r in relationships.items()) + ".", "",
        "![fig5](figures/fig5_relationships.png)", "",
        "![fig4](figures/fig4_kernels.png)", ""]


def indirect_lines(diag: dict, c, ev) -> list[str]:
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


def sweep_lines(c, num_cohorts: int, summary: dict) -> list[str]:
    """Table I over ``num_cohorts`` simulated cohorts (``summary``: sweep.json's dict) and the
    most frequent Table II group per action."""
    def cell(m, i=None):
        t = summary[f"table1_{m}"]
        mean, std = (t["average_mean"], t["average_std"]) if i is None else (t["mean"][i],
                                                                            t["std"][i])
        return "n/a" if mean is None else f"{mean:.3f} ± {std:.3f}"

    names = (("direct", "direct"), ("indirect", "indirect"), ("truth", "ground-truth policy"))
    table = pd.DataFrame([{"action": label, **{title: cell(m, i) for m, title in names}}
                          for i, label in enumerate(data_lib.ACTION_LABELS)]
                         + [{"action": "Average", **{title: cell(m) for m, title in names}}])
    modes = ", ".join(f"{a}: {group_label(g)} ({share:.0%})" for a, g, share in zip(
        data_lib.ACTIONS, summary["table2_first_mode"], summary["table2_first_mode_share"]))
    return [f"## Sweep over {num_cohorts} simulated cohorts (Table I, mean ± std across cohorts)",
            "",
            _md_table(table), "",
            f"Each cohort: a fresh simulated cohort ({c.cohort.num_children} children, the "
            f"fixed-frequency robot, the teacher `imitation.teacher`), direct and indirect LOCO "
            f"as above. Table II, the most frequent first group per action (share of cohorts): "
            f"{modes}. Per cohort: [sweep.csv](sweep.csv); summary: [sweep.json](sweep.json).",
            ""]


def loop_lines(loop_df: pd.DataFrame, data: str | None) -> list[str]:
    """Closing the loop (``loop_df``: loop.csv's frame) and, per model, whether the teacher's
    intervention rate falls; ``data``: the coded sessions the rest of the section analyses."""
    lines = [
        "## Closing the loop (simulated teacher intervenes where the robot departs)", "",
        *([f"With `--data` there is no model of the teacher to deploy against, so this section "
           f"runs on a **simulated** cohort (`imitation.cohort`, teacher `imitation.teacher`), "
           f"not on `{data}`.", ""] if data else []),
        _md_table(loop_df[LOOP_COLUMNS], ".3f"), "",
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
    return lines
