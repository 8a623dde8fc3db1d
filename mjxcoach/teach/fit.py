"""Learner theories meet data: the likelihood of a participant's rounds, MAP fits, recovery.

A participant's rounds (:class:`Rounds`, from a ``rounds.csv`` by :func:`rounds_from_frame`
or from simulated :class:`~mjxcoach.teach.study.StudyLogs` by :func:`rounds_from_logs`) hold
per round the serve, the instruction shown (its hitting state and family, from the skill
library), the outcome, and -- where the recording has it -- the strike at contact (the puck's
direction and speed just after the hit; empty when the puck was missed).

**Likelihood** (:func:`log_likelihood`, per round, pure JAX):

* *strike observed*: the learner's state follows the data (``update`` reads only what the
  recording shows: :class:`~mjxcoach.teach.learners.Learner`), so each round's term is the
  exact ``learner.log_prob`` of the observed strike, a mixture over following the instruction
  and each family of its own, as in fitting choice models. It is differentiable in the
  parameters.
* *outcome only*: the strikes are latent and the state depends on them, so the likelihood
  integrates over them with a bootstrap particle filter (``particles`` states per participant,
  each round: ``act`` draws a strike per particle, the round model says its outcome, weights
  are ``1 - LAPSE`` where it matches the observed outcome and ``LAPSE`` where not, systematic
  resampling; ``LAPSE`` = 1e-3 is a stated outcome-lapse that keeps a round no particle
  explains finite). The estimate of the likelihood is unbiased, its log is biased low by about
  half its variance; :func:`particle_error` measures the sd of the log-likelihood over
  independent filters, which is reported beside every outcome-only fit.

A round of either kind can sit in one record: a strike-observed round uses the exact term and
moves every particle's state with the observed strike.

**MAP fits** (:func:`fit_participants`): each participant's parameters are ``z`` in the
population's own coordinates (``learners.params_from_z``: the ``(median, spread)`` of the
config, so the prior is ``z ~ N(0, I)``, the population the study samples from); the objective
is ``-sum log-lik(fit rounds) + |z|^2 / 2``. With strikes, optax Adam on its gradient; with
outcomes alone the particle estimate has no useful gradient, so evolution-strategies
gradients (antithetic directions, common random numbers per participant) feed the same Adam.
Everything is vmapped over participants and restarts; the best restart (lowest objective) is
kept. Every ``held_out_every``-th round is left out of the objective (the state still moves
through it: the data are observed) and scores the fit: the held-out log-likelihood, by which
theories are compared (:func:`compare_theories`).

**Recovery** (:func:`recovery`; :func:`parameter_recovery`, :func:`model_recovery` each half
of it): simulate participants of the paper's protocol from known parameters with each theory,
fit every theory, and report per parameter the correlation of true and fitted values of the
true theory (on the fitting coordinates ``z``), and which theory wins on held-out rounds. A
parameter is *identifiable* on a protocol when r >= ``IDENTIFIABLE``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pandas as pd

from mjxcoach.sim import analytic
from mjxcoach.teach import learners as learners_lib
from mjxcoach.teach import study as study_lib
from mjxcoach.teach.config import GROUPS, STAGES, THEORIES

# fields that only act through a shown instruction: recovered over the participants of the
# instructing groups (random_skill, play_to_coach), since the others never see one
INSTRUCTION_FIELDS = ("trust", "trust_gain", "trust_loss", "imitation", "copying",
                      "reading_noise")
LAPSE = 1e-3  # outcome lapse of the particle filter: P(observed outcome | a strike that disagrees)
IDENTIFIABLE = 0.8  # recovery r at or above which a parameter counts as identifiable


class Rounds(NamedTuple):
    """Participants' rounds, padded to T (leading axes: participants, then rounds)."""

    serve: jax.Array  # (..., T, 2) serve velocity
    instruction: learners_lib.Instruction  # leaves (..., T[, 4])
    outcome: jax.Array  # (..., T) bool
    strike: jax.Array  # (..., T, 2) angle (rad), speed (m/s); anything where not observed
    missed: jax.Array  # (..., T) bool: the recording shows no hit (only where observed)
    observed: jax.Array  # (..., T) bool: the strike (or its absence) was recorded
    mask: jax.Array  # (..., T) bool: a real round (False: padding)
    held_out: jax.Array  # (..., T) bool: left out of the fit's objective
    stage: jax.Array  # (..., T) int32 index into STAGES (-1 padding)


def held_out_rounds(num_rounds: int, every: int) -> np.ndarray:
    """(T,) bool: every ``every``-th round (the 5th, 10th, ... for 5) is held out; 0: none."""
    t = np.arange(num_rounds)
    return (t % every == every - 1) if every > 0 else np.zeros(num_rounds, bool)


def rounds_from_logs(logs: study_lib.StudyLogs, library, held_out_every: int = 5,
                     strikes: bool = True) -> Rounds:
    """One simulated study's logs as :class:`Rounds` (strikes recorded when ``strikes``)."""
    num_p, num_t = logs.outcome.shape
    skill = jnp.maximum(logs.skill, 0)
    s_h = jnp.where(logs.instruction[..., None], jnp.asarray(library.s_h)[skill], 0.0)
    family = jnp.where(logs.instruction, jnp.asarray(library.family)[skill], -1)
    missed = (logs.missed if logs.missed is not None
              else jnp.zeros_like(logs.outcome)).astype(bool)
    observed = jnp.full((num_p, num_t), bool(strikes))
    held = jnp.broadcast_to(jnp.asarray(held_out_rounds(num_t, held_out_every)), (num_p, num_t))
    stage = jnp.broadcast_to(logs.stage, (num_p, num_t))
    return Rounds(logs.serve, learners_lib.Instruction(logs.instruction, s_h,
                                                       family.astype(jnp.int32)),
                  logs.outcome, logs.strike, missed & observed, observed, logs.played, held,
                  stage.astype(jnp.int32))


def rounds_from_frame(frame: pd.DataFrame, library, held_out_every: int = 5):
    """(participant ids, :class:`Rounds`) of a rounds table (``teach.data.load_rounds``, with
    the optional ``strike_angle``/``strike_speed`` columns: a round has its strike recorded
    when the columns exist; an empty angle there is a miss). Rounds in session order; the
    ``skill`` names the library's skill whose picture was shown."""
    has_strikes = "strike_angle" in frame.columns
    ids = list(dict.fromkeys(frame["participant"]))
    by = {p: r.sort_values("round") for p, r in frame.groupby("participant", sort=False)}
    num_t = max(len(r) for r in by.values())
    shape = (len(ids), num_t)
    serve = np.zeros(shape + (2,), np.float32)
    s_h = np.zeros(shape + (4,), np.float32)
    family = np.full(shape, -1, np.int32)
    shown, outcome, missed, observed, mask = (np.zeros(shape, bool) for _ in range(5))
    strike = np.zeros(shape + (2,), np.float32)
    stage = np.full(shape, -1, np.int32)
    lib_s_h, lib_family = np.asarray(library.s_h), np.asarray(library.family)
    for i, p in enumerate(ids):
        r = by[p]
        n = len(r)
        mask[i, :n] = True
        serve[i, :n] = r[["serve_vx", "serve_vy"]].to_numpy(np.float32)
        stage[i, :n] = [STAGES.index(s) for s in r["stage"]]
        outcome[i, :n] = r["outcome"].to_numpy() == 1
        skills = r["skill"].astype(str).to_numpy()
        show = r["instruction"].to_numpy() == 1
        for t in np.flatnonzero(show):
            k = int(skills[t][len("skill"):])
            if k >= len(lib_s_h):
                raise ValueError(f"participant {p!r}, round {int(r['round'].iloc[t])}: "
                                 f"{skills[t]} is not in the skill library "
                                 f"({len(lib_s_h)} skills)")
            s_h[i, t], family[i, t] = lib_s_h[k], lib_family[k]
        shown[i, :n] = show
        if has_strikes:
            angle = pd.to_numeric(r["strike_angle"], errors="coerce").to_numpy(np.float32)
            speed = pd.to_numeric(r["strike_speed"], errors="coerce").to_numpy(np.float32)
            observed[i, :n] = True
            missed[i, :n] = ~np.isfinite(angle)
            strike[i, :n, 0] = np.nan_to_num(angle)
            strike[i, :n, 1] = np.where(np.isfinite(speed), speed, 1.0)
    held = np.broadcast_to(held_out_rounds(num_t, held_out_every), shape) & mask
    return ids, Rounds(jnp.asarray(serve), learners_lib.Instruction(
        jnp.asarray(shown), jnp.asarray(s_h), jnp.asarray(family)), jnp.asarray(outcome),
        jnp.asarray(strike), jnp.asarray(missed), jnp.asarray(observed), jnp.asarray(mask),
        jnp.asarray(held), jnp.asarray(stage))


def _one_round(r: Rounds, t):
    return jax.tree.map(lambda v: v[t], r)


def _strike_of(r) -> learners_lib.Strike:
    return learners_lib.Strike(r.strike[0], r.strike[1], False, r.missed, -1)


def _systematic(key, log_w, n):
    """Indices of ``n`` particles resampled systematically by ``log_w``."""
    w = jax.nn.softmax(log_w)
    u = (jax.random.uniform(key) + jnp.arange(n)) / n
    return jnp.clip(jnp.searchsorted(jnp.cumsum(w), u), 0, n - 1)


def log_likelihood(learner: learners_lib.Learner, params, rounds: Rounds, key,
                   round_fn, particles: int = 64) -> jax.Array:
    """(T,) log-likelihood of each round of one participant (0 for padding): exact where the
    strike is observed, a particle-filter estimate where only the outcome is (module
    docstring). ``round_fn(serve, strike_velocity) -> bool`` is the round model."""
    num_t = rounds.outcome.shape[0]
    k_init, k_run = jax.random.split(key)
    state = learner.init(params, k_init)
    states = jax.tree.map(lambda v: jnp.broadcast_to(v, (particles,) + jnp.shape(v)), state)

    def step(states, xs):
        r, key = xs
        k_act, k_res = jax.random.split(key)
        # observed strike: exact term, every particle moves with the data
        one = jax.tree.map(lambda v: v[0], states)
        exact = learner.log_prob(one, r.serve, r.instruction, _strike_of(r))
        observed = jax.vmap(learner.update, (0, None, None, None, None))(
            states, r.serve, _strike_of(r), r.outcome, r.instruction)
        # outcome only: propose strikes, weight by the outcome, resample
        proposed = jax.vmap(learner.act, (0, None, None, 0))(
            states, r.serve, r.instruction, jax.random.split(k_act, particles))
        scored = jax.vmap(round_fn, (None, 0))(r.serve, proposed.velocity) & ~proposed.missed
        log_w = jnp.where(scored == r.outcome, jnp.log1p(-LAPSE), jnp.log(LAPSE))
        estimate = jax.nn.logsumexp(log_w) - jnp.log(particles)
        moved = jax.vmap(learner.update, (0, None, 0, None, None))(
            states, r.serve, proposed, r.outcome, r.instruction)
        pick = _systematic(k_res, log_w, particles)
        latent = jax.tree.map(lambda v: v[pick], moved)
        new = jax.tree.map(lambda a, b: jnp.where(r.observed, a, b), observed, latent)
        new = jax.tree.map(lambda a, b: jnp.where(r.mask, a, b), new, states)
        ll = jnp.where(r.mask, jnp.where(r.observed, exact, estimate), 0.0)
        return new, ll

    xs = (rounds, jax.random.split(k_run, num_t))
    _, ll = jax.lax.scan(step, states, xs)
    return ll


def exact_log_likelihood(learner, params, rounds: Rounds) -> jax.Array:
    """(T,) exact per-round log-likelihood of one participant whose every strike is observed
    (one state, no particles; the gradient path of :func:`fit_participants`)."""
    state = learner.init(params, jax.random.PRNGKey(0))

    def step(state, r):
        strike = _strike_of(r)
        ll = learner.log_prob(state, r.serve, r.instruction, strike)
        new = learner.update(state, r.serve, strike, r.outcome, r.instruction)
        new = jax.tree.map(lambda a, b: jnp.where(r.mask, a, b), new, state)
        return new, jnp.where(r.mask, ll, 0.0)

    _, ll = jax.lax.scan(step, state, rounds)
    return ll


class Fit(NamedTuple):
    """Per participant (leading axis P): the MAP estimate and how well it does."""

    z: jax.Array  # (P, F) in the population's coordinates (learners.params_from_z)
    params: object  # the learner's params NamedTuple, leaves (P,)
    objective: jax.Array  # (P,) -log-lik(fit rounds) + |z|^2 / 2 at the estimate
    fit_log_lik: jax.Array  # (P,) log-likelihood of the fit rounds
    held_out_log_lik: jax.Array  # (P,) log-likelihood of the held-out rounds
    held_out_rounds: jax.Array  # (P,) how many rounds were held out


class FitSettings(NamedTuple):
    steps: int = 300
    learning_rate: float = 0.05
    restarts: int = 4
    particles: int = 64
    directions: int = 8  # evolution-strategies antithetic pairs (outcome-only fits)
    sigma: float = 0.3  # evolution-strategies step, in z units


DEFAULT_SETTINGS = FitSettings()


def settings_from_config(fit_config) -> FitSettings:
    return FitSettings(int(fit_config.steps), float(fit_config.learning_rate),
                       int(fit_config.restarts), int(fit_config.particles),
                       int(fit_config.directions), float(fit_config.sigma))


def fit_participants(learner, population: learners_lib.Population, rounds: Rounds, key,
                     round_fn, settings: FitSettings = DEFAULT_SETTINGS) -> Fit:
    """MAP fit of every participant in ``rounds`` (leading axis P) under ``learner`` with the
    prior ``population`` (module docstring); exact gradients when every round's strike is
    recorded, evolution-strategies gradients otherwise."""
    names = type(population.median)._fields
    num_f = len(names)
    all_observed = bool(np.asarray(rounds.observed)[np.asarray(rounds.mask)].all())
    s = settings
    optimizer = optax.adam(s.learning_rate)

    def to_params(z):
        return learners_lib.params_from_z(population, z)

    def per_round(z, r, key):
        if all_observed:
            return exact_log_likelihood(learner, to_params(z), r)
        return log_likelihood(learner, to_params(z), r, key, round_fn, s.particles)

    def objective(z, r, key):
        ll = per_round(z, r, key)
        return -jnp.sum(jnp.where(r.held_out, 0.0, ll)) + 0.5 * jnp.sum(z**2)

    def es_grad(z, r, key):
        k_dir, k_pf = jax.random.split(key)
        eps = jax.random.normal(k_dir, (s.directions, num_f))
        f = lambda zz: objective(zz, r, k_pf)  # common random numbers: one filter key
        plus = jax.vmap(f)(z + s.sigma * eps)
        minus = jax.vmap(f)(z - s.sigma * eps)
        return ((plus - minus)[:, None] * eps).mean(0) / (2 * s.sigma)

    grad_fn = jax.grad(objective) if all_observed else es_grad

    def run(z0, r, key):
        def step(carry, k):
            z, opt = carry
            g = grad_fn(z, r, k)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            updates, opt = optimizer.update(g, opt, z)
            return (optax.apply_updates(z, updates), opt), None

        (z, _), _ = jax.lax.scan(step, (z0, optimizer.init(z0)), jax.random.split(key, s.steps))
        return z

    def one(r, key):
        k_start, k_run, k_eval = jax.random.split(key, 3)
        starts = 0.5 * jax.random.normal(k_start, (s.restarts, num_f)).at[0].set(0.0)
        zs = jax.vmap(run, (0, None, 0))(starts, r, jax.random.split(k_run, s.restarts))
        objs = jax.vmap(objective, (0, None, None))(zs, r, k_eval)
        objs = jnp.where(jnp.isfinite(objs), objs, jnp.inf)
        z = zs[jnp.argmin(objs)]
        ll = per_round(z, r, k_eval)
        fit_ll = jnp.sum(jnp.where(r.held_out, 0.0, ll))
        held = jnp.sum(jnp.where(r.held_out, ll, 0.0))
        return z, jnp.min(objs), fit_ll, held, jnp.sum(r.held_out & r.mask)

    keys = jax.random.split(key, rounds.outcome.shape[0])
    z, obj, fit_ll, held, n_held = jax.jit(jax.vmap(one))(rounds, keys)
    return Fit(z, jax.vmap(to_params)(z), obj, fit_ll, held, n_held)


def particle_error(learner, params, rounds: Rounds, key, round_fn, particles: int = 64,
                   repeats: int = 8) -> jax.Array:
    """(P,) sd of the summed log-likelihood over ``repeats`` independent particle filters at
    ``params`` (leaves (P,)): the Monte-Carlo error of an outcome-only likelihood."""
    def one(p, r, k):
        lls = jax.vmap(lambda kk: log_likelihood(learner, p, r, kk, round_fn, particles).sum())(
            jax.random.split(k, repeats))
        return jnp.std(lls)

    keys = jax.random.split(key, rounds.outcome.shape[0])
    return jax.jit(jax.vmap(one))(params, rounds, keys)


def fitted_population(population: learners_lib.Population, z) -> learners_lib.Population:
    """The population of the fitted participants (``z``: (P, F)): per field, the median and
    spread of the estimates in the population's own coordinates. MAP estimates shrink toward
    the prior, so the spread is a lower bound of the people's."""
    z = jnp.asarray(z)
    centre, scale = jnp.median(z, 0), jnp.std(z, 0)
    median = learners_lib.params_from_z(population, centre)
    kinds = learners_lib.field_kinds(type(population.median))
    spread = type(population.median)(**{
        n: getattr(population.spread, n) * scale[i] for i, n in enumerate(kinds)})
    return learners_lib.Population(median, spread)


def round_model(config):
    """The analytic round model of ``config`` as ``round_fn(serve, strike_velocity)``."""
    return analytic.RoundModel.from_config(config.sim, config.teach.rounds.max_bounces).outcome


def simulate_participants(config, library, theory: str, per_group: int, key):
    """(true params, :class:`StudyLogs`) of ``4 * per_group`` participants of ``theory`` on
    the config's protocol (the paper's: 5 + 30 + 100 + 50 rounds), drawn from its population."""
    protocol = study_lib.protocol_from_config(config.teach, per_group)
    learner = learners_lib.make_learner(config, protocol.num_rounds, theory)
    simulate = study_lib.make_study(config, library, protocol, learner=learner)
    logs = jax.jit(simulate)(key)
    k_params, _ = jax.random.split(key)  # as simulate draws its participants
    params = learner.sample(k_params, protocol.num_participants)
    return params, logs


def _theory_population(config, theory):
    return learners_lib.population_from_config(config.teach.learner[theory])


def _parameter_rows(theory, population, true_z, fit, logs, strikes: bool) -> list[dict]:
    """Rows (theory, parameter, identifiable, r, n, data) of true-vs-fitted correlations of one
    theory's simulated participants; a field of :data:`INSTRUCTION_FIELDS` over the
    participants who were shown an instruction (``n`` says how many)."""
    rows = []
    instructed = np.asarray(logs.instruction).any(1)
    for j, name in enumerate(type(population.median)._fields):
        if float(getattr(population.spread, name)) == 0:
            continue
        who = instructed if name in INSTRUCTION_FIELDS else np.ones_like(instructed)
        a, b = np.asarray(true_z[who, j]), np.asarray(fit.z[who, j])
        r = float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else math.nan
        rows.append({"theory": theory, "parameter": name,
                     "identifiable": bool(r >= IDENTIFIABLE), "r": round(r, 4),
                     "n": len(a), "data": "strikes" if strikes else "outcomes"})
    return rows


def _simulated(config, library, theory, per_group, strikes, key):
    """(population, true z, logs, rounds) of ``4 * per_group`` simulated participants."""
    population = _theory_population(config, theory)
    params, logs = simulate_participants(config, library, theory, per_group, key)
    rounds = rounds_from_logs(logs, library, int(config.teach.fit.held_out_every), strikes)
    return population, learners_lib.z_from_params(population, params), logs, rounds


def parameter_recovery(config, library, key, per_group: int, strikes: bool = True,
                       settings: FitSettings = DEFAULT_SETTINGS, theories=tuple(THEORIES)):
    """Rows (theory, parameter, identifiable, r, n, data) of true-vs-fitted correlations, and
    the fits ({theory: (true z, Fit)}), each theory fitted to its own simulated participants
    only (:func:`recovery` also fits every other theory to them, for model recovery)."""
    rows, fits = [], {}
    for i, theory in enumerate(theories):
        k_sim, k_fit = jax.random.split(jax.random.fold_in(key, i))
        population, true_z, logs, rounds = _simulated(config, library, theory, per_group,
                                                      strikes, k_sim)
        learner = learners_lib.make_learner(config, logs.outcome.shape[1], theory)
        fit = fit_participants(learner, population, rounds, k_fit, round_model(config), settings)
        fits[theory] = (true_z, fit)
        rows += _parameter_rows(theory, population, true_z, fit, logs, strikes)
    return pd.DataFrame(rows), fits


def compare_theories(config, rounds: Rounds, key, settings: FitSettings = DEFAULT_SETTINGS,
                     theories=tuple(THEORIES)) -> dict:
    """{theory: Fit} of every theory fitted to the same ``rounds``."""
    out = {}
    for i, theory in enumerate(theories):
        learner = learners_lib.make_learner(config, rounds.outcome.shape[-1], theory)
        out[theory] = fit_participants(learner, _theory_population(config, theory), rounds,
                                       jax.random.fold_in(key, i), round_model(config),
                                       settings)
    return out


def recovery(config, library, key, per_group: int, strikes: bool = True,
             settings: FitSettings = DEFAULT_SETTINGS, theories=tuple(THEORIES)):
    """Parameter and model recovery from one simulation per theory: ``4 * per_group``
    participants of each true theory, every theory fitted to them (:func:`compare_theories`).
    -> (parameter rows as :func:`parameter_recovery`'s, from the true theory's fit; model rows
    (true theory, chosen theory, share, n, data), each participant's theory chosen by the
    held-out log-likelihood; the fits {true theory: (true z, {theory: Fit})})."""
    rows, models, fits = [], [], {}
    for i, truth in enumerate(theories):
        k_sim, k_fit = jax.random.split(jax.random.fold_in(key, i))
        population, true_z, logs, rounds = _simulated(config, library, truth, per_group,
                                                      strikes, k_sim)
        fitted = compare_theories(config, rounds, k_fit, settings, theories)
        fits[truth] = (true_z, fitted)
        rows += _parameter_rows(truth, population, true_z, fitted[truth], logs, strikes)
        held = np.stack([np.asarray(fitted[t].held_out_log_lik) for t in theories])
        chosen = np.argmax(held, 0)
        for j, name in enumerate(theories):
            models.append({"true_theory": truth, "chosen_theory": name,
                           "share": round(float(np.mean(chosen == j)), 4), "n": held.shape[1],
                           "data": "strikes" if strikes else "outcomes"})
    return pd.DataFrame(rows), pd.DataFrame(models), fits


def model_recovery(config, library, key, per_group: int, strikes: bool = True,
                   settings: FitSettings = DEFAULT_SETTINGS, theories=tuple(THEORIES)):
    """Rows (true theory, chosen theory, share, n, data): simulate participants of each
    theory, fit every theory, choose per participant by the held-out log-likelihood
    (:func:`recovery`'s model rows)."""
    return recovery(config, library, key, per_group, strikes, settings, theories)[1]


def groups_of(frame: pd.DataFrame, ids) -> np.ndarray:
    """(P,) group index of each participant id."""
    first = frame.groupby("participant", sort=False)["group"].first()
    return np.asarray([GROUPS.index(first[p]) for p in ids], np.int32)


def recovery_tables(config, library, key, strikes_options=(True, False), per_group=None,
                    settings: FitSettings | None = None):
    """(recovery, model_recovery) tables of the config's protocol for both data kinds in
    ``strikes_options`` (True: strikes recorded; False: outcomes only), with
    ``teach.fit.recovery_per_group`` (x 4 groups) simulated participants per theory."""
    per_group = int(config.teach.fit.recovery_per_group) if per_group is None else per_group
    settings = settings_from_config(config.teach.fit) if settings is None else settings
    recov, models = [], []
    for strikes in strikes_options:  # one simulation per theory gives both tables
        rows, model_rows, _ = recovery(config, library, jax.random.fold_in(key, int(strikes)),
                                       per_group, strikes, settings)
        recov.append(rows)
        models.append(model_rows)
    return pd.concat(recov, ignore_index=True), pd.concat(models, ignore_index=True)


def recovery_figure(recovery: pd.DataFrame, model_recovery: pd.DataFrame, path):
    """Left: recovery r per parameter, theory and data kind, with the identifiability line;
    right: the model-recovery confusion matrices (share of simulated participants of each true
    theory for whom each theory predicts the held-out rounds best)."""
    from mjxcoach.io.figures import plt, save_figure  # noqa: PLC0415

    kinds = list(dict.fromkeys(recovery["data"]))
    theories = list(dict.fromkeys(recovery["theory"]))
    fig, axes = plt.subplots(1, len(theories) + len(kinds),
                             figsize=(5 * len(theories) + 2.6 * len(kinds), 4.2),
                             gridspec_kw={"width_ratios": [3] * len(theories) + [1] * len(kinds)})
    for ax, theory in zip(axes, theories):
        part = recovery[recovery["theory"] == theory]
        names = list(dict.fromkeys(part["parameter"]))
        x = np.arange(len(names))
        for j, kind in enumerate(kinds):
            r = part[part["data"] == kind].set_index("parameter").reindex(names)["r"]
            ax.bar(x + (j - (len(kinds) - 1) / 2) * 0.4, r.to_numpy(float), 0.4, label=kind)
        ax.axhline(IDENTIFIABLE, color="k", lw=0.8, ls="--")
        ax.set_xticks(x, names, rotation=70, fontsize=7)
        ax.set_ylim(-0.3, 1)
        ax.set_title(f"{theory}: true vs fitted r")
        ax.legend(fontsize=7)
    for ax, kind in zip(axes[len(theories):], kinds):
        part = model_recovery[model_recovery["data"] == kind]
        ts = list(dict.fromkeys(part["true_theory"]))
        m = np.array([[float(part[(part["true_theory"] == a) & (part["chosen_theory"] == b)]
                             ["share"].sum()) for b in ts] for a in ts])
        ax.imshow(m, vmin=0, vmax=1, cmap="Blues")
        for (i, j), v in np.ndenumerate(m):
            ax.text(j, i, f"{v:.0%}", ha="center", va="center",
                    color="w" if v > 0.6 else "k")
        ax.set_xticks(range(len(ts)), ts, fontsize=7)
        ax.set_yticks(range(len(ts)), ts, fontsize=7)
        ax.set_xlabel("chosen")
        ax.set_ylabel("true")
        ax.set_title(f"model recovery, {kind}", fontsize=9)
    return save_figure(fig, path)
