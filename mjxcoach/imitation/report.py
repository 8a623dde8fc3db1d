"""The imitation stage's report section (``python train.py imitation``), one function per part:
where the sessions come from, the simulated teacher, Table I, Table II, the rhythm, Fig. 4 / 5, the
indirect model, the sweep over cohorts and closing the loop.

Each function takes results the stage has already computed (config values, the tables' frames,
the evaluation result, the loop's rows) and returns markdown: a list of lines (the stage joins
them with newlines) or, for a table, a frame. Nothing here computes a result or writes a file.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from mjxcoach.imitation import data as data_lib
from mjxcoach.imitation import evaluate as evaluate_lib
from mjxcoach.imitation import features as features_lib
from mjxcoach.imitation import planning_cv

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
    names = {"direct": "direct", "indirect": "indirect (deployable)",
             "plain_mdp": "indirect (paper's plain MDP)", "truth": "ground-truth policy",
             f"direct_{other}": f"direct ({other})", f"indirect_{other}": f"indirect ({other})",
             f"plain_mdp_{other}": f"plain MDP ({other})",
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
         + "Indirect (deployable): each child's probabilities come from the policy whose "
         "planning settings were chosen without that child (nested cross-validation, below); "
         "the plain MDP is the paper's (no transition prior, no action cost) on the same HMMs. "
         "The paper's columns are its Table I (8 children, one teacher)."),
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


RHYTHM_NAMES = {"direct": "direct", "indirect": "indirect (deployable)",
                "plain_mdp": "plain MDP", "baseline": "fixed-frequency robot"}
RHYTHM_MEASURES = {"spectrum_demeaned": "the spectrum without each window's mean",
                   "spectrum": "the paper's spectrum (0-frequency term kept)",
                   "timing": "the timing after the child's events"}


def rhythm_verdict_lines(verdict: dict) -> list[str]:
    """In words, which models beat the coin flip on which rhythm measure (``verdict``: the
    rhythm's ``verdict`` dict)."""
    out = []
    for key, measure in RHYTHM_MEASURES.items():
        won = [RHYTHM_NAMES.get(n, n) for n, v in verdict.items() if v[key]]
        out.append(f"On {measure}: " + (", ".join(won) if won else "no model")
                   + (" beat" if len(won) > 1 else " beats") + " the coin flip.")
    timing_only = [RHYTHM_NAMES.get(n, n) for n, v in verdict.items() if v["timing"]]
    out.append("A rhythm claim (the learned policy acts with the teacher's rhythm) holds on a "
               "measure only for a model that beats the coin flip on it: the coin flip has her "
               "action rate and no rhythm at all. "
               + ("Where the coin flip scores at or above a model on a spectrum, that spectrum "
                  "cannot support the claim for it. " if any(
                      not v["spectrum"] for v in verdict.values()) else "")
               + (f"Timing after the child's events: {', '.join(timing_only)} "
                  + ("act" if len(timing_only) > 1 else "acts")
                  + " at her moments better than chance." if timing_only else
                  "No model acts at her moments after the child's events better than chance."))
    return out


def rhythm_lines(rhythm: dict, c) -> list[str]:
    """The rhythm table (``rhythm``: rhythm.json's dict), the timing comparison and the
    verdict."""
    cell = lambda k: _fmt(rhythm.get(k), 4)
    skill = rhythm["timing"]["skill"]
    tcell = lambda k: _fmt(skill.get(k), 4)
    table = pd.DataFrame([
        {"measure": "spectrum without each window's mean", "direct": cell("direct_demeaned"),
         "indirect (deployable)": cell("indirect_demeaned"),
         "plain MDP": cell("plain_mdp_demeaned"), "fixed-frequency baseline":
             cell("baseline_demeaned"), "coin flip": cell("coin_flip_demeaned"),
         "paper (direct / indirect / baseline)": "not reported"},
        {"measure": "spectrum as in the paper (0-frequency term kept)", "direct": cell("direct"),
         "indirect (deployable)": cell("indirect"), "plain MDP": cell("plain_mdp"),
         "fixed-frequency baseline": cell("baseline"), "coin flip": cell("coin_flip"),
         "paper (direct / indirect / baseline)": " / ".join(
             f"{v:.4f}" for v in evaluate_lib.PAPER_RHYTHM.values())},
        {"measure": "timing after child events (skill vs coin flip)", "direct": tcell("direct"),
         "indirect (deployable)": tcell("indirect"), "plain MDP": tcell("plain_mdp"),
         "fixed-frequency baseline": tcell("baseline"), "coin flip": tcell("coin_flip"),
         "paper (direct / indirect / baseline)": "not reported"}])
    lags = rhythm["timing"]["lags"]
    return [
        "## Rhythm (cosine of action/no-action power spectra, 2-minute windows; timing)", "",
        _md_table(table), "",
        "Demonstrations: the target's action / no-action series (action rate "
        f"{_fmt(rhythm.get('action_rate'), 3)}). The coin flip acts in each second "
        "independently at that rate (its expected spectrum, in closed form): a model with no "
        "rhythm. The first row leads the spectra: with the 0-frequency term kept, a spectrum is "
        "mostly its mean, so any two sparse series look alike (the coin flip's score there). "
        f"{rhythm['num_windows']} windows. "
        + ("" if rhythm["num_windows"] else
           f"No session lasts `imitation.evaluate.rhythm_window_s` = "
           f"{c.evaluate.rhythm_window_s} s, so the spectra are not computed (n/a). ")
        + "A spectrum has no phase: it cannot tell an action at the right moment from one at "
        "a random moment with the same spacing. The timing row can: per child channel, the "
        f"target's action rate {lags[0]}-{lags[-1]} s after the channel comes on, against each "
        "model's held-out P(action) there; skill = 1 - (squared error of the model's profile) / "
        "(that of the coin flip's flat profile), weighted by the number of events; > 0 beats "
        "the coin flip (0 by definition). [rhythm.json](rhythm.json)", "",
        *rhythm_verdict_lines(rhythm["verdict"]), "",
        "![spectra](figures/spectra.png)", "",
        "![timing](figures/timing.png)", ""]


def relationship_lines(relationships: dict) -> list[str]:
    """Fig. 5 (``relationships``: the evaluation's, per action) and Fig. 4."""
    return [
        "## Learned relationships (Fig. 5) and the kernels (Fig. 4)", "",
        "Each action is drawn against its most salient channel, the first feature group "
        "Table II selects for it: "
        + "; ".join(f"{a}: {r['channel']}" for a, r in relationships.items()) + ".", "",
        "![fig5](figures/fig5_relationships.png)", "",
        "![fig4](figures/fig4_kernels.png)", ""]


def _setting(prior, cost, gamma, temperature=0.0) -> str:
    """A planning setting (:data:`planning_cv.SETTING` order) in words."""
    return (f"prior {prior:g}, cost {cost:g}, discount {gamma:g}, "
            + (f"temperature {temperature:g}" if temperature > 0 else "deterministic"))


def _spread(x) -> str:
    """min to max of the defined values of a column (n/a if none)."""
    x = np.asarray([] if x is None else x, np.float64)
    x = x[np.isfinite(x)]
    return f"{x.min():.3f} to {x.max():.3f}" if x.size else "n/a"


def _ratio(share: float, rate: float) -> str:
    return f"{share / rate:.2f}" if rate else "n/a"


def off_rate_words(share: float, rate: float, score: float, near: tuple, near_share: float,
                   near_score: float, acting_states: int | None = None) -> str:
    """Why the deployable policy acts outside 0.5-2x of the teacher's ``rate``, from the
    cross-validation's numbers: its acting ``share`` and LOCO ``score`` against those of the
    setting ``near`` that acts nearest her rate on the same HMM (``planning_cv.nearest_rate``);
    ``acting_states``: the states in which its deterministic policy acts (0: its best action is
    "none" everywhere, said so)."""
    less = share < rate
    idle = (" Its best action is \"none\" in every hidden state (no action's planned value beats "
            "doing nothing there: eq. 2 rewards the states in which she is idle, not the actions "
            "she takes), so it acts only by its temperature, which spreads its actions by their "
            "planned values, not by what she does in each state." if acting_states == 0 else "")
    ratio = near_share / rate if rate else float("nan")
    return (
        "the setting whose policy acts nearest it on this HMM "
        f"({_setting(*near)}, acting in {near_share:.1%} of the seconds"
        + ("" if 0.5 <= ratio <= 2.0 else "; no setting acts within 0.5-2x") + ") scores "
        f"{near_score:.4f} nats per second in the leave-one-child-out, {score - near_score:.4f} "
        "below the chosen one. The score counts which action the policy puts its probability on "
        "in each second, not only how often it acts: "
        + ("acting as often as she does, the policy's actions fall in seconds where she takes "
           "another action or none, which costs more held-out likelihood than the seconds it "
           "leaves to her frequencies." if less else
           "acting less often, the policy gives up seconds in which its action is hers, which "
           "costs more held-out likelihood than its actions in seconds she leaves idle.") + idle)


def indirect_lines(diag: dict, c, ev) -> list[str]:
    """The deployable indirect model per hidden state, how its planning settings were chosen
    (nested cross-validation), the paper's plain MDP beside it, the spread over the held-out
    folds and the policy's sensitivity to the planning choices."""
    ind = c.indirect
    cv = ev.indirect_cv
    names = data_lib.OBSERVATIONS
    em = np.asarray(diag["emission"])
    states = pd.DataFrame([{
        "state": k, "share of seconds": diag["occupancy"][k],
        "emits": (", ".join(f"{names[j]} {em[k, j]:.2f}" for j in np.argsort(-em[k])[:2])
                  if em.ndim == 2 and em.shape[1] == len(names) else "categorical"),
        "reward R(s)": diag["reward"][k], "best action": data_lib.ACTIONS[diag["policy"][k]],
        "P(act) as deployed": diag["state_acting"][k],
        "plain MDP": data_lib.ACTIONS[diag["plain_policy"][k]],
        "seconds of each action (repeat/ask/hint/feedback/none)": " / ".join(
            f"{x:.0f}" for x in diag["action_seconds"][k])} for k in range(len(diag["policy"]))])
    st = diag["setting"]
    prior, cost, gamma, temp = (st[f] for f in planning_cv.SETTING)
    grid = pd.DataFrame(diag["grid"])
    mine = grid[(grid.reward == ind.reward) & (grid.pairing == ind.pairing)
                & (grid.action_cost == cost)]
    cells = mine.assign(cell=[f"{a:.2f} ({''.join(x[0] for x in p)})"
                              for a, p in zip(mine.acting_share, mine.policy)])
    pivot = cells.pivot(index="prior", columns="gamma", values="cell").reset_index()
    pivot["prior"] = [f"{x:g}" for x in pivot.prior]
    pivot.columns = ["transition prior"] + [f"gamma {g:g}" for g in pivot.columns[1:]]
    at = grid[(grid.prior == prior) & (grid.gamma == gamma)]
    readings = ", ".join(f"{r.reward}/{r.pairing}/cost {r.action_cost:g}: {r.acting_share:.2f} "
                         f"({''.join(x[0] for x in r.policy)})" for r in at.itertuples())
    share, demo, plain = diag["acting_share"], diag["demonstrations_rate"], \
        diag["plain_acting_share"]
    folds = pd.DataFrame(cv.folds)
    rates = folds.teacher_rate.to_numpy()
    ratios = folds.acting_share.to_numpy() / np.where(rates > 0, rates, np.nan)
    plain_ratios = folds.plain_acting_share.to_numpy() / np.where(rates > 0, rates, np.nan)
    verdicts = [planning_cv.policy_verdict(p) for p in cv.fold_policy_probs]
    plain_verdicts = [planning_cv.policy_verdict(p) for p in cv.fold_plain_policies]
    fold_table = pd.DataFrame([{
        "child": f["child"], "setting chosen without it": _setting(*f["setting"]),
        "eps": f["eps"], "log-lik/s": f["loglik"], "plain MDP": f["plain_loglik"],
        "marginal": f["marginal_loglik"], "acts": f["acting_share"],
        "plain acts": f["plain_acting_share"], "teacher": f["teacher_rate"],
        "Table I avg": f.get("table1_average", float("nan")),
        "plain Table I avg": f.get("plain_table1_average", float("nan")),
        "policy": verdicts[i]} for i, f in enumerate(cv.folds)])
    n_settings = len(cv.settings) - 1
    how = (f"chosen by nested leave-one-child-out cross-validation among {n_settings} settings "
           f"(`imitation.indirect.cv_priors` x `cv_costs` x `cv_gammas` x `cv_temperatures`)"
           if ind.planning == "cv" else "as configured (`imitation.indirect.planning` = fixed)")
    beats = cv.loco_score[cv.chosen] > cv.loco_marginal + planning_cv.TIE
    within = lambda r: (np.asarray(r) >= 0.5) & (np.asarray(r) <= 2.0)
    near = planning_cv.nearest_rate(cv, demo)
    off = "" if demo and within(share / demo) else " Why not at her rate: " + off_rate_words(
        share, demo, float(cv.loco_score[cv.chosen]), cv.settings[near],
        float(cv.full_acting[near]), float(cv.loco_score[near]),
        int(np.sum(np.asarray(cv.policy) != data_lib.NONE)))
    return [
        "## The indirect model (deployable: fitted on every session)", "",
        _md_table(states, ".3f"), "",
        f"Reward `{ind.reward}` (`imitation.indirect.reward`: `no_intervention` is eq. 2 as "
        "the paper's text reads it three times, \"low rewards to states in which the teacher "
        "was likely to act\"; `as_printed` is the printed formula's sign, which rewards making "
        f"her step in), pairing `{ind.pairing}`. Planning settings: "
        f"{_setting(prior, cost, gamma, temp)}, {how}, on the log-likelihood of the teacher's "
        "own held-out actions under (1 - eps) x (the deployed policy's action probabilities "
        "under the robot's belief, sum_s b(s) softmax(Q(s, .) / temperature); at temperature 0 "
        "the deterministic policy's action) + eps x (her training action frequencies), eps "
        "fitted on the training children (`mjxcoach.imitation.planning_cv`). Its LOCO score: "
        f"{cv.loco_score[cv.chosen]:.4f} nats per second against {cv.loco_marginal:.4f} for "
        f"her action frequencies alone and {cv.loco_score[-1]:.4f} for the plain MDP"
        + (" (no setting predicts her actions better than her frequencies: the choice rests "
           "on the tie rule, the most cautious setting)" if not beats else "") + ".", "",
        "Played as deployed (its action drawn each second from the Boltzmann policy under its "
        "filtered belief), the policy acts in an expected **"
        f"{share:.1%}** of the seconds (the mean over real seconds of sum_s b(s) "
        "(1 - P(none | s)); the eps mixing is the score's only); the demonstrations' action "
        f"rate is {demo:.1%} ({ev.target} actions; merged "
        f"{diag['merged_rate']:.1%}), a ratio of {_ratio(share, demo)}"
        + ("" if demo and within(share / demo) else " (outside 0.5-2x)")
        + f"; {diag['verdict']}. The paper's plain MDP (prior 0, cost 0, discount {ind.gamma}) "
        f"on the same HMM acts in **{plain:.1%}** (ratio {_ratio(plain, demo)}); "
        f"{diag['plain_verdict']}.{off}", "",
        "Held-out folds (each child's policy planned with the setting chosen without it, "
        "scored on it; [indirect_folds.csv](indirect_folds.csv), every setting's LOCO score in "
        "[indirect_cv.csv](indirect_cv.csv)):", "",
        _md_table(fold_table, ".3f"), "",
        f"Over the {len(folds)} folds the procedure's policy acts in "
        f"{folds.acting_share.min():.1%} to {folds.acting_share.max():.1%} of the held-out "
        f"child's seconds (ratio to the teacher's rate {np.nanmin(ratios):.2f} to "
        f"{np.nanmax(ratios):.2f}; within 0.5-2x in {int(np.sum(within(ratios)))} folds); "
        f"{sum(v.startswith('degenerate') for v in verdicts)} fold policies are degenerate. "
        f"The plain MDP: {folds.plain_acting_share.min():.1%} to "
        f"{folds.plain_acting_share.max():.1%} (ratio {np.nanmin(plain_ratios):.2f} to "
        f"{np.nanmax(plain_ratios):.2f}), {sum(v.startswith('degenerate') for v in plain_verdicts)}"
        " degenerate. Table I average on the held-out child: "
        f"{_spread(folds.get('table1_average'))} (plain MDP "
        f"{_spread(folds.get('plain_table1_average'))}). Degenerate: the policy never acts, "
        "acts in every state (every second), acts in one state only, or acts at one rate in "
        "every state (a Boltzmann policy whose acting probability does not depend on the "
        "state: a coin flip). The acting shares are expected shares under the deployed "
        "policy.", "",
        "Why the policy acts as it does: the same HMM re-planned under each transition prior "
        f"and discount at action cost {cost:g}, played at temperature {temp:g} (expected share "
        "of seconds acting, and the best action per state by initial: r(epeat) a(sk) h(int) "
        "f(eedback) n(one)); the "
        "whole grid, both readings, pairings and costs, is "
        "[indirect_grid.csv](indirect_grid.csv):", "",
        _md_table(pivot), "",
        f"At prior {prior:g} and discount {gamma:g}, by reading/pairing/cost: "
        f"{readings}. With prior 0 the planner trusts transition rows the data barely (or "
        "never) shows; with cost 0 it acts wherever an action's row looks better by any "
        "amount. [indirect.json](indirect.json)", ""]


def fresh_lines(fresh: pd.DataFrame, c) -> list[str]:
    """The fresh simulated cohorts (``fresh``: fresh_cohorts.csv's frame): per cohort the
    acting shares and Table I averages, and in words how often the policies act at the
    teacher's rate or are degenerate."""
    rate = fresh.target_rate.to_numpy()
    table = pd.DataFrame([{
        "cohort": int(r.cohort), "teacher": r.target_rate, "deployable acts": r.indirect_acting,
        "plain MDP acts": r.plain_acting,
        "setting": _setting(r.transition_prior, r.action_cost, r.gamma, r.temperature),
        "deployable": r.indirect_verdict, "plain MDP": r.plain_verdict,
        "folds act": f"{r.fold_acting_min:.2f}-{r.fold_acting_max:.2f}",
        "Table I direct": r.table1_direct_average, "indirect": r.table1_indirect_average,
        "plain MDP ": r.table1_plain_mdp_average, "ground truth": r.table1_truth_average}
        for r in fresh.itertuples()])
    ms = lambda x: f"{np.nanmean(x):.3f} ± {np.nanstd(x):.3f}"
    within = lambda col: int(np.sum((fresh[col] >= 0.5 * rate) & (fresh[col] <= 2 * rate)))
    degenerate = lambda col: int(fresh[col].str.startswith("degenerate").sum())
    n = len(fresh)
    return [
        f"## {n} fresh simulated cohorts (`imitation.evaluate.fresh_cohorts`)", "",
        _md_table(table, ".3f"), "",
        f"Each a new cohort of the same simulator ({c.cohort.num_children} children), evaluated "
        "as above (direct LOCO, the indirect nested cross-validation). Mean ± std over "
        f"cohorts: Table I average direct {ms(fresh.table1_direct_average)}, indirect "
        f"(deployable) {ms(fresh.table1_indirect_average)}, plain MDP "
        f"{ms(fresh.table1_plain_mdp_average)}, ground truth {ms(fresh.table1_truth_average)}; "
        f"acting share deployable {ms(fresh.indirect_acting)}, plain MDP "
        f"{ms(fresh.plain_acting)}, teacher {ms(rate)}. The deployable policy acts within "
        f"0.5-2x of the teacher's rate in {within('indirect_acting')} of {n} cohorts and is "
        f"degenerate in {degenerate('indirect_verdict')}; the plain MDP: "
        f"{within('plain_acting')} and {degenerate('plain_verdict')}. "
        "[fresh_cohorts.csv](fresh_cohorts.csv)", "",
        *[f"Cohort {int(r.cohort)}, its deployable policy at "
          f"{r.indirect_acting / r.target_rate:.2f}x the teacher's rate; why: " + off_rate_words(
              r.indirect_acting, r.target_rate, r.loco_loglik,
              tuple(getattr(r, f"nearest_{f}") for f in planning_cv.SETTING),
              r.nearest_acting, r.nearest_loglik, r.indirect_acting_states) + "\n"
          for r in fresh.itertuples()
          if not 0.5 * r.target_rate <= r.indirect_acting <= 2 * r.target_rate]]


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
            f"fixed-frequency robot, the teacher `imitation.teacher`), direct LOCO as above, "
            f"indirect LOCO planned with the configured settings (`imitation.indirect."
            f"transition_prior`, `action_cost`, `gamma`; not the cross-validated choice, which "
            f"the fresh cohorts above repeat). Table II, the most frequent first group per "
            f"action (share of cohorts): {modes}. Per cohort: [sweep.csv](sweep.csv); "
            "summary: [sweep.json](sweep.json).",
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
