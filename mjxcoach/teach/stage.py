"""`python train.py study`: simulate (or, with --data, analyse) a teaching study.

Simulated: the skill library is ``--library`` (``options.library``) where given, else
``mjxcoach.skills.library.find_library``'s (the skills stage of this run, else the shipped library
where it fits this run's table, else the synthetic library); the report says which.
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

import logging
import pathlib
from typing import NamedTuple

import jax
import ml_collections
import numpy as np
import pandas as pd

from mjxcoach import sharding as sharding_lib
from mjxcoach.config import ConfigError
from mjxcoach.io.figures import plt, save_figure
from mjxcoach.sim import analytic
from mjxcoach.skills import library as library_lib
from mjxcoach.teach import (
    compare,
    difficulty,
    fit,
    pilot,
    power,
    questionnaires,
    report,
    stats,
    study,
)
from mjxcoach.teach import data as rounds_data
from mjxcoach.teach.config import GROUPS

log = logging.getLogger(__name__)

LABELS = {"random": "Random", "partition": "Partition", "random_skill": "Random Skill",
          "play_to_coach": "Play-to-Coach"}


def round_function(config):
    if config.teach.rounds.model == "mjx":
        from mjxcoach.teach import mjx_rounds  # noqa: PLC0415 - heavy, only when asked

        return mjx_rounds.make_round_fn(config.sim)
    return None


def simulate_replications(config: ml_collections.ConfigDict, library: library_lib.SkillLibrary,
                          per_group: int, replications: int,
                          round_fn: study.RoundFn | None = None, chunk: int | None = None,
                          progress: bool = True,
                          devices: int | None = None) -> study.StudyLogs:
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
                          "played", "mastered", "missed")
    return one._replace(**{f: getattr(one, f)[keep] for f in participant_fields
                           if getattr(one, f) is not None})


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


class Simulated(NamedTuple):
    """The tables only a simulated study has, over all its replications."""
    per_group: int  # participants per group simulated: max(protocol's, teach.power.per_group)
    power: pd.DataFrame  # power.csv
    sizes: pd.DataFrame  # power_n80.csv
    sensitivity: pd.DataFrame  # sensitivity.csv
    expected: pd.DataFrame  # expected.csv: per-group means and sds
    versus: pd.DataFrame  # paper_vs_simulated.csv
    difficulty: dict  # difficulty.json: random-strike and no-learning success, the ceiling


def run(config, run, options) -> str:
    teach = config.teach
    library = sim = q_anova = q_tukey = None
    scores = _read_questionnaires(options)  # before the study: a bad file fails at once
    left_out = {}
    if options.data:
        frame, left_out, scores = _read_rounds(options, scores)
        source = report.data_source(pathlib.Path(options.data),
                                    frame["participant"].nunique())
        curves = {g: frame[frame["group"] == g].groupby("round")["outcome"].mean().to_numpy()
                  for g in GROUPS if (frame["group"] == g).any()}
    else:
        library, where = _library(config, options)
        frame, curves, sim = _simulate(config, library, options.devices)
        source = report.simulated_source(where, library.num_skills, teach)
        # what the simulation made is kept before any analysis runs
        library_lib.save_json(library, run.path / "skills.json",
                              analytic.table_spec(config.sim))
        _write_tables(run, rounds=frame, power=sim.power, power_n80=sim.sizes,
                      sensitivity=sim.sensitivity, expected=sim.expected,
                      paper_vs_simulated=sim.versus)
        run.write_json("difficulty.json", sim.difficulty)
    table = study.participant_table(frame)
    summary = stats.group_summary(table["improvement"], table["group"])
    for column in ("trial_rate", "evaluation_rate", "mastered"):
        extra = stats.group_summary(table[column], table["group"], column)
        summary = summary.merge(extra.drop(columns="n"), on="group")
    anova = stats.anova_2x2(table["improvement"], table["group"])
    tukey = stats.tukey_hsd(table["improvement"], table["group"])
    mastered = table[["participant", "group", "mastered", "trained_arms"]]
    table_one = stats.mastered_test(table["mastered"], table["group"])
    if scores is not None:
        q_anova, q_tukey = questionnaires.analyse(scores), questionnaires.tukey(scores)

    if sim is None:
        _write_tables(run, rounds=frame)
    _write_tables(run, participants=table, summary=summary, anova=anova, tukey=tukey,
                  mastered=mastered, mastered_test=table_one)
    if scores is not None:
        _write_tables(run, questionnaires=scores, questionnaire_anova=q_anova,
                      questionnaire_tukey=q_tukey)
    figs = _figures(run, table, frame, curves, None if sim is None else sim.power)
    for rec in anova.itertuples(index=False):
        run.log(effect=rec.effect, F=rec.F, p=rec.p, eta2=rec.eta2)

    lines = report.study_lines(source, summary, anova, tukey, table_one, figs, run.path)
    if left_out:
        lines += ["", f"Left out of the analysis ({len(left_out)}; `--keep-incomplete` keeps "
                  "aborted and incomplete participants who have trial and evaluation rounds):",
                  ""] + [f"- {p}: {why}" for p, why in left_out.items()]
    if sim is not None:
        lines += report.simulated_lines(sim, teach, figs, run.path)
    if scores is not None:
        lines += report.questionnaire_lines(options.questionnaires, q_anova, q_tukey)
    if options.fit:
        lines += _fit(config, run, options, frame if options.data else None, library)
    return "\n".join(lines)


def _library(config, options):
    """(library, where it came from in words): ``--library`` where given (checked against this
    run's table), else :func:`mjxcoach.skills.library.find_library`'s."""
    if options.library is not None:
        try:
            library, origin = library_lib.coach_library(config, options.library)
        except library_lib.LibraryError as e:
            raise ConfigError(f"--library {options.library}: {e}") from None
    else:
        library, origin = library_lib.find_library(config, options.inputs.get("skills"))
    return library, report.library_origin(origin)


def _fit(config, run, options, frame, library) -> list[str]:
    """--fit: the protocol's recovery; with --data, the theories fitted to the pilot, their
    held-out comparison, predictive checks and the power of a study with the fitted
    populations (``teach.pilot``)."""
    where = None
    if options.library is not None:
        library, where = _library(config, options)
    elif options.data and (pathlib.Path(options.data).parent / "skills.json").exists():
        # the library the pilot was taught with (the coach's export writes it beside rounds.csv)
        path = pathlib.Path(options.data).parent / "skills.json"
        try:
            library, where = library_lib.load_json(path), f"`{path}` (beside --data)"
        except library_lib.LibraryError as e:
            raise ConfigError(str(e)) from None
    elif library is None:
        library, where = _library(config, options)
    key = jax.random.PRNGKey(config.seed + 11)
    pilot_result = predictive_table = power_table = None
    kinds = (True, False)
    if frame is not None:
        path = pathlib.Path(options.data)
        try:
            rounds = rounds_data.load_strikes(path, frame)
            pilot_result = pilot.fit_pilot(config, library, rounds, key)
        except (rounds_data.DataError, ValueError) as e:
            message = str(e) if str(path) in str(e) else f"--data {path}: {e}"
            raise ConfigError(message) from None
        for line in pilot_result.warnings:
            log.warning("--data %s: %s", path, line)
        kinds = (pilot_result.data == "strikes",)
        run.write_json("fitted.json", pilot.fitted_json(pilot_result))
        predictive_table = pilot.predictive(config, library, pilot_result, rounds, key)
        pilot.predictive_figure(predictive_table, run.figures / "predictive.png")
        power_table, _ = pilot.power_with_fits(config, library, pilot_result, options.devices)
        _write_tables(run, model_comparison=pilot_result.comparison,
                      predictive=predictive_table, power=power_table)
    recovery = model_recovery = None
    if config.teach.fit.recovery_per_group > 0:
        log.info("recovery: simulate the protocol from known parameters, fit, compare")
        protocol = config if frame is None else pilot.pilot_protocol(config, frame)
        recovery, model_recovery = fit.recovery_tables(protocol, library, key, kinds)
        _write_tables(run, recovery=recovery, model_recovery=model_recovery)
        fit.recovery_figure(recovery, model_recovery, run.figures / "recovery.png")
    lines = report.fit_lines(recovery, model_recovery, pilot_result, power_table, config.teach)
    if where is not None:
        lines.insert(3, f"Skill library of the instructions: {where}.\n")
    return lines


def _write_tables(run, **tables: pd.DataFrame) -> None:
    for name, t in tables.items():
        t.to_csv(run.path / f"{name}.csv", index=False)


def _read_questionnaires(options):
    """The scored --questionnaires file (None without one); a bad file is a ConfigError."""
    if not options.questionnaires:
        return None
    try:
        return questionnaires.score(questionnaires.load(options.questionnaires))
    except rounds_data.DataError as e:
        raise ConfigError(str(e)) from None


def _read_rounds(options, scores):
    """The --data rounds -> (frame, left out: participant -> why, scores): the participants
    the study cannot analyse are left out, each named in one logged line, and so are their
    questionnaire answers; the rest is checked against the questionnaires' participants where
    both are given. A missing or bad file is a ConfigError."""
    path = pathlib.Path(options.data)
    if not path.exists():
        raise ConfigError(f"--data {path}: no such file")
    try:
        frame, left_out = rounds_data.load_study_rounds(path, options.keep_incomplete)
    except rounds_data.DataError as e:
        raise ConfigError(str(e)) from None
    for participant, why in left_out.items():
        log.warning("--data %s: left out participant %r (%s)", path, participant, why)
    if scores is not None:
        gone = scores["participant"].isin(left_out)
        if gone.any():
            scores = scores[~gone].reset_index(drop=True)
            for measure in questionnaires.SCORES:  # enough answers left in every group
                kept = scores[np.isfinite(scores[measure].to_numpy(float))]
                try:
                    rounds_data.require_groups(
                        f"--questionnaires {options.questionnaires} ({measure}, without the "
                        "participants left out)", dict(zip(kept["participant"], kept["group"])))
                except rounds_data.DataError as e:
                    raise ConfigError(str(e)) from None
        check_same_participants(frame, scores, path, options.questionnaires)
    return frame, left_out, scores


def _simulate(config, library, devices):
    """Simulate the replications (``power.run_sweep``) -> (rounds frame of the study written,
    learning curve per group, :class:`Simulated`)."""
    teach = config.teach
    n = teach.protocol.participants_per_group
    n_max = max(n, *teach.power.per_group)
    key = jax.random.PRNGKey(config.seed + 5)
    sweep = power.run_sweep(config, library, teach.power.replications, n_max,
                            round_function(config), chunk=teach.power.chunk, devices=devices,
                            no_learning_key=key)
    one = first_per_group(jax.tree.map(lambda x: np.asarray(x)[None], sweep.logs), n_max, n)
    frame = rounds_data.logs_to_frame(one)
    curves = dict(zip(GROUPS, study.learning_curves(one)))
    per_group_values, mastered_all = sweep.improvement[0, 0], sweep.mastered[0, 0]
    power_table = power.power_table(sweep, teach.power.per_group)
    sizes = power.n_for_power(sweep)
    sensitivity = power.sensitivity(sweep, n)
    expected = pd.DataFrame({
        "group": list(GROUPS),
        "improvement_mean": per_group_values.mean((0, 2)),
        "improvement_sd": per_group_values.std((0, 2), ddof=1),
        "mastered_mean": mastered_all.mean((0, 2)),
        "mastered_sd": mastered_all.std((0, 2), ddof=1)})
    versus = compare.paper_vs_simulated(per_group_values, mastered_all, n, teach.power.alpha)
    # the sweep's own program gives the no-learning success of each theory it simulates
    hard = {"random_strike": difficulty.random_strike_success(config, key),
            "no_learning": {t: sweep.no_learning[t] if t in sweep.no_learning else
                            difficulty.no_learning_success(config, library, t, key)
                            for t in difficulty.NO_LEARNING},
            "ceiling": difficulty.ceiling(one, teach.protocol.training, library.num_skills,
                                          int(config.sim.serve.num_bins))}
    return frame, curves, Simulated(n_max, power_table, sizes, sensitivity, expected, versus,
                                    hard)
