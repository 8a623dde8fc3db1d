"""From a pilot to a study design: ``train.py study --data pilot/rounds.csv --fit``.

1. Every learner theory is fitted to every pilot participant (``teach.fit``: MAP in the
   population's coordinates, exact likelihood where strikes are recorded, particle filter
   where only outcomes are) and the theories are compared on the held-out rounds
   (``model_comparison.csv``: summed held-out log-likelihood, and per participant which theory
   predicts its held-out rounds best).
2. Each theory's fitted population (per field the median and spread of the participants'
   estimates: ``fit.fitted_population``) is written to ``fitted.json`` in the
   ``teach.learner.<theory>`` format, so ``--config`` or ``--set`` can reuse it.
3. Posterior predictive check: studies simulated from each fitted population with the pilot's
   group sizes; per-stage success and the learning curve, observed against simulated with
   95 % intervals over the replications (``predictive.csv``, ``figures/predictive.png``).
4. Power: the power sweep of ``teach.power`` (group sizes x theories) with the fitted
   populations in place of the config's priors (``power.csv``), on the config's protocol
   (the study being designed); the recovery and the predictive check simulate the pilot's own
   protocol (:func:`pilot_protocol`).

The recovery of the same protocol (``recovery.csv``, ``model_recovery.csv``) says which of the
fitted parameters the pilot's data can identify at all (``fit.recovery_tables``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np
import pandas as pd

from mjxcoach.config import set_value
from mjxcoach.io.figures import plt, save_figure
from mjxcoach.teach import fit, learners, power, study
from mjxcoach.teach.config import STAGES

CURVE_WINDOW = 10  # rounds of the centred moving mean of every learning curve, observed or not
MIN_PARTICIPANTS = 12  # fewer: each fitted population's spread rests on too few estimates
PREDICTIVE_REPLICATIONS = 50  # simulated pilots per theory for the predictive check


class Pilot(NamedTuple):
    ids: list  # participant ids in the fits' order
    data: str  # "strikes" or "outcomes": what the rounds record
    fits: dict  # theory -> fit.Fit
    populations: dict  # theory -> learners.Population
    comparison: pd.DataFrame  # model_comparison.csv
    chosen: str  # the theory with the highest summed held-out log-likelihood
    warnings: list  # sentences: what the pilot is too small or too coarse for


def fit_pilot(config, library, frame: pd.DataFrame, key) -> Pilot:
    """Fit every theory to the rounds ``frame`` (``data.load_rounds`` + ``load_strikes``)."""
    settings = fit.settings_from_config(config.teach.fit)
    ids, rounds = fit.rounds_from_frame(frame, library, int(config.teach.fit.held_out_every))
    recorded = np.asarray(rounds.observed)[np.asarray(rounds.mask)]
    data = "strikes" if recorded.all() else "outcomes"
    warnings = []
    if len(ids) < MIN_PARTICIPANTS:
        warnings.append(f"only {len(ids)} participants: the fitted populations' spreads rest on "
                        f"fewer than {MIN_PARTICIPANTS} estimates each")
    if data == "outcomes":
        warnings.append("the rounds record outcomes only (no strike_angle, strike_speed): the "
                        "likelihood is a particle-filter estimate, and recovery.csv's outcome "
                        "rows say which parameters such data identify")
    if int(np.asarray(rounds.held_out).sum()) == 0:
        warnings.append("no rounds are held out (teach.fit.held_out_every=0): the theories "
                        "are compared on the rounds they were fitted to")
    fits = fit.compare_theories(config, rounds, key, settings)
    populations = {t: fit.fitted_population(
        learners.population_from_config(config.teach.learner[t]), f.z) for t, f in fits.items()}
    held = np.stack([np.asarray(fits[t].held_out_log_lik) for t in fits])
    best = np.argmax(held, 0)
    n_held = np.asarray(next(iter(fits.values())).held_out_rounds).sum()
    rows = []
    for i, (theory, f) in enumerate(fits.items()):
        rows.append({"theory": theory, "participants": len(ids),
                     "held_out_rounds": int(n_held),
                     "held_out_log_lik": round(float(held[i].sum()), 3),
                     "held_out_log_lik_per_round": round(float(held[i].sum()) / max(n_held, 1), 4),
                     "fit_log_lik": round(float(np.asarray(f.fit_log_lik).sum()), 3),
                     "best_for_participants": int((best == i).sum()), "data": data})
    comparison = pd.DataFrame(rows)
    chosen = str(comparison.loc[comparison["held_out_log_lik"].idxmax(), "theory"])
    return Pilot(ids, data, fits, populations, comparison, chosen, warnings)


def fitted_json(pilot: Pilot) -> dict:
    """``fitted.json``: per theory its fitted population (``teach.learner.<theory>`` format:
    field -> [median, spread]) and each participant's estimate."""
    out = {"chosen_theory": pilot.chosen, "data": pilot.data, "theories": {}}
    for theory, population in pilot.populations.items():
        names = type(population.median)._fields
        params = pilot.fits[theory].params
        out["theories"][theory] = {
            "population": {n: [float(getattr(population.median, n)),
                               float(getattr(population.spread, n))] for n in names},
            "participants": {pid: {n: float(np.asarray(getattr(params, n))[i]) for n in names}
                             for i, pid in enumerate(pilot.ids)},
            "held_out_log_lik": float(np.asarray(pilot.fits[theory].held_out_log_lik).sum()),
        }
    return out


def fitted_config(config, pilot: Pilot):
    """A copy of ``config`` whose learner populations are the pilot's fitted ones, the
    study's learner the chosen theory and the power sweep over every theory."""
    c = config.copy_and_resolve_references()
    for theory, population in pilot.populations.items():
        for name in type(population.median)._fields:
            set_value(c, f"teach.learner.{theory}.{name}",
                      (float(getattr(population.median, name)),
                       max(float(getattr(population.spread, name)), 0.0)))
    set_value(c, "teach.learner.model", pilot.chosen)
    set_value(c, "teach.power.learners", tuple(pilot.populations))
    return c


def pilot_protocol(config, frame: pd.DataFrame):
    """A copy of ``config`` whose ``teach.protocol`` has the pilot's rounds per stage (the
    median over its participants): the protocol its recovery and predictive checks simulate
    (a coach pilot may be shorter than the study it sizes)."""
    c = config.copy_and_resolve_references()
    counts = frame.groupby(["participant", "stage"]).size().unstack(fill_value=0)
    for stage in STAGES:
        n = int(round(float(counts[stage].median()))) if stage in counts else 0
        set_value(c, f"teach.protocol.{stage}", n)
    return c


def observed_summary(frame: pd.DataFrame):
    """(per-stage success (4,), learning curve (T,)) of the pilot: mean over participants."""
    stage = frame.groupby("stage")["outcome"].mean()
    by_stage = np.array([stage.get(s, np.nan) for s in STAGES])
    curve = frame.groupby("round")["outcome"].mean().sort_index().to_numpy()
    return by_stage, curve


def _smooth(curves):
    """(R, T) curves -> their centred ``CURVE_WINDOW``-round moving means."""
    frame = pd.DataFrame(np.asarray(curves, float).T)
    return frame.rolling(CURVE_WINDOW, min_periods=1, center=True).mean().to_numpy().T


def predictive(config, library, pilot: Pilot, frame: pd.DataFrame, key,
               replications: int = PREDICTIVE_REPLICATIONS) -> pd.DataFrame:
    """Rows (theory, what, index, observed, simulated, lo, hi): per-stage success and the
    learning curve (per round, a ``CURVE_WINDOW``-round moving mean) of the pilot, against
    ``replications`` pilots of the same group sizes simulated from each theory's fitted
    population (mean and 95 % interval)."""
    counts = frame.groupby("participant")["group"].first().value_counts()
    per_group = max(int(counts.max()), 1)
    c = fitted_config(pilot_protocol(config, frame), pilot)
    protocol = study.protocol_from_config(c.teach, per_group)
    obs_stage, obs_curve = observed_summary(frame)
    obs_curve = _smooth(obs_curve[None])[0]
    rows = []
    for theory in pilot.populations:
        learner = learners.make_learner(c, protocol.num_rounds, theory)
        simulate = study.make_study(c, library, protocol, learner=learner)
        logs = jax.jit(jax.vmap(simulate))(jax.random.split(jax.random.fold_in(key, 7),
                                                            replications))
        success = np.asarray(logs.outcome, float)  # (R, P, T)
        played = np.asarray(logs.played, bool)
        stage = np.asarray(logs.stage)[0]
        sims_stage = np.stack([
            np.nanmean(np.where(played[..., stage == s], success[..., stage == s], np.nan),
                       (1, 2)) for s in range(len(STAGES))], 1)
        sims_curve = _smooth(np.nanmean(np.where(played, success, np.nan), 1))  # (R, T)
        for what, sims, observed in (("stage", sims_stage, obs_stage),
                                     ("round", sims_curve, obs_curve)):
            for i in range(sims.shape[1]):
                rows.append({"theory": theory, "what": what,
                             "index": STAGES[i] if what == "stage" else i + 1,
                             "observed": float(observed[i]) if i < len(observed) else np.nan,
                             "simulated": float(np.nanmean(sims[:, i])),
                             "lo": float(np.nanpercentile(sims[:, i], 2.5)),
                             "hi": float(np.nanpercentile(sims[:, i], 97.5))})
    return pd.DataFrame(rows)


def predictive_figure(table: pd.DataFrame, path):
    """Per-stage success (left) and learning curve (right): the pilot against each fitted
    theory's simulated pilots (mean and 95 % interval)."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    theories = list(dict.fromkeys(table["theory"]))
    width = 0.8 / (len(theories) + 1)
    x = np.arange(len(STAGES))
    first = table[(table["theory"] == theories[0]) & (table["what"] == "stage")]
    a.bar(x, first["observed"], width, color="k", label="pilot")
    for j, theory in enumerate(theories):
        t = table[(table["theory"] == theory) & (table["what"] == "stage")]
        sim = t["simulated"].to_numpy()
        a.bar(x + (j + 1) * width, sim, width, label=theory,
              yerr=[sim - t["lo"].to_numpy(), t["hi"].to_numpy() - sim], capsize=2)
        r = table[(table["theory"] == theory) & (table["what"] == "round")]
        rounds = r["index"].to_numpy(float)
        b.plot(rounds, r["simulated"].to_numpy(float), label=theory)
        b.fill_between(rounds, r["lo"].to_numpy(float), r["hi"].to_numpy(float), alpha=0.2)
    r = table[(table["theory"] == theories[0]) & (table["what"] == "round")]
    b.plot(r["index"].to_numpy(float), r["observed"].to_numpy(float), "k", label="pilot")
    a.set_xticks(x + width * len(theories) / 2, STAGES)
    a.set_ylabel("success rate")
    a.set_ylim(0, 1)
    a.legend(fontsize=8)
    b.set_xlabel("round")
    b.set_ylim(0, 1)
    b.legend(fontsize=8)
    a.set_title("per stage: pilot vs fitted theories (95 % intervals)")
    b.set_title(f"learning curve ({CURVE_WINDOW}-round moving mean)")
    return save_figure(fig, path)


def power_with_fits(config, library, pilot: Pilot, devices=None):
    """(power.csv table, sweep) of ``teach.power`` with the fitted populations."""
    c = fitted_config(config, pilot)
    sweep = power.run_sweep(c, library, devices=devices)
    return power.power_table(sweep, c.teach.power.per_group), sweep

