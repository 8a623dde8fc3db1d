"""How hard the simulated task is, and where the simulated study sits at its ceiling.

A study's answer means little when the task is at the ceiling: when most strikes score, the
groups cannot differ by much, and when every skill is mastered Table I counts the skills, not
the learning. The study report therefore gives:

* :func:`random_strike_success`: the share of random strikes (angle uniform within
  ``RANDOM_SPREAD`` of +x, the direction from the learner's end toward the robot's; speed
  uniform in ``RANDOM_SPEED``) that score on random serves, in the analytic round model;
* :func:`no_learning_success`: the success of the default learner population with every
  learning rate switched off (what practice and teaching add is measured above this). The
  study stage takes it from the power sweep's own compiled program instead
  (``power.run_sweep``'s ``no_learning_key``: one chunk of its studies, the same people with
  their :data:`NO_LEARNING` fields set to ``study.LEARNING_OFF``), compiling nothing more;
* :func:`ceiling`: from a simulated study's logs, skills mastered against the arms there are,
  and how many of its training rounds Play-to-Coach played before Algorithm 1 ran out of skills
  (rounds it did not play confound the bandit factor with less training).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.sim import analytic
from mjxcoach.teach import curricula, learners, study
from mjxcoach.teach.config import GROUPS

RANDOM_SPREAD = math.radians(80.0)  # rad either side of +x
RANDOM_SPEED = (0.8, 2.0)  # m/s
SATURATED = 0.9  # mean mastered / arms at or above which mastery counts as saturated
EARLY_END = 0.95  # mean share of training rounds played below which training ended early
# the learning of each theory, switched off for no_learning_success (tiny, not 0: the unit
# fields' medians must stay inside (0, 1))
NO_LEARNING = {"strategy": ("learning_rate", "imitation", "trust_gain", "trust_loss"),
               "motor": ("practice_rate", "value_rate", "trust_gain", "trust_loss")}


def random_strike_success(config, key, n: int = 8192) -> float:
    """Share of ``n`` random strikes on random serves that score (analytic round model)."""
    table = analytic.RoundModel.from_config(config.sim, config.teach.rounds.max_bounces)
    return float(_random_strikes(table, curricula.serve_range(config.sim), key, n))


@functools.partial(jax.jit, static_argnums=(0, 1, 3))  # one program, not an eager op per step
def _random_strikes(table, serves, key, n: int) -> jax.Array:
    k_serve, k_angle, k_speed = jax.random.split(key, 3)
    serve = jax.vmap(lambda k: curricula.random_serve(k, serves))(jax.random.split(k_serve, n))
    angle = jax.random.uniform(k_angle, (n,), minval=-RANDOM_SPREAD, maxval=RANDOM_SPREAD)
    speed = jax.random.uniform(k_speed, (n,), minval=RANDOM_SPEED[0], maxval=RANDOM_SPEED[1])
    velocity = speed[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    scored = jax.vmap(table.outcome)(serve, velocity)
    return jnp.mean(scored)


def no_learning_success(config, library, theory: str, key, replications: int = 4) -> float:
    """Mean success over every played round of ``replications`` simulated studies whose
    ``theory`` learners keep their initial skill (:data:`NO_LEARNING` fields near 0)."""
    protocol = study.protocol_from_config(config.teach)
    learner = learners.make_learner(config, protocol.num_rounds, theory)
    population = learners.population_from_config(config.teach.learner[theory])
    frozen = population.median._replace(**{f: jnp.float32(study.LEARNING_OFF)
                                              for f in NO_LEARNING[theory]})
    simulate = study.make_study(config, library, protocol, learner=learner)
    logs = jax.jit(jax.vmap(lambda k: simulate(k, learner_population=population._replace(
        median=frozen))))(jax.random.split(key, replications))
    played = np.asarray(logs.played, bool)
    return float(np.asarray(logs.outcome, float)[played].mean())


def ceiling(logs: study.StudyLogs, training_rounds: int, num_skills: int,
            num_bins: int) -> dict:
    """Per group (``GROUPS``): mean skills (or bins) mastered, the arms it could master and
    the mean training rounds played (``num_skills`` arms in the skill groups, ``num_bins`` in
    Partition, none in Random); plus ``saturated`` and ``ended_early``, the groups where
    mastery saturates (>= ``SATURATED`` of the arms) and where training ended early (below
    ``EARLY_END`` of its rounds played)."""
    group = np.asarray(logs.group)
    mastered = np.asarray(logs.mastered).sum(-1)
    stage = np.asarray(logs.stage)
    played = np.asarray(logs.played)[:, stage == 2].sum(-1)
    out = {"groups": {}, "saturated": [], "ended_early": []}
    for g, name in enumerate(GROUPS):
        decomposition, _ = curricula.FACTORS[name]
        available = 0 if name == "random" else num_skills if decomposition else num_bins
        row = {"mastered": float(mastered[group == g].mean()), "arms": available,
               "training_played": float(played[group == g].mean()),
               "training_rounds": int(training_rounds)}
        out["groups"][name] = row
        if available and row["mastered"] >= SATURATED * available:
            out["saturated"].append(name)
        if row["training_played"] < EARLY_END * training_rounds:
            out["ended_early"].append(name)
    return out


def _shifted(population: learners.Population, name: str, kind: str, direction: int):
    """``population`` with the median of ``name`` moved one step: x2 or /2 for a positive
    field, the odds x2 or /2 for a unit one, +- its spread (0.1 rad where 0) for a normal one."""
    centre = getattr(population.median, name)
    if kind == "positive":
        value = centre * 2.0 ** direction
    elif kind == "unit":
        odds = centre / (1 - centre) * 2.0 ** direction
        value = odds / (1 + odds)
    else:
        spread = getattr(population.spread, name)
        value = centre + direction * jnp.where(spread > 0, spread, 0.1)
    return population._replace(median=population.median._replace(**{name: value}))


def parameter_sensitivity(config, library, theory: str, key, replications: int = 50):
    """Rows (theory, parameter, direction, median, decomposition, decomposition_lo,
    decomposition_hi, success, replications): the study's expected decomposition effect on the
    improvement (with its 95 % interval over ``replications`` studies of the protocol) and the
    mean success, with each field's median moved down and up one step (:func:`_shifted`), and
    at the defaults (parameter ``-``). One compiled call over every shifted population."""
    import pandas as pd  # noqa: PLC0415

    from mjxcoach.teach import stats  # noqa: PLC0415

    protocol = study.protocol_from_config(config.teach)
    learner = learners.make_learner(config, protocol.num_rounds, theory)
    base = learners.population_from_config(config.teach.learner[theory])
    kinds = learners.field_kinds(type(base.median))
    variants = [("-", 0, base)] + [(n, d, _shifted(base, n, k, d))
                                   for n, k in kinds.items() for d in (-1, 1)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *(v[2] for v in variants))
    simulate = study.make_study(config, library, protocol, learner=learner)
    keys = jax.random.split(key, replications)

    def one(population, k):
        logs = simulate(k, learner_population=population)
        out = study.outcomes(logs)
        played = logs.played
        return (out.improvement.reshape(4, -1),
                jnp.sum(logs.outcome * played) / jnp.maximum(played.sum(), 1))

    improvement, success = jax.jit(jax.vmap(jax.vmap(one, (None, 0)), (0, None)))(stacked, keys)
    effect = stats.anova_2x2_batch(np.asarray(improvement))["difference"][..., 0]  # (V, R)
    rows = []
    for i, (name, direction, population) in enumerate(variants):
        mean, sd = float(effect[i].mean()), float(effect[i].std(ddof=1))
        half = 1.96 * sd / np.sqrt(replications)
        rows.append({"theory": theory, "parameter": name, "direction": direction,
                     "median": float(getattr(population.median, name)) if name != "-" else
                     np.nan, "decomposition": mean, "decomposition_lo": mean - half,
                     "decomposition_hi": mean + half, "success": float(success[i].mean()),
                     "replications": replications})
    return pd.DataFrame(rows)
