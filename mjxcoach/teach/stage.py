"""`python train.py study`: simulate (or, with --data, analyse) a teaching study.

Simulated: the skill library comes from ``mjxcoach.artifacts.find_library`` (the skills stage
of this run, else the shipped library where it fits this run's table, else the synthetic
library; the report says which).
Batched, compiled calls of ``teach.power.chunk`` replications each (0: one call for all) simulate
``teach.power.replications`` whole studies with ``max(teach.power.per_group,
participants_per_group)`` participants per group (participants are independent given their group);
the study written to ``rounds.csv`` is replication 0 restricted to the first
``teach.protocol.participants_per_group`` of each group. The replications give the power table.

Writes ``rounds.csv``, ``participants.csv``, ``summary.csv``, ``anova.csv``, ``tukey.csv``,
``mastered.csv``, ``mastered_test.csv`` (Table I's test), ``power.csv``, ``expected.csv``
(per-group means over all replications) and ``paper_vs_simulated.csv``
(``mjxcoach.teach.compare``; both simulated only), ``skills.json`` (the library used),
``questionnaires.csv`` + ``questionnaire_anova.csv`` + ``questionnaire_tukey.csv`` (with
``--questionnaires``; read and checked before the study runs), figures.
"""

from __future__ import annotations

import pathlib

import jax
import numpy as np
import pandas as pd

from mjxcoach import artifacts
from mjxcoach import sharding as sharding_lib
from mjxcoach.config import ConfigError
from mjxcoach.io.figures import plt, save_figure
from mjxcoach.sim import analytic
from mjxcoach.skills import library as library_lib
from mjxcoach.teach import compare, power, questionnaires, stats, study
from mjxcoach.teach.config import GROUPS

LABELS = {"random": "Random", "partition": "Partition", "random_skill": "Random Skill",
          "play_to_coach": "Play-to-Coach"}


def round_function(config):
    if config.teach.rounds.model == "mjx":
        from mjxcoach.teach import mjx_rounds  # noqa: PLC0415 - heavy, only when asked

        return mjx_rounds.make_round_fn(config)
    return None


def simulate_replications(config, library, per_group: int, replications: int,
                          round_fn=None, chunk: int | None = None, progress: bool = True,
                          devices: int | None = None):
    """StudyLogs with a leading (replications,) axis, simulated in compiled chunks.

    ``chunk``: replications per compiled call (default ``teach.power.chunk``; 0 = all in one
    call). It sets the memory and the progress granularity, not the results: replication r
    has the same key whatever the chunk. With several devices the replication axis of each
    chunk is sharded over a 1-D mesh (``devices``: how many, default all); the chunk is
    rounded up to a multiple of them.
    """
    chunk = int(config.teach.power.chunk if chunk is None else chunk)
    if chunk < 0:
        raise ValueError(f"chunk={chunk} is invalid: must be >= 0 (0 = all in one call)")
    protocol = study.protocol_from_config(config.teach, per_group)
    simulate = jax.jit(jax.vmap(study.make_study(config, library, protocol, round_fn)))
    keys = jax.random.split(jax.random.PRNGKey(config.seed), replications)
    parts = sharding_lib.map_chunks(simulate, keys, chunk, devices, progress,
                                    "study replications")
    logs = jax.tree.map(lambda *x: np.concatenate(x)[:replications], *parts)
    return logs, protocol


def first_per_group(logs, per_group_max: int, n: int, replication: int = 0):
    """One replication's logs restricted to the first ``n`` participants of each group."""
    keep = np.concatenate([g * per_group_max + np.arange(n) for g in range(len(GROUPS))])
    one = jax.tree.map(lambda x: np.asarray(x)[replication], logs)
    participant_fields = ("group", "serve", "arm", "skill", "instruction", "outcome", "strike",
                          "played", "mastered")
    return one._replace(**{f: getattr(one, f)[keep] for f in participant_fields})


def _figures(run, table, frame, curves_by_group, power_table):
    figs = {}
    summary = stats.group_summary(table["improvement"], table["group"])
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.bar([LABELS[g] for g in GROUPS], summary["improvement_mean"],
           yerr=summary["improvement_sem"], capsize=4, color=["#999", "#69c", "#e96", "#c33"])
    ax.axhline(0, color="k", lw=0.5)
    ax.set_ylabel("success-rate improvement\n(evaluation - trial), mean +- sem")
    ax.set_title("Improvement per group (cf. Fig. 6)")
    figs["improvement"] = save_figure(fig, run.figures / "improvement.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for g, curve in curves_by_group.items():
        smooth = pd.Series(curve).rolling(10, min_periods=1, center=True).mean()
        ax.plot(np.arange(1, len(curve) + 1), smooth, label=LABELS[g])
    bounds = frame.groupby("stage")["round"].min().reindex(["trial", "training", "evaluation"])
    for b in bounds.dropna():
        ax.axvline(b - 0.5, color="k", lw=0.5, ls=":")
    ax.set_xlabel("round")
    ax.set_ylabel("success rate (10-round mean)")
    ax.legend(fontsize=8)
    ax.set_title("Learning curves")
    figs["learning_curves"] = save_figure(fig, run.figures / "learning_curves.png")

    training = frame[(frame["stage"] == "training") & (frame["skill"] != "")]
    taught = [g for g in GROUPS if (training["group"] == g).any()]
    if taught:
        fig, axes = plt.subplots(1, len(taught), figsize=(3.2 * len(taught), 3), squeeze=False)
        for ax, g in zip(axes[0], taught):
            counts = training.loc[training["group"] == g, "skill"].value_counts().sort_index()
            ax.bar(range(len(counts)), counts.to_numpy())
            ax.set_xticks(range(len(counts)), [s[-2:] for s in counts.index], fontsize=6)
            ax.set_title(LABELS[g], fontsize=9)
            ax.set_xlabel("skill / bin")
        axes[0][0].set_ylabel("training rounds")
        figs["skill_selection"] = save_figure(fig, run.figures / "skill_selection.png")

    if power_table is not None:
        figs["power"] = power.figure(power_table, run.figures / "power.png")
    return figs


def _markdown_table(frame: pd.DataFrame, floatfmt: str = "{:.3g}") -> str:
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


def check_same_participants(rounds: pd.DataFrame, scores: pd.DataFrame, data, answers) -> None:
    """With both --data and --questionnaires: every participant who answered played the rounds,
    in the same group (a participant without answers is allowed: the questionnaire analysis
    uses those who answered)."""
    played = rounds.groupby("participant")["group"].first()
    unknown = [q for q in scores["participant"] if q not in played.index]
    if unknown:
        raise ConfigError(f"--questionnaires {answers}: participant {unknown[0]!r} has no rounds "
                          f"in --data {data}" + (f" ({len(unknown)} such participants)"
                                                 if len(unknown) > 1 else ""))
    for q, group in zip(scores["participant"], scores["group"]):
        if played[q] != group:
            raise ConfigError(f"--questionnaires {answers}: participant {q!r} is in group "
                              f"{group} there but in {played[q]} in --data {data}")


def run(config, run, options) -> str:
    teach = config.teach
    power_table = expected = versus = sizes = sensitivity = None
    scores = None
    if options.questionnaires:  # before the study: a bad file fails at once
        try:
            scores = questionnaires.score(questionnaires.load(options.questionnaires))
        except study.DataError as e:
            raise ConfigError(str(e)) from None
    if options.data:
        path = pathlib.Path(options.data)
        if not path.exists():
            raise ConfigError(f"--data {path}: no such file")
        try:
            frame = study.load_rounds(path)
        except study.DataError as e:
            raise ConfigError(str(e)) from None
        if scores is not None:
            check_same_participants(frame, scores, path, options.questionnaires)
        source = f"real study data `{path}` ({frame['participant'].nunique()} participants)"
        curves = {g: frame[frame["group"] == g].groupby("round")["outcome"].mean().to_numpy()
                  for g in GROUPS if (frame["group"] == g).any()}
    else:
        library, where = artifacts.find_library(config, options.inputs.get("skills"))
        library_lib.save_json(library, run.path / "skills.json",
                              analytic.table_spec(config.sim))
        n = teach.protocol.participants_per_group
        n_max = max(n, *teach.power.per_group)
        sweep = power.run_sweep(config, library, teach.power.replications, n_max,
                                round_function(config), chunk=teach.power.chunk,
                                devices=options.devices)
        one = first_per_group(jax.tree.map(lambda x: np.asarray(x)[None], sweep.logs), n_max, n)
        frame = study.logs_to_frame(one)
        curves = dict(zip(GROUPS, study.learning_curves(one)))
        per_group_values, mastered_all = sweep.improvement[0, 0], sweep.mastered[0, 0]
        power_table = power.power_table(sweep, teach.power.per_group)
        power_table.to_csv(run.path / "power.csv", index=False)
        sizes = power.n_for_power(sweep)
        sizes.to_csv(run.path / "power_n80.csv", index=False)
        sensitivity = power.sensitivity(sweep, n)
        sensitivity.to_csv(run.path / "sensitivity.csv", index=False)
        expected = pd.DataFrame({
            "group": list(GROUPS),
            "improvement_mean": per_group_values.mean((0, 2)),
            "improvement_sd": per_group_values.std((0, 2), ddof=1),
            "mastered_mean": mastered_all.mean((0, 2)),
            "mastered_sd": mastered_all.std((0, 2), ddof=1)})
        expected.to_csv(run.path / "expected.csv", index=False)
        versus = compare.paper_vs_simulated(per_group_values, mastered_all, n,
                                            teach.power.alpha)
        versus.to_csv(run.path / "paper_vs_simulated.csv", index=False)
        source = (f"simulated with {where}, {library.num_skills} skills, the "
                  f"{teach.learner.model} learner, {teach.rounds.model} round model; power "
                  f"from {teach.power.replications} replications")
    frame.to_csv(run.path / "rounds.csv", index=False)
    table = study.participant_table(frame)
    table.to_csv(run.path / "participants.csv", index=False)
    summary = stats.group_summary(table["improvement"], table["group"])
    for column in ("trial_rate", "evaluation_rate", "mastered"):
        extra = stats.group_summary(table[column], table["group"], column)
        summary = summary.merge(extra.drop(columns="n"), on="group")
    summary.to_csv(run.path / "summary.csv", index=False)
    anova = stats.anova_2x2(table["improvement"], table["group"])
    anova.to_csv(run.path / "anova.csv", index=False)
    tukey = stats.tukey_hsd(table["improvement"], table["group"])
    tukey.to_csv(run.path / "tukey.csv", index=False)
    mastered = table[["participant", "group", "mastered", "trained_arms"]]
    mastered.to_csv(run.path / "mastered.csv", index=False)
    table_one = stats.mastered_test(table["mastered"], table["group"])
    table_one.to_csv(run.path / "mastered_test.csv", index=False)
    figs = _figures(run, table, frame, curves, power_table)

    for rec in anova.itertuples(index=False):
        run.log(effect=rec.effect, F=rec.F, p=rec.p, eta2=rec.eta2)
    lines = [f"Source: {source}.", "",
             "Success-rate improvement (evaluation - trial) and skills mastered per group:", "",
             _markdown_table(summary[["group", "n", "trial_rate_mean", "evaluation_rate_mean",
                                      "improvement_mean", "improvement_sd", "mastered_mean",
                                      "mastered_sd"]]),
             "", "2x2 ANOVA on the improvement ([anova.csv](anova.csv)):", "",
             _markdown_table(anova), "",
             "Tukey HSD, factor levels, error term of the 2x2 model ([tukey.csv](tukey.csv)):",
             "", _markdown_table(tukey[tukey["comparison"] != "groups"]), "",
             "Table I, skills mastered, Partition vs Play-to-Coach (Student's t test; "
             "[mastered_test.csv](mastered_test.csv)):", "", _markdown_table(table_one),
             "", f"![improvement]({figs['improvement'].relative_to(run.path)})",
             f"![learning curves]({figs['learning_curves'].relative_to(run.path)})"]
    if "skill_selection" in figs:
        lines.append(f"![skill selection]({figs['skill_selection'].relative_to(run.path)})")
    if expected is not None:
        lines += ["", f"Expected values over all {teach.power.replications} simulated studies "
                  f"({n_max} per group; [expected.csv](expected.csv)):", "",
                  _markdown_table(expected)]
    if versus is not None:
        lines += ["", f"Paper vs simulated: the paper's findings as predictions the simulation "
                  f"was not fitted to; expected values over {teach.power.replications} "
                  f"simulated studies of {n} per group with the 95 % interval of that "
                  "expectation, and the 95 % range of one study "
                  "([paper_vs_simulated.csv](paper_vs_simulated.csv); `difference` for the "
                  "paper is the sign it reports, NaN where it reports none):", "",
                  _markdown_table(versus)]
    if power_table is not None:
        main = power_table[power_table["zpdes"] == power_table["zpdes"].iloc[0]]
        main = main.assign(power=[f"{p:.2f} [{lo:.2f}, {hi:.2f}]" for p, lo, hi in zip(
            main["power"], main["power_lo"], main["power_hi"])])
        main = main.assign(learner=pd.Categorical(main["learner"], main["learner"].unique()))
        wide = main.pivot(index=["learner", "per_group"], columns="measure", values="power")
        lines += ["", f"Power per learner theory (fraction of {teach.power.replications} "
                  f"simulated studies with p < {teach.power.alpha}, Wilson 95 % interval; "
                  "`mastered` is Table I's t test; every ZPDES setting in "
                  "[power.csv](power.csv)):", "",
                  _markdown_table(wide[list(power.MEASURES)].reset_index()),
                  f"![power]({figs['power'].relative_to(run.path)})", "",
                  "Participants per group for 80 % power: read off the simulated sizes "
                  "(`n_simulated`, NaN where none reaches it) and from the noncentral F / t "
                  "with the expected difference and sd (`n_noncentral`, normal errors "
                  "assumed; [power_n80.csv](power_n80.csv)):", "",
                  _markdown_table(sizes.drop(columns="zpdes") if sizes["zpdes"].nunique() == 1
                                  else sizes)]
    if sensitivity is not None:
        table = sensitivity[["conclusion", "learner", "zpdes", "difference", "difference_lo",
                             "difference_hi", "reproduced", "verdict"]]
        if table["zpdes"].nunique() == 1:
            table = table.drop(columns="zpdes")
        lines += ["", f"Sensitivity: which of the paper's conclusions hold under which learner "
                  f"theory (expected signed difference with its 95 % interval over "
                  f"{teach.power.replications} studies of {n} per group; `reproduced` = how "
                  "often one such study gives the paper's result; "
                  "[sensitivity.csv](sensitivity.csv)). A simulated result is evidence only "
                  "for its learner model:", "", _markdown_table(table)]
    if scores is not None:
        scores.to_csv(run.path / "questionnaires.csv", index=False)
        q_anova = questionnaires.analyse(scores)
        q_anova.to_csv(run.path / "questionnaire_anova.csv", index=False)
        q_tukey = questionnaires.tukey(scores)
        q_tukey.to_csv(run.path / "questionnaire_tukey.csv", index=False)
        lines += ["", f"Questionnaires `{options.questionnaires}` (NASA-TLX raw, SUS, MDMT "
                  "capability), 2x2 ANOVA ([questionnaire_anova.csv](questionnaire_anova.csv)):",
                  "", _markdown_table(q_anova), "",
                  "Tukey HSD, factor levels, with Cohen's d "
                  "([questionnaire_tukey.csv](questionnaire_tukey.csv)):", "",
                  _markdown_table(q_tukey[q_tukey["comparison"] != "groups"])]
    return "\n".join(lines)
