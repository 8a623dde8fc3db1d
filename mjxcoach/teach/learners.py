"""Simulated learners: the person who repels the served puck (the paper's (pi_l, U)).

A learner is pure functions (optax style) over a parameter pytree, with the participant's
parameters inside the state so that everything vmaps over participants::

    learner = make_learner(config, total_rounds=185)    # the theory teach.learner.model names
    params = learner.sample(key, 28)                     # 28 participants from its population
    state = learner.init(params_of_one, key)
    strike = learner.act(state, serve, instruction, key)                 # the learner's pi_l
    state = learner.update(state, serve, strike, outcome, instruction)   # its U

Any :class:`Learner` with these four functions can be studied: ``study.make_study(config,
library, learner=my_learner)``; its ``sample(key, n, population=None)`` returns ``n``
participants' parameters (any pytree with a leading ``(n,)`` axis) and ``act`` returns a
:class:`Strike`. Two theories ship (``THEORIES``; ``--set teach.learner.model=NAME``); they
differ in *what* practice and instruction change, so that a conclusion that holds under both
is not an artefact of one mechanism.

Both intercept the puck on the hitting line and choose the strike: the direction ``angle``
(radians from +x) and ``speed`` of the puck sent off, i.e. the velocity part of the hitting
state s_h; where the puck is when struck follows from the serve. Both follow a shown
instruction (the red arrow: the skill's s_h, its family and expected path) with probability
``trust``, and then execute the skill from their own contact point (the skill's family and
speed re-aimed there, ``skills.library.learner_hitting_states``, so an instruction followed
without noise scores); trust rises after a followed instruction succeeds (``trust_gain``) and
falls after it fails (``trust_loss``), and a round played its own way leaves it as it was.

``strategy`` -- learning *what* to do (:func:`make_strategy_learner`). The execution noise is
fixed (it only grows with fatigue); what changes is the learner's policy: a mean strike per
serve, a normalised Gaussian-kernel regression over ``G = kernel_grid**2`` centres on the
(|vx|, vy) serve range scaled to [0, 1]^2, over the three shot families (strategy logits and
an angle offset per family). Initially the direct shot mixes "aim at the goal" and "send it
back the way it came" by ``naivety`` (novices return the puck along its path, which only works
for central serves), banks are aimed as if the rim were elastic, and the speed is
``preferred_speed``. After a success the mean moves toward the executed strike by
``learning_rate`` times the kernel weight of the serve (``generalisation`` is the kernel
width: how far practice on one serve carries to others); a shown instruction also moves the
mean toward it by ``imitation * trust``; a followed instruction pulls the strike toward it by
``trust`` and cuts deliberate exploration (sd ``exploration``, widened by ``frustration``
after failures). Motor noise (sd ``motor_noise`` at the reference serve speed, scaled by the
incoming puck speed, growing by ``fatigue`` over the session) and log-normal speed noise
(``speed_noise``) are added. It never misses the puck.

``motor`` -- learning *how* to do it (:func:`make_motor_learner`). The learner knows where the
goal is and aims each family at its centre (no strategy to discover), but executes badly at
first, as a novice striking with the non-dominant hand does, and its execution improves with
practice following the power law of practice (Newell & Rosenbloom 1981: performance improves
as a power of the number of trials): after ``n`` effective trials of a family its angular sd is
``angle_sd_floor + (angle_sd - angle_sd_floor) (1 + n)^-practice_rate`` (scaled by the incoming
puck speed), its speed log-sd falls the same way from ``speed_sd`` to ``speed_sd_floor``, its
constant aiming error ``bias`` shrinks by ``(1 + n)^-practice_rate``, and it misses the
interception with probability ``miss (1 + rounds)^-practice_rate`` (timing is practised by every
round). A trial counts fully for the family executed and ``transfer`` for the others
(specificity of practice). Playing its own way, it picks a family by a softmax over its running
success estimates (``value_rate``; it starts preferring the direct shot) at the speed
``preferred_speed``; an instruction changes which family and speed it practises, not how well
it executes them.

Priors (both theories; medians, with the spread of each field in ``teach.config``). None is
fitted to the paper's outcome statistics (the improvement, its ANOVA, Table I); the reasoning:

* angular execution noise: a direct shot from the hitting line scores within about +-0.3 rad
  of the goal centre's direction on the mid-table goal; a novice striking a moving puck with
  the non-dominant hand who aims right should score about half of its first rounds, so the
  motor learner's initial sd is 0.3 rad (``angle_sd``), falling toward 0.06 rad
  (``angle_sd_floor``, a few degrees, as practised aimed strikes); the strategy learner's
  fixed ``motor_noise`` is 0.05 rad, since its early failures come from aiming wrong.
* speed noise: log-sd 0.1 (strategy) / 0.25 falling to 0.1 (motor): speed matters little for a
  goal that is reached well within the time limit, so it is a weak assumption either way.
* learning: the power-law exponent of practice is typically 0.2-0.6 across perceptual-motor
  tasks (Newell & Rosenbloom 1981); ``practice_rate`` 0.4. ``learning_rate`` 0.35 of the
  strategy learner moves its mean a third of the way to a strike that worked.
* transfer between families 0.3: practice is specific, but much of it (reading the puck,
  placing the mallet) is shared.
* trust 0.8 at first (participants were told the robot would teach them), + 10 % of the gap
  after a followed arrow works, - 5 % after it fails.
* misses 0.1 at first: novices intercept a puck served at 0.5-0.85 m/s most of the time.

What the theories can express of the paper's findings: that instructions point the learner at
strikes that work (strategy) or concentrate practice on what is shown (motor); that a bandit
over serves without instruction does not tell the learner what to do; that ZPDES over skills
masters more skills than Partition (Table I); learners who stop trusting the arrow; fatigue
(strategy). What they cannot: workload, usability or trust *questionnaire* answers (NASA-TLX,
SUS, MDMT are not simulated); rests between stages; a learner that learns both what and how
(a user learner can, through ``make_study(..., learner=...)``).

Populations. :func:`sample_population` draws participants from a :class:`Population` (the
``(median, spread)`` of every field as arrays: traced, vmappable, a batch of candidate
populations in one call); ``Learner.sample(key, n)`` draws from the config's population, the
``teach.learner.<model>`` section. ``--set teach.learner.strategy=fitted_to_paper`` replaces
two medians of the strategy population by values fitted to the paper's own eta^2
(``mjxcoach.teach.calibration``): a comparison with the paper made with it is no evidence for
the model (``mjxcoach.teach.compare``).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from mjxcoach.sim import analytic
from mjxcoach.teach.config import MOTOR_FIELDS, STRATEGY_FIELDS, THEORIES

if TYPE_CHECKING:  # for annotations only
    from mjxcoach.teach import curricula


class StrategyParams(NamedTuple):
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
    miss: jax.Array
    copying: jax.Array
    reading_noise: jax.Array


assert tuple(StrategyParams._fields) == tuple(STRATEGY_FIELDS), "keep in step with the config"


class StrategyState(NamedTuple):
    params: StrategyParams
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
    missed: Any = False  # () bool: it missed the puck (the round fails whatever the strike)
    family: Any = -1  # () int32: the shot family it meant (index in STRATEGIES); -1 unknown

    @property
    def velocity(self) -> jax.Array:
        return jnp.asarray(self.speed)[..., None] * jnp.stack(
            [jnp.cos(self.angle), jnp.sin(self.angle)], -1)


class Instruction(NamedTuple):
    shown: jax.Array  # () bool
    hitting_state: jax.Array  # (4,) s_h = x, y, vx, vy (ignored when not shown)
    # () int32: the skill's shot family (skills.library.FAMILIES); -1: unknown, taken as the
    # family whose angle is nearest the arrow's
    family: jax.Array = -1


class Learner(NamedTuple):
    """``init(params, key) -> state``, ``act(state, serve, instruction, key) -> Strike``,
    ``update(state, serve, strike, outcome, instruction) -> state`` and ``sample(key, n,
    population=None) -> params`` (leading axis ``n``; ``population`` a traced
    :class:`Population` of the learner's fields, or None for its own).

    ``log_prob(state, serve, instruction, strike) -> ()`` (optional): the log-probability of
    an observed strike under ``act`` -- ``log P(missed)`` for a miss, else ``log P(hit)`` plus
    the log-density of its angle (censored at the clip) and speed. ``update`` must then read
    only what a recording shows (the strike's angle and speed, whether it missed, the outcome
    and the instruction), never the latent ``followed``/``family`` of :class:`Strike`, so that
    the state follows the data and ``mjxcoach.teach.fit`` computes the exact likelihood."""

    init: Any
    act: Any
    update: Any
    sample: Any = None
    log_prob: Any = None


class Population(NamedTuple):
    """A learner population as arrays: ``(median, spread)`` of every field of one theory (two
    params NamedTuples, e.g. :class:`StrategyParams`), like the ``teach.learner.<model>`` config.

    Each leaf is ``()`` for one population or ``(C,)`` for a batch of candidates; leaves may be
    traced, so a whole study vmaps over populations (``mjxcoach.teach.calibration``).
    """

    median: Any
    spread: Any


def _theory_of(params_type) -> dict:
    for fields in THEORIES.values():
        if tuple(fields) == tuple(params_type._fields):
            return fields
    raise TypeError(f"{params_type.__name__} is not the parameters of a shipped theory")


def population_from_config(section, params_type=None) -> Population:
    """A ``teach.learner.<model>`` config section (``(median, spread)`` per field) as float32
    scalars; ``params_type`` defaults to the theory whose fields the section has."""
    params_type = params_type or _params_type_of(section)
    pairs = {name: tuple(float(v) for v in section[name]) for name in params_type._fields}
    return Population(*(params_type(**{n: jnp.float32(p[i]) for n, p in pairs.items()})
                        for i in (0, 1)))


def _params_type_of(section):
    names = set(section.keys()) if hasattr(section, "keys") else set(section)
    for params_type in (StrategyParams, MotorParams):
        if set(params_type._fields) <= names:
            return params_type
    raise ValueError(f"not a learner population: fields {sorted(names)}; expected those of "
                     f"{', '.join(THEORIES)}")


def _logit(p):
    return jnp.log(p / (1 - p))


def field_kinds(params_type) -> dict:
    """field -> "positive" | "unit" | "normal" of a shipped theory's params type."""
    return _theory_of(params_type)


def params_from_z(population: Population, z):
    """Parameters at standard-normal coordinates ``z`` (..., F) of ``population``: a positive
    field is ``median * exp(spread * z)``, a unit one ``sigmoid(logit(median) + spread * z)``,
    a normal one ``median + spread * z`` (``teach.config``). ``z ~ N(0, I)`` draws a
    participant; ``mjxcoach.teach.fit`` fits in these coordinates."""
    params_type = type(population.median)
    z = jnp.asarray(z)
    out = {}
    for i, (name, kind) in enumerate(_theory_of(params_type).items()):
        centre, spread = getattr(population.median, name), getattr(population.spread, name)
        zi = z[..., i]
        if kind == "positive":
            out[name] = centre * jnp.exp(spread * zi)
        elif kind == "unit":
            out[name] = jax.nn.sigmoid(_logit(centre) + spread * zi)
        else:
            out[name] = centre + spread * zi
    return params_type(**out)


def z_from_params(population: Population, params) -> jax.Array:
    """(..., F) the coordinates of ``params`` in ``population`` (inverse of
    :func:`params_from_z`; 0 for a field of spread 0)."""
    cols = []
    for name, kind in _theory_of(type(population.median)).items():
        centre, spread = getattr(population.median, name), getattr(population.spread, name)
        value = jnp.asarray(getattr(params, name))
        if kind == "positive":
            u = jnp.log(value) - jnp.log(centre)
        elif kind == "unit":
            v = jnp.clip(value, 1e-7, 1 - 1e-7)
            u = _logit(v) - _logit(centre)
        else:
            u = value - centre
        cols.append(jnp.where(spread > 0, u / jnp.where(spread > 0, spread, 1.0), 0.0))
    return jnp.stack(cols, -1)


def sample_population(key, population: Population, n: int):
    """``n`` participants' parameters from ``population`` (scalar leaves; may be traced).

    Draws as described in ``mjxcoach.teach.config``; the same key gives the same standard
    normals whatever the medians, so populations compared with one key share their people.
    """
    fields = _theory_of(type(population.median))
    keys = jax.random.split(key, len(fields))
    z = jnp.stack([jax.random.normal(k, (n,)) for k in keys], -1)
    return params_from_z(population, z)


def sample_params(key, population, n: int, params_type=None):
    """``n`` participants' parameters from ``population``: a ``teach.learner.<model>`` config
    section, or anything indexed by field name giving ``(median, spread)`` (numbers, or arrays
    that may be traced). Python numbers are used as such (the logit of a unit median in
    float64)."""
    params_type = params_type or _params_type_of(population)
    pairs = {name: tuple(v if isinstance(v, jax.Array) else float(v) for v in population[name])
             for name in params_type._fields}
    medians, spreads = (params_type(**{n_: p[i] for n_, p in pairs.items()}) for i in (0, 1))
    return sample_population(key, Population(medians, spreads), n)


def _sampler(population, params_type):
    """``sample(key, n, population=None)`` drawing from the config section ``population``."""

    def sample(key, n: int, override: Population | None = None):
        if override is None:
            return sample_params(key, population, n, params_type)
        return sample_population(key, override, n)

    return sample


def normalised_serve(serve, serves) -> jax.Array:
    (lo, hi), (ylo, yhi) = serves.speed_x, serves.vy
    return jnp.stack([(-serve[..., 0] - lo) / (hi - lo),
                      (serve[..., 1] - ylo) / max(yhi - ylo, 1e-9)], -1)


STRATEGIES = analytic.FAMILIES  # the shot families: direct, bank off the +y / -y rim
DIRECT_PREFERENCE = 2.0  # initial logit of "direct" over the banks: novices rarely bank
FAILURE_AVERSION = 0.3  # a failure lowers the used strategy's logit by this x learning_rate
# (..., S) geometric strike angles of the strategies from a position to the goal centre
strategy_angles = analytic.family_angles


ANGLE_CLIP = 1.45  # rad: strikes are clipped to +-ANGLE_CLIP from +x (toward the goal end)


def _instructed(table: analytic.RoundModel, instruction: Instruction, position, copying,
                angles):
    """(angle, log speed, family) of the instruction as read off the picture from the
    learner's own contact point ``position``: the drawn family played from there, or the
    arrow's direction copied, mixed by ``copying`` (``sim.analytic.picture_angle``), at the
    arrow's speed. ``angles``: (S,) the families' angles from ``position``, used to name the
    family of an arrow whose family is unknown (-1)."""
    v = instruction.hitting_state[2:4]
    arrow = jnp.arctan2(v[1], v[0])
    family = jnp.asarray(instruction.family, jnp.int32)
    family = jnp.where(family >= 0, family, jnp.argmin(jnp.abs(angles - arrow)))
    angle = table.picture_angle(position, v, family, copying)
    return angle, jnp.log(jnp.maximum(jnp.linalg.norm(v), 1e-3)), family


def strike_family(angles, angle) -> jax.Array:
    """The family a strike of ``angle`` plays: the one whose geometric angle is nearest (what
    a recording shows; the meant family is not observed)."""
    return jnp.argmin(jnp.abs(angles - angle))


def _trust_after(state_trust, p, strike: Strike, instruction: Instruction, success, angles,
                 i_family):
    """Trust after a round: it changes only when the learner played the shown instruction's
    family (as the strike shows: :func:`strike_family`)."""
    played_it = strike_family(angles, strike.angle) == i_family
    followed = jnp.asarray(instruction.shown, jnp.float32) * played_it.astype(jnp.float32)
    return state_trust + followed * (success * p.trust_gain * (1 - state_trust)
                                     - (1 - success) * p.trust_loss * state_trust)


class Plan(NamedTuple):
    """What ``act`` draws from: a mixture over C components (following the instruction, or
    each family of the learner's own), each a normal angle and log-normal speed."""

    log_weight: jax.Array  # (C,)
    family: jax.Array  # (C,) int32
    followed: jax.Array  # (C,) bool
    angle: jax.Array  # (C,) mean angle, rad
    angle_sd: jax.Array  # (C,)
    log_speed: jax.Array  # (C,)
    speed_sd: jax.Array  # (C,)
    miss: jax.Array  # () probability of missing the puck


def _mixture_weights(shown, trust, own_logits):
    """(1 + S,) log weights: follow with probability ``trust`` when shown, else own."""
    follow = jnp.where(shown, trust, 0.0)
    own = jax.nn.log_softmax(own_logits)
    return jnp.concatenate([jnp.log(jnp.maximum(follow, 1e-30))[None],
                            jnp.log1p(-jnp.minimum(follow, 1 - 1e-7)) + own])


def _sample_plan(plan: Plan, key) -> Strike:
    k_c, k_angle, k_speed, k_miss = jax.random.split(key, 4)
    c = jax.random.categorical(k_c, plan.log_weight)
    angle = plan.angle[c] + plan.angle_sd[c] * jax.random.normal(k_angle)
    speed = jnp.exp(plan.log_speed[c] + plan.speed_sd[c] * jax.random.normal(k_speed))
    missed = jax.random.uniform(k_miss) < plan.miss
    return Strike(jnp.clip(angle, -ANGLE_CLIP, ANGLE_CLIP), speed, plan.followed[c], missed,
                  plan.family[c])


def _plan_log_prob(plan: Plan, strike: Strike) -> jax.Array:
    """log P(strike) under ``plan``: a miss is ``log miss``; a hit adds the mixture density of
    its angle (the clip's mass where it sits on it) and log speed (per m/s: minus log speed)."""
    from jax.scipy.stats import norm  # noqa: PLC0415

    angle = jnp.asarray(strike.angle, jnp.float32)
    speed = jnp.maximum(jnp.asarray(strike.speed, jnp.float32), 1e-6)
    z = (angle - plan.angle) / plan.angle_sd
    edge = ANGLE_CLIP - 1e-4
    log_angle = jnp.where(angle >= edge, norm.logcdf((plan.angle - ANGLE_CLIP) / plan.angle_sd),
                          jnp.where(angle <= -edge,
                                    norm.logcdf((-ANGLE_CLIP - plan.angle) / plan.angle_sd),
                                    norm.logpdf(z) - jnp.log(plan.angle_sd)))
    log_speed = (norm.logpdf((jnp.log(speed) - plan.log_speed) / plan.speed_sd)
                 - jnp.log(plan.speed_sd) - jnp.log(speed))
    hit = jax.nn.logsumexp(plan.log_weight + log_angle + log_speed)
    missed = jnp.asarray(strike.missed, bool)
    miss = jnp.clip(plan.miss, 1e-7, 1 - 1e-7)
    return jnp.where(missed, jnp.log(miss), jnp.log1p(-miss) + hit)


def _reference_speed(serves) -> float:
    """Mean incoming puck speed over the serve range (noise is quoted at this speed)."""
    (lo, hi), (ylo, yhi) = serves.speed_x, serves.vy
    g = (np.arange(5) + 0.5) / 5
    vx, vy = np.meshgrid(lo + (hi - lo) * g, ylo + (yhi - ylo) * g, indexing="ij")
    return float(np.mean(np.hypot(vx, vy)))


def make_learner(config: ml_collections.ConfigDict, total_rounds: int,
                 model: str | None = None, *,
                 table: analytic.RoundModel | None = None) -> Learner:
    """The learner theory ``model`` (default ``teach.learner.model``) of ``config`` (the whole
    config: table and serves from ``sim``, the population from ``teach.learner.<model>``).
    ``table``: the round model the learner plays on, where the caller has read it from the
    config already (``make_study`` does); default read here."""
    from mjxcoach.teach import curricula  # noqa: PLC0415 - curricula imports this module

    model = config.teach.learner.model if model is None else model
    if model not in THEORIES:
        raise ValueError(f"teach.learner.model={model!r} is not one of {', '.join(THEORIES)}")
    if table is None:
        table = analytic.RoundModel.from_config(config.sim, config.teach.rounds.max_bounces)
    serves = curricula.serve_range(config.sim)
    section = config.teach.learner[model]
    if model == "strategy":
        return make_strategy_learner(table, serves, config.teach.learner.kernel_grid,
                                     total_rounds, section)
    return make_motor_learner(table, serves, total_rounds, section)


def _round_model(table) -> analytic.RoundModel:
    """``table`` as a round model (a ``TableSpec`` is wrapped)."""
    return table if isinstance(table, analytic.RoundModel) else analytic.RoundModel(table)


@functools.partial(jax.jit, static_argnums=0)  # one program, not an eager op per step
def _centre_angles(table: analytic.RoundModel, centre_serves: jax.Array):
    """At each kernel centre's serve: the family angles from its hit (G, S), the strike back
    along the serve's path (G,), and the bank angles as if the rim were elastic (G, S-1): how
    novices bank."""
    hits = jax.vmap(table.hit)(centre_serves)
    ideal = table.family_angles(hits.position)
    aim_back = jnp.arctan2(-hits.velocity[:, 1], -hits.velocity[:, 0])
    return ideal, aim_back, table.family_angles(hits.position, elastic=True)[:, 1:]


def make_strategy_learner(table: analytic.RoundModel | analytic.TableSpec,
                          serves: curricula.ServeRange, kernel_grid: int = 5,
                          total_rounds: int = 185,
                          population: ml_collections.ConfigDict | None = None) -> Learner:
    """The strategy learner (module docstring) on the round model ``table`` (or its
    ``TableSpec``) and serve range ``serves`` (static sizes); ``sample`` draws from
    ``population`` (a ``teach.learner.strategy`` section; default the default config's)."""
    table = _round_model(table)
    g = (np.arange(kernel_grid) + 0.5) / kernel_grid
    centres = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
    (lo, hi), (ylo, yhi) = serves.speed_x, serves.vy
    centre_serves = np.stack([-(lo + (hi - lo) * centres[:, 0]),
                              ylo + (yhi - ylo) * centres[:, 1]], -1)
    ideal, aim_back, naive_bank = _centre_angles(table, jnp.asarray(centre_serves))
    ref_speed = float(np.mean(np.linalg.norm(centre_serves, axis=-1)))
    centres = jnp.asarray(centres)
    num_strategies = len(STRATEGIES)

    def kernel(state, serve):
        d2 = jnp.sum((normalised_serve(serve, serves) - centres) ** 2, -1)
        phi = jnp.exp(-0.5 * d2 / state.params.generalisation**2)
        return phi, phi / jnp.maximum(phi.sum(), 1e-12)

    def init(params: StrategyParams, key) -> StrategyState:
        del key  # the initial policy is fixed by the parameters
        direct = params.naivety * (aim_back - ideal[:, 0])
        offset = jnp.concatenate([direct[:, None], naive_bank - ideal[:, 1:]], -1) + params.bias
        preference = jnp.zeros((centres.shape[0], num_strategies)).at[:, 0].set(
            DIRECT_PREFERENCE)
        log_speed = jnp.full(centres.shape[0], jnp.log(params.preferred_speed))
        return StrategyState(params, preference, offset, log_speed, params.trust, jnp.zeros(()),
                            jnp.zeros((), jnp.int32))

    def plan(state: StrategyState, serve, instruction: Instruction) -> Plan:
        p = state.params
        _, w = kernel(state, serve)
        position = table.hit(serve).position
        angles = table.family_angles(position)
        i_angle, i_log_speed, i_strategy = _instructed(table, instruction, position, p.copying,
                                                       angles)
        # components: 0 follows the instruction (pulled toward it by trust), 1 + s plays s
        strategy = jnp.concatenate([i_strategy[None], jnp.arange(num_strategies)])
        base = angles[strategy] + (w @ state.offset)[strategy]
        log_speed = jnp.full(num_strategies + 1, w @ state.log_speed)
        pull = jnp.zeros(num_strategies + 1).at[0].set(state.trust)
        angle = base + pull * (i_angle - base)
        log_speed = log_speed + pull * (i_log_speed - log_speed)
        fatigue = 1.0 + p.fatigue * state.rounds / total_rounds
        motor = p.motor_noise * fatigue * jnp.linalg.norm(serve) / ref_speed
        explore = p.exploration * (1.0 + 2.0 * state.frustration) * (1.0 - pull)
        angle_sd = jnp.sqrt(motor**2 + explore**2 + (pull * p.reading_noise) ** 2)
        return Plan(_mixture_weights(instruction.shown, state.trust, w @ state.preference),
                    strategy.astype(jnp.int32), jnp.arange(num_strategies + 1) == 0, angle,
                    angle_sd, log_speed, jnp.full(num_strategies + 1, p.speed_noise), p.miss)

    def act(state: StrategyState, serve, instruction: Instruction, key) -> Strike:
        return _sample_plan(plan(state, serve, instruction), key)

    def log_prob(state: StrategyState, serve, instruction: Instruction, strike: Strike):
        return _plan_log_prob(plan(state, serve, instruction), strike)

    def update(state: StrategyState, serve, strike: Strike, outcome,
               instruction: Instruction) -> StrategyState:
        p = state.params
        phi, w = kernel(state, serve)
        position = table.hit(serve).position
        angles = table.family_angles(position)
        success = jnp.asarray(outcome, jnp.float32)
        shown = jnp.asarray(instruction.shown, jnp.float32)
        i_angle, i_log_speed, i_strategy = _instructed(table, instruction, position, p.copying,
                                                       angles)
        used = strike_family(angles, strike.angle)  # the strategy the strike was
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
        trust = _trust_after(state.trust, p, strike, instruction, success, angles, i_strategy)
        frustration = jnp.where(success > 0, 0.5 * state.frustration,
                                state.frustration + p.frustration * (1 - state.frustration))
        after = StrategyState(p, preference, offset, log_speed, trust, frustration,
                              state.rounds + 1)
        # a miss says nothing of the strategy: only the round count moves
        missed = jnp.asarray(strike.missed, bool)
        return jax.tree.map(lambda a, b: jnp.where(missed, b, a), after,
                            state._replace(rounds=state.rounds + 1))

    if population is None:
        from mjxcoach.teach.config import default_config  # noqa: PLC0415

        population = default_config().learner.strategy
    return Learner(init, act, update, _sampler(population, StrategyParams), log_prob)


class MotorParams(NamedTuple):
    angle_sd: jax.Array
    angle_sd_floor: jax.Array
    speed_sd: jax.Array
    speed_sd_floor: jax.Array
    miss: jax.Array
    practice_rate: jax.Array
    transfer: jax.Array
    bias: jax.Array
    trust: jax.Array
    trust_gain: jax.Array
    trust_loss: jax.Array
    preferred_speed: jax.Array
    value_rate: jax.Array
    copying: jax.Array
    reading_noise: jax.Array


assert tuple(MotorParams._fields) == tuple(MOTOR_FIELDS), "keep in step with the config"


class MotorState(NamedTuple):
    params: MotorParams
    practice: jax.Array  # (S,) effective trials of each family
    value: jax.Array  # (S,) running success estimate of each family
    trust: jax.Array  # () current trust in the instruction
    rounds: jax.Array  # () int32 rounds played


INITIAL_VALUE = (0.5, 0.2, 0.2)  # success the novice expects of direct / bank shots at first
CHOICE_TEMPERATURE = 0.1  # softmax temperature over the values when playing its own way


def make_motor_learner(table: analytic.RoundModel | analytic.TableSpec,
                       serves: curricula.ServeRange, total_rounds: int = 185,
                       population: ml_collections.ConfigDict | None = None) -> Learner:
    """The motor learner (module docstring) on the round model ``table`` (or its
    ``TableSpec``) and serve range ``serves``; ``sample`` draws from ``population`` (a
    ``teach.learner.motor`` section; default the default config's). ``total_rounds`` is unused
    (no fatigue), kept for one signature."""
    del total_rounds
    table = _round_model(table)
    ref_speed = _reference_speed(serves)
    num_strategies = len(STRATEGIES)
    initial_value = jnp.asarray(INITIAL_VALUE, jnp.float32)

    def init(params: MotorParams, key) -> MotorState:
        del key
        return MotorState(params, jnp.zeros(num_strategies), initial_value, params.trust,
                          jnp.zeros((), jnp.int32))

    def plan(state: MotorState, serve, instruction: Instruction) -> Plan:
        p = state.params
        position = table.hit(serve).position
        angles = table.family_angles(position)
        i_angle, i_log_speed, i_strategy = _instructed(table, instruction, position, p.copying,
                                                       angles)
        # components: 0 follows the instruction (its family, aimed as read), 1 + s plays s
        strategy = jnp.concatenate([i_strategy[None], jnp.arange(num_strategies)])
        follow = jnp.arange(num_strategies + 1) == 0
        level = (1.0 + state.practice[strategy]) ** -p.practice_rate
        execution = (p.angle_sd_floor + (p.angle_sd - p.angle_sd_floor) * level) * (
            jnp.linalg.norm(serve) / ref_speed)
        angle = jnp.where(follow, i_angle, angles[strategy]) + p.bias * level
        angle_sd = jnp.sqrt(execution**2 + jnp.where(follow, p.reading_noise, 0.0) ** 2)
        speed_sd = p.speed_sd_floor + (p.speed_sd - p.speed_sd_floor) * level
        log_speed = jnp.where(follow, i_log_speed, jnp.log(p.preferred_speed))
        miss = p.miss * (1.0 + state.rounds) ** -p.practice_rate
        return Plan(_mixture_weights(instruction.shown, state.trust,
                                     state.value / CHOICE_TEMPERATURE),
                    strategy.astype(jnp.int32), follow, angle, angle_sd, log_speed, speed_sd,
                    miss)

    def act(state: MotorState, serve, instruction: Instruction, key) -> Strike:
        return _sample_plan(plan(state, serve, instruction), key)

    def log_prob(state: MotorState, serve, instruction: Instruction, strike: Strike):
        return _plan_log_prob(plan(state, serve, instruction), strike)

    def update(state: MotorState, serve, strike: Strike, outcome,
               instruction: Instruction) -> MotorState:
        p = state.params
        position = table.hit(serve).position
        angles = table.family_angles(position)
        _, _, i_strategy = _instructed(table, instruction, position, p.copying, angles)
        used = strike_family(angles, strike.angle)  # the family the strike played
        one_hot = jax.nn.one_hot(used, num_strategies)
        success = jnp.asarray(outcome, jnp.float32)
        hit = 1.0 - jnp.asarray(strike.missed, jnp.float32)  # a miss says nothing of the family
        practice = state.practice + hit * (p.transfer + (1.0 - p.transfer) * one_hot)
        value = state.value + hit * p.value_rate * one_hot * (success - state.value)
        trust = _trust_after(state.trust, p, strike, instruction, success, angles, i_strategy)
        trust = jnp.where(hit > 0, trust, state.trust)
        return MotorState(p, practice, value, trust, state.rounds + 1)

    if population is None:
        from mjxcoach.teach.config import default_config  # noqa: PLC0415

        population = default_config().learner.motor
    return Learner(init, act, update, _sampler(population, MotorParams), log_prob)
