"""Simulated learners: the person who repels the served puck (the paper's (pi_l, U)).

A learner is three pure functions (optax style), with the participant's parameters inside the
state so that everything vmaps over participants::

    learner = make_learner(spec, serves, kernel_grid=5, total_rounds=185)
    state = learner.init(params, key)
    strike = learner.act(state, serve, instruction, key)          # the learner's pi_l
    state = learner.update(state, serve, strike, outcome, instruction)   # its U

The model (a plausible novice; the default population in ``teach.learner``):

* **What it controls.** It always intercepts the puck on the hitting line and chooses the strike:
  the direction ``angle`` (radians from +x) and ``speed`` of the puck it sends off, i.e. the
  velocity part of the hitting state s_h. Where the puck is when struck follows from the serve.
* **Its policy** is a mean strike per serve, a normalised Gaussian-kernel regression over
  ``G = kernel_grid**2`` centres on the (|vx|, vy) serve range scaled to [0, 1]^2; the kernel
  width ``generalisation`` sets how far practice on one serve carries over to others.
* **Initially** the mean angle at each centre mixes "aim at the goal" and "send it back the way
  it came" by ``naivety`` (novices return the puck along its path, which only works for central
  serves), plus a personal ``bias``; the speed is ``preferred_speed``.
* **Acting.** With an instruction (the red arrow: the skill's s_h shown, with its family and
  expected path) the learner chooses to follow it with probability ``trust``; following, it
  executes the skill from its own contact point (the skill's family and speed re-aimed there,
  ``skills.library.learner_hitting_states``: an instruction followed without noise scores) and
  its mean moves toward that strike by ``trust``; deliberate exploration (sd
  ``exploration``, raised by frustration, reduced by ``1 - trust`` when following an
  instruction) and motor noise (sd ``motor_noise``, scaled by the incoming puck speed and
  growing by ``fatigue`` over the session) are added to the angle; the speed gets log-normal
  noise ``speed_noise``.
* **Learning** (``update``): after a success the mean moves toward the executed strike by
  ``learning_rate`` times the kernel weight of the serve (reinforcing what worked, generalised
  by the kernel); when an instruction is shown the mean also moves toward it by ``imitation *
  trust`` (success or not); following the arrow (``act`` follows with probability ``trust``
  and says so in ``Strike.followed``) raises trust after a success (``trust_gain``) and lowers
  it after a failure (``trust_loss``); a round played its own way leaves trust as it was.
  Failures raise a frustration level that widens exploration (``frustration``), successes
  halve it.

Populations. :func:`sample_params` draws participants from the ``teach.learner`` config;
:class:`Population` holds the same ``(median, spread)`` as arrays (traced, vmappable: a batch of
candidate populations in one call) for :func:`sample_population`. The default is the hand-set
novice above; ``--set teach.learner=paper_calibrated`` changes its ``learning_rate`` (0.35 ->
0.3) and ``generalisation`` (0.25 -> 0.18) medians, found by ``mjxcoach.teach.calibration`` so
that the simulated study's expected eta^2 was closest to the paper's: it is fitted to the
paper's outcome statistics, so a comparison with the paper made with it is no evidence for the
model (``mjxcoach.teach.compare``). How it was obtained, and the sensitivities measured then
(before the mid-table goal and the re-aimed instructions), are in ``teach.config`` next to
``NAMED`` and in ``benchmarks/results/cpu/calibration.json``.

What it can express of the paper's findings: skill decomposition helps (instructions point the
learner at strikes that work, and cut wasted exploration); a bandit over serve bins without
instruction helps little (choosing the serve does not tell the learner what to do); ZPDES over
skills masters more skills than Partition (Table I); learners who stop trusting the arrow or
whose practice does not generalise to the evaluation serves; fatigue (the two excluded
participants). What it cannot: workload, usability or trust *questionnaire* answers (NASA-TLX,
SUS, MDMT are not simulated); the learner's preference for its own way of hitting beyond the
bias and trust dynamics; timing/interception failures (it never misses the puck); learning the
motor skill itself (motor noise only grows with fatigue); rests between stages.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.sim import analytic
from mjxcoach.teach.config import LEARNER_FIELDS


class LearnerParams(NamedTuple):
    motor_noise: jax.Array
    speed_noise: jax.Array
    learning_rate: jax.Array
    generalisation: jax.Array
    trust: jax.Array
    trust_gain: jax.Array
    trust_loss: jax.Array
    imitation: jax.Array
    exploration: jax.Array
    frustration: jax.Array
    fatigue: jax.Array
    naivety: jax.Array
    bias: jax.Array
    preferred_speed: jax.Array


assert tuple(LearnerParams._fields) == tuple(LEARNER_FIELDS), "keep in step with the config"


class LearnerState(NamedTuple):
    params: LearnerParams
    preference: jax.Array  # (G, S) strategy logits at each kernel centre
    offset: jax.Array  # (G, S) angle offset from each strategy's geometric angle
    log_speed: jax.Array  # (G,) mean log strike speed
    trust: jax.Array  # () current trust in the instruction
    frustration: jax.Array  # () in [0, 1)
    rounds: jax.Array  # () int32 rounds played


class Strike(NamedTuple):
    angle: jax.Array  # () rad from +x
    speed: jax.Array  # () m/s
    followed: Any = False  # () bool: the learner followed the shown instruction

    @property
    def velocity(self) -> jax.Array:
        return self.speed * jnp.stack([jnp.cos(self.angle), jnp.sin(self.angle)], -1)


class Instruction(NamedTuple):
    shown: jax.Array  # () bool
    hitting_state: jax.Array  # (4,) s_h = x, y, vx, vy (ignored when not shown)
    # () int32: the skill's shot family (skills.library.FAMILIES); -1: unknown, taken as the
    # family whose angle is nearest the arrow's
    family: jax.Array = -1


class Learner(NamedTuple):
    init: Any
    act: Any
    update: Any


class Population(NamedTuple):
    """A learner population as arrays: ``(median, spread)`` of every field, like ``teach.learner``.

    Each leaf is ``()`` for one population or ``(C,)`` for a batch of candidates; leaves may be
    traced, so a whole study vmaps over populations (``mjxcoach.teach.calibration``).
    """

    median: LearnerParams
    spread: LearnerParams


def population_from_config(population) -> Population:
    """The ``teach.learner`` config (``(median, spread)`` per field) as float32 scalars."""
    pairs = {name: tuple(float(v) for v in population[name]) for name in LEARNER_FIELDS}
    return Population(*(LearnerParams(**{n: jnp.float32(p[i]) for n, p in pairs.items()})
                        for i in (0, 1)))


def _logit(p):
    return jnp.log(p / (1 - p))


def sample_population(key, population: Population, n: int) -> LearnerParams:
    """``n`` participants' parameters from ``population`` (scalar leaves; may be traced).

    Draws as described in ``mjxcoach.teach.config``; the same key gives the same standard
    normals whatever the medians, so populations compared with one key share their people.
    """
    keys = jax.random.split(key, len(LEARNER_FIELDS))
    out = {}
    for k, (name, kind) in zip(keys, LEARNER_FIELDS.items()):
        centre, spread = getattr(population.median, name), getattr(population.spread, name)
        z = jax.random.normal(k, (n,))
        if kind == "positive":
            out[name] = centre * jnp.exp(spread * z)
        elif kind == "unit":
            out[name] = jax.nn.sigmoid(_logit(centre) + spread * z)
        else:
            out[name] = centre + spread * z
    return LearnerParams(**out)


def sample_params(key, population, n: int) -> LearnerParams:
    """``n`` participants' parameters from ``population``: the ``teach.learner`` config, or
    anything indexed by field name giving ``(median, spread)`` (numbers, or arrays that may be
    traced). Python numbers are used as such (the logit of a unit median in float64)."""
    pairs = {name: tuple(v if isinstance(v, jax.Array) else float(v) for v in population[name])
             for name in LEARNER_FIELDS}
    medians, spreads = (LearnerParams(**{n_: p[i] for n_, p in pairs.items()}) for i in (0, 1))
    return sample_population(key, Population(medians, spreads), n)


def normalised_serve(serve, serves) -> jax.Array:
    (lo, hi), (ylo, yhi) = serves.speed_x, serves.vy
    return jnp.stack([(-serve[..., 0] - lo) / (hi - lo),
                      (serve[..., 1] - ylo) / max(yhi - ylo, 1e-9)], -1)


STRATEGIES = analytic.FAMILIES  # the shot families: direct, bank off the +y / -y rim
DIRECT_PREFERENCE = 2.0  # initial logit of "direct" over the banks: novices rarely bank
FAILURE_AVERSION = 0.3  # a failure lowers the used strategy's logit by this x learning_rate
# (..., S) geometric strike angles of the strategies from a position to the goal centre
strategy_angles = analytic.family_angles


def make_learner(spec: analytic.TableSpec, serves, kernel_grid: int = 5,
                 total_rounds: int = 185) -> Learner:
    """The novice learner above on table ``spec`` and serve range ``serves`` (static sizes)."""
    g = (np.arange(kernel_grid) + 0.5) / kernel_grid
    centres = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
    (lo, hi), (ylo, yhi) = serves.speed_x, serves.vy
    centre_serves = np.stack([-(lo + (hi - lo) * centres[:, 0]),
                              ylo + (yhi - ylo) * centres[:, 1]], -1)
    hits = jax.vmap(analytic.serve_to_hit, (None, 0))(spec, jnp.asarray(centre_serves))
    ideal = strategy_angles(spec, hits.position)  # (G, S)
    aim_back = jnp.arctan2(-hits.velocity[:, 1], -hits.velocity[:, 0])  # back along its path
    elastic = spec._replace(restitution=1.0)  # novices bank as if the rim were elastic
    naive_bank = jnp.stack([analytic.bank_angle(elastic, hits.position, 1.0),
                            analytic.bank_angle(elastic, hits.position, -1.0)], -1)
    ref_speed = float(np.mean(np.linalg.norm(centre_serves, axis=-1)))
    centres = jnp.asarray(centres)
    num_strategies = len(STRATEGIES)

    def kernel(state, serve):
        d2 = jnp.sum((normalised_serve(serve, serves) - centres) ** 2, -1)
        phi = jnp.exp(-0.5 * d2 / state.params.generalisation**2)
        return phi, phi / jnp.maximum(phi.sum(), 1e-12)

    def instructed(instruction, angles):
        """(angle, log speed, strategy) of the instructed strike from the learner's own contact
        point: the skill's family and speed re-aimed from there (``skills.library``'s
        ``learner_hitting_states``), so a learner who follows it exactly scores."""
        v = instruction.hitting_state[2:4]
        arrow = jnp.arctan2(v[1], v[0])
        family = jnp.asarray(instruction.family, jnp.int32)
        strategy = jnp.where(family >= 0, family, jnp.argmin(jnp.abs(angles - arrow)))
        return angles[strategy], jnp.log(jnp.maximum(jnp.linalg.norm(v), 1e-3)), strategy

    def init(params: LearnerParams, key) -> LearnerState:
        del key  # the initial policy is fixed by the parameters
        direct = params.naivety * (aim_back - ideal[:, 0])
        offset = jnp.concatenate([direct[:, None], naive_bank - ideal[:, 1:]], -1) + params.bias
        preference = jnp.zeros((centres.shape[0], num_strategies)).at[:, 0].set(
            DIRECT_PREFERENCE)
        log_speed = jnp.full(centres.shape[0], jnp.log(params.preferred_speed))
        return LearnerState(params, preference, offset, log_speed, params.trust, jnp.zeros(()),
                            jnp.zeros((), jnp.int32))

    def act(state: LearnerState, serve, instruction: Instruction, key) -> Strike:
        p = state.params
        _, w = kernel(state, serve)
        angles = strategy_angles(spec, analytic.serve_to_hit(spec, serve).position)
        i_angle, i_log_speed, i_strategy = instructed(instruction, angles)
        k_follow, k_strategy, k_angle, k_speed = jax.random.split(key, 4)
        follow = instruction.shown & (jax.random.uniform(k_follow) < state.trust)
        own = jax.random.categorical(k_strategy, w @ state.preference)
        strategy = jnp.where(follow, i_strategy, own)
        angle = angles[strategy] + w @ state.offset[:, strategy]
        log_speed = w @ state.log_speed
        pull = jnp.where(follow, state.trust, 0.0)
        angle = angle + pull * (i_angle - angle)
        log_speed = log_speed + pull * (i_log_speed - log_speed)
        fatigue = 1.0 + p.fatigue * state.rounds / total_rounds
        motor = p.motor_noise * fatigue * jnp.linalg.norm(serve) / ref_speed
        explore = p.exploration * (1.0 + 2.0 * state.frustration) * (1.0 - pull)
        angle = angle + jnp.sqrt(motor**2 + explore**2) * jax.random.normal(k_angle)
        speed = jnp.exp(log_speed + p.speed_noise * jax.random.normal(k_speed))
        return Strike(jnp.clip(angle, -1.45, 1.45), speed, follow)

    def update(state: LearnerState, serve, strike: Strike, outcome,
               instruction: Instruction) -> LearnerState:
        p = state.params
        phi, w = kernel(state, serve)
        angles = strategy_angles(spec, analytic.serve_to_hit(spec, serve).position)
        success = jnp.asarray(outcome, jnp.float32)
        shown = jnp.asarray(instruction.shown, jnp.float32)
        i_angle, i_log_speed, i_strategy = instructed(instruction, angles)
        used = jnp.argmin(jnp.abs(angles - strike.angle))  # the strategy the strike was
        one_hot = jax.nn.one_hot(used, num_strategies)
        i_hot = jax.nn.one_hot(i_strategy, num_strategies)
        step = p.learning_rate * phi
        copy = p.imitation * state.trust * shown * phi
        reinforce = success - (1 - success) * FAILURE_AVERSION
        preference = (state.preference + (step * reinforce)[:, None] * one_hot
                      + copy[:, None] * i_hot)
        offset_now = w @ state.offset  # (S,)
        target = strike.angle - angles[used]
        i_target = i_angle - angles[i_strategy]
        offset = (state.offset + (step * success)[:, None] * one_hot * (target - offset_now[used])
                  + copy[:, None] * i_hot * (i_target - offset_now[i_strategy]))
        mu_log_speed = w @ state.log_speed
        log_speed = (state.log_speed + step * success * (jnp.log(strike.speed) - mu_log_speed)
                     + copy * (i_log_speed - mu_log_speed))
        followed = shown * jnp.asarray(strike.followed, jnp.float32)
        trust = state.trust + followed * (success * p.trust_gain * (1 - state.trust)
                                          - (1 - success) * p.trust_loss * state.trust)
        frustration = jnp.where(success > 0, 0.5 * state.frustration,
                                state.frustration + p.frustration * (1 - state.frustration))
        return LearnerState(p, preference, offset, log_speed, trust, frustration,
                            state.rounds + 1)

    return Learner(init, act, update)
