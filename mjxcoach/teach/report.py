"""The study stage's report section (``python train.py study``): markdown tables of the analysis
frames and the prose around them, composed from the tables the stage computed and wrote."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mjxcoach.teach import power


def markdown_table(frame: pd.DataFrame, floatfmt: str = "{:.3g}") -> str:
    """A markdown table; NaN is "n/a", and a ``note`` column (statistics that are undefined,
    e.g. with no variance within the groups) is shown only where some row has one."""
    if "note" in frame.columns and not frame["note"].fillna("").astype(str).str.len().any():
        frame = frame.drop(columns="note")
    cols = list(frame.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for rec in frame.itertuples(index=False):
        cells = [("n/a" if np.isnan(v) else floatfmt.format(v)) if isinstance(v, float)
                 else str(v) for v in rec]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def data_source(path, participants: int) -> str:
    """Where the rounds of a ``--data`` study come from."""
    return f"real study data `{path}` ({participants} participants)"


def library_origin(origin) -> str:
    """Where a study's skill library came from, in words (``origin``: an
    :class:`mjxcoach.artifacts.Origin`)."""
    if origin.kind != "synthetic":
        return f"`{origin.shown}`"
    if origin.passed_over is None:
        why = "no skills.json found"
    else:
        candidate, field, ours, theirs = origin.passed_over
        why = f"the shipped `{candidate}` was discovered with {field}={theirs!r}, this run has " \
              f"{field}={ours!r}"
    return f"the synthetic library ({why}; `mjxcoach.skills.library`)"


def simulated_source(where: str, num_skills: int, teach) -> str:
    """How a simulated study was simulated (``where``: the skill library's origin)."""
    return (f"simulated with {where}, {num_skills} skills, the "
            f"{teach.learner.model} learner, {teach.rounds.model} round model; power "
            f"from {teach.power.replications} replications")


def study_lines(source: str, summary, anova, tukey, table_one, figures: dict,
                root) -> list[str]:
    """The study's own results: group summary, ANOVA, Tukey HSD, Table I's test and the figure
    links (``figures``: name -> path; links are relative to the run directory ``root``)."""
    lines = [f"Source: {source}.", "",
             "Success-rate improvement (evaluation - trial) and skills mastered per group:", "",
             markdown_table(summary[["group", "n", "trial_rate_mean", "evaluation_rate_mean",
                                     "improvement_mean", "improvement_sd", "mastered_mean",
                                     "mastered_sd"]]),
             "", "2x2 ANOVA on the improvement ([anova.csv](anova.csv)):", "",
             markdown_table(anova), "",
             "Tukey HSD, factor levels, error term of the 2x2 model ([tukey.csv](tukey.csv)):",
             "", markdown_table(tukey[tukey["comparison"] != "groups"]), "",
             "Table I, skills mastered, Partition vs Play-to-Coach (Student's t test; "
             "[mastered_test.csv](mastered_test.csv)):", "", markdown_table(table_one),
             "", f"![improvement]({figures['improvement'].relative_to(root)})",
             f"![learning curves]({figures['learning_curves'].relative_to(root)})"]
    if "skill_selection" in figures:
        lines.append(f"![skill selection]({figures['skill_selection'].relative_to(root)})")
    return lines


def difficulty_lines(hard: dict, teach) -> list[str]:
    """How hard the task is and whether the study sits at its ceiling (``difficulty.json``)."""
    from mjxcoach.teach import difficulty  # noqa: PLC0415

    frozen = ", ".join(f"{t} {v:.0%}" for t, v in hard["no_learning"].items())
    groups = hard["ceiling"]["groups"]
    mastery = "; ".join(f"{g} {r['mastered']:.1f} of {r['arms']}" for g, r in groups.items()
                        if r["arms"])
    lines = ["", "Task difficulty ([difficulty.json](difficulty.json); analytic round model): a "
             f"random strike (angle uniform within "
             f"+-{np.degrees(difficulty.RANDOM_SPREAD):.0f} deg of +x, speed "
             f"{difficulty.RANDOM_SPEED[0]}-{difficulty.RANDOM_SPEED[1]} m/s) scores on "
             f"{hard['random_strike']:.0%} of random serves; the default learners with their "
             f"learning switched off score {frozen} of their rounds. Skills mastered in the "
             f"study written (mean per participant): {mastery}."]
    if hard["ceiling"]["saturated"]:
        lines += ["", "**Mastery saturates** in " + ", ".join(hard["ceiling"]["saturated"])
                  + f" (>= {difficulty.SATURATED:.0%} of the arms): Table I then counts the "
                  "skills there are, not what was learnt."]
    for g in hard["ceiling"]["ended_early"]:
        r = groups[g]
        lines += ["", f"**Algorithm 1 ended training early** in {g}: "
                  f"{r['training_played']:.0f} of its {r['training_rounds']} training rounds "
                  "played on average (every skill excluded), so the bandit factor is "
                  "confounded with fewer training rounds."]
    return lines


def simulated_lines(sim, teach, figures: dict, root) -> list[str]:
    """What a simulated study adds (``sim``: the stage's ``Simulated`` tables): expected values,
    paper vs simulated, power per learner theory, participants for 80 % power, sensitivity."""
    replications, n = teach.power.replications, teach.protocol.participants_per_group
    lines = difficulty_lines(sim.difficulty, teach)
    lines += ["", f"Expected values over all {replications} simulated studies "
             f"({sim.per_group} per group; [expected.csv](expected.csv)):", "",
             markdown_table(sim.expected)]
    lines += ["", f"Paper vs simulated: the paper's findings as predictions the simulation "
              f"was not fitted to; expected values over {replications} "
              f"simulated studies of {n} per group with the 95 % interval of that "
              "expectation, and the 95 % range of one study "
              "([paper_vs_simulated.csv](paper_vs_simulated.csv); `difference` for the "
              "paper is the sign it reports, NaN where it reports none):", "",
              markdown_table(sim.versus)]
    main = sim.power[sim.power["zpdes"] == sim.power["zpdes"].iloc[0]]
    main = main.assign(power=[f"{p:.2f} [{lo:.2f}, {hi:.2f}]" for p, lo, hi in zip(
        main["power"], main["power_lo"], main["power_hi"])])
    main = main.assign(learner=pd.Categorical(main["learner"], main["learner"].unique()))
    wide = main.pivot(index=["learner", "per_group"], columns="measure", values="power")
    sizes = sim.sizes
    lines += ["", f"Power per learner theory (fraction of {replications} "
              f"simulated studies with p < {teach.power.alpha}, Wilson 95 % interval; "
              "`mastered` is Table I's t test; every ZPDES setting in "
              "[power.csv](power.csv)):", "",
              markdown_table(wide[list(power.MEASURES)].reset_index()), "",
              f"![power]({figures['power'].relative_to(root)})", "",
              "Participants per group for 80 % power: read off the simulated sizes "
              "(`n_simulated`, NaN where none reaches it) and from the noncentral F / t "
              "with the expected difference and sd (`n_noncentral`, normal errors "
              "assumed; [power_n80.csv](power_n80.csv)):", "",
              markdown_table(sizes.drop(columns="zpdes") if sizes["zpdes"].nunique() == 1
                             else sizes)]
    table = sim.sensitivity[["conclusion", "learner", "zpdes", "difference", "difference_lo",
                             "difference_hi", "reproduced", "verdict"]]
    if table["zpdes"].nunique() == 1:
        table = table.drop(columns="zpdes")
    lines += ["", f"Sensitivity: which of the paper's conclusions hold under which learner "
              f"theory (expected signed difference with its 95 % interval over "
              f"{replications} studies of {n} per group; `reproduced` = how "
              "often one such study gives the paper's result; "
              "[sensitivity.csv](sensitivity.csv)). A simulated result is evidence only "
              "for its learner model:", "", markdown_table(table)]
    return lines


def questionnaire_lines(path, q_anova, q_tukey) -> list[str]:
    """The questionnaires' 2x2 ANOVA and Tukey HSD (``path``: the --questionnaires file)."""
    return ["", f"Questionnaires `{path}` (NASA-TLX raw, SUS, MDMT "
            "capability), 2x2 ANOVA ([questionnaire_anova.csv](questionnaire_anova.csv)):",
            "", markdown_table(q_anova), "",
            "Tukey HSD, factor levels, with Cohen's d "
            "([questionnaire_tukey.csv](questionnaire_tukey.csv)):", "",
            markdown_table(q_tukey[q_tukey["comparison"] != "groups"])]


def _identified(recovery: pd.DataFrame, theory: str, data: str) -> str:
    rows = recovery[(recovery["theory"] == theory) & (recovery["data"] == data)]
    names = [f"{r.parameter} (r = {r.r:.2f})" for r in rows.itertuples() if r.identifiable]
    return ", ".join(names) if names else "none"


def fit_lines(recovery: pd.DataFrame, model_recovery: pd.DataFrame, pilot, power_table,
              teach) -> list[str]:
    """The --fit section: recovery of the protocol, and with a pilot its fits, held-out model
    comparison, predictive check and the power of a study with the fitted populations, as a
    paragraph a researcher can paste into a preregistration."""
    from mjxcoach.teach.fit import IDENTIFIABLE  # noqa: PLC0415

    lines = ["", "## Learner models fitted to data", ""]
    if recovery is None:
        lines += ["Parameter and model recovery: skipped (`teach.fit.recovery_per_group=0`); "
                  "without it nothing says which fitted parameters the data identify."]
        return lines + _pilot_lines(pilot, power_table, teach, None)
    n = int(recovery["n"].max()) if len(recovery) else 0
    lines += [f"Parameter recovery ([recovery.csv](recovery.csv)): {n} simulated participants "
              "per theory on this protocol, each fitted by MAP (`teach.fit`); a parameter is "
              f"identifiable where the correlation of true and fitted values is >= {IDENTIFIABLE}."]
    for data in dict.fromkeys(recovery["data"]):
        for theory in dict.fromkeys(recovery["theory"]):
            lines.append(f"- {theory}, {data}: identifiable {_identified(recovery, theory, data)}")
    lines += ["", "Model recovery ([model_recovery.csv](model_recovery.csv); the theory with the "
              "highest held-out log-likelihood per simulated participant):", ""]
    right = model_recovery[model_recovery["true_theory"] == model_recovery["chosen_theory"]]
    lines += [markdown_table(right[["true_theory", "data", "share", "n"]]
                             .rename(columns={"share": "chosen correctly"})), "",
              "![recovery](figures/recovery.png)"]
    return lines + _pilot_lines(pilot, power_table, teach, recovery)


def _pilot_lines(pilot, power_table, teach, recovery) -> list[str]:
    """The pilot's part of :func:`fit_lines` (none without a pilot)."""
    if pilot is None:
        return []
    lines = []
    comparison = pilot.comparison
    best = comparison.loc[comparison["held_out_log_lik"].idxmax()]
    others = comparison[comparison["theory"] != pilot.chosen]
    gap = float(best["held_out_log_lik"] - others["held_out_log_lik"].max()) if len(others) else 0
    lines += ["", "### The pilot", ""]
    lines += [f"{'; '.join(pilot.warnings)}." if pilot.warnings else "",
              markdown_table(comparison), "",
              "Fitted populations: [fitted.json](fitted.json); predictive check: "
              "[predictive.csv](predictive.csv).", "",
              "![predictive check](figures/predictive.png)", ""]
    per_group = tuple(teach.power.per_group)
    identified = (_identified(recovery, pilot.chosen, pilot.data) if recovery is not None
                  else "not checked (no recovery run)")
    p = power_table[(power_table["measure"] == "decomposition")
                    & (power_table["learner"] == pilot.chosen)]
    powers = "; ".join(f"{int(r.per_group)} per group: {r.power:.0%} [{r.power_lo:.0%}, "
                       f"{r.power_hi:.0%}]" for r in p.itertuples())
    lines += [
        "Preregistration text:", "",
        f"> Learner models were fitted to a pilot of {len(pilot.ids)} participants "
        f"({pilot.data} recorded per round) by maximum a posteriori estimation under the "
        f"priors of the `{'`, `'.join(pilot.populations)}` theories, holding out every "
        f"{teach.fit.held_out_every}th round. The `{pilot.chosen}` theory predicted the "
        f"held-out rounds best (summed log-likelihood {best['held_out_log_lik']:.1f}, "
        f"{gap:.1f} above the next; best for {int(best['best_for_participants'])} of "
        f"{len(pilot.ids)} participants). On this protocol its identifiable parameters are "
        f"{identified}. Simulating the four-group study "
        f"({teach.power.replications} replications, alpha = {teach.power.alpha}) from its "
        f"fitted population, the skill-decomposition effect on the improvement has power "
        f"{powers} (group sizes {per_group}; [power.csv](power.csv)). This is evidence for "
        "the design only as far as the fitted theory describes people.",
    ]
    return lines
