"""The four teaching variants of the paper (section VI-C) as one 2x2 factorial teacher.

=================  =====================  ==================================  ===========
variant            skill decomposition    what the coach serves               instruction
=================  =====================  ==================================  ===========
``random``         no                     uniform serve velocity              no
``partition``      no                     ZPDES over 16 serve-velocity bins   no
``random_skill``   yes                    uniform skill (its s0)              yes (s_h)
``play_to_coach``  yes                    ZPDES over the skills               yes (s_h)
=================  =====================  ==================================  ===========

The two factors (``decomposition``, ``bandit``) may be traced booleans, so all four groups of a
study run in one vmapped program; the bandit's hyperparameters (``ZPDESParams``: zone size, d,
tau, temperature) may be traced too, within the static maxima given here. The Partition bins
form an ``nx x ny`` grid of the (|vx|, vy) serve range (16 = 4 x 4) and the coach serves the bin
centre ("16 discrete values").
A lesson's ``arm`` is what the bandit (or the uniform draw) chose: a skill index, a bin index,
or -1 for a random serve.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.sim import serves as serves_lib
from mjxcoach.teach.config import GROUPS
from mjxcoach.teach.zpdes import Teacher, ZPDESParams, ZPDESState, make_zpdes

# group index -> (skill decomposition, bandit)
FACTORS = {"random": (False, False), "partition": (False, True),
           "random_skill": (True, False), "play_to_coach": (True, True)}


class ServeRange(NamedTuple):
    speed_x: tuple  # (lo, hi) of |vx|, toward the learner
    vy: tuple  # (lo, hi)


class Lesson(NamedTuple):
    serve: jax.Array  # (2,) serve velocity (vx < 0, vy)
    arm: jax.Array  # () int32: skill or bin index; -1 for a random serve; -1 = no round
    skill: jax.Array  # () int32: the skill taught, -1 where none
    instruction: jax.Array  # () bool: the red arrow s_h is shown
    hitting_state: jax.Array  # (4,) the instructed s_h (zeros where none)
    played: jax.Array  # () bool: False once ZPDES has no arm left (Algorithm 1 breaks)
    family: jax.Array = -1  # () int32: the taught skill's shot family (library.FAMILIES), -1


class CurriculumState(NamedTuple):
    zpdes: ZPDESState
    decomposition: jax.Array  # () bool
    bandit: jax.Array  # () bool


def serve_range(sim_config) -> ServeRange:
    return ServeRange(tuple(sim_config.serve.speed_x), tuple(sim_config.serve.vy))


def random_serve(key, serves: ServeRange) -> jax.Array:
    """A serve velocity uniform over the range (the trial/evaluation/Random policy)."""
    u = jax.random.uniform(key, (2,))
    (lo, hi), (ylo, yhi) = serves.speed_x, serves.vy
    return jnp.stack([-(lo + (hi - lo) * u[0]), ylo + (yhi - ylo) * u[1]])


def bin_grid(num_bins: int) -> tuple[int, int]:
    """(nx, ny) of the Partition grid: :func:`mjxcoach.sim.serves.bin_shape` (one definition for
    the study and the skill regions)."""
    return serves_lib.bin_shape(num_bins)


def partition_bins(serves: ServeRange, num_bins: int = 16) -> np.ndarray:
    """(num_bins, 2) serve velocities at the centres of an nx x ny grid of the serve range."""
    nx, ny = bin_grid(num_bins)
    (lo, hi), (ylo, yhi) = serves.speed_x, serves.vy
    cx = lo + (hi - lo) * (np.arange(nx) + 0.5) / nx
    cy = ylo + (yhi - ylo) * (np.arange(ny) + 0.5) / ny
    gx, gy = np.meshgrid(cx, cy, indexing="ij")
    return np.stack([-gx.ravel(), gy.ravel()], -1).astype(np.float32)


def serve_bin(serve, serves: ServeRange, num_bins: int = 16) -> jax.Array:
    """Index of the Partition bin holding serve velocity ``serve`` (clipped to the range)."""
    return serves_lib.bin_index(serve, serves.speed_x, serves.vy, num_bins)


def make_factorial_teacher(library, serves: ServeRange, num_bins: int = 16,
                           max_zone_size: int = 5, max_window: int = 4,
                           max_tau: int = 3) -> Teacher:
    """One teacher for the four variants: ``init(key, decomposition, bandit, params=None)``.

    ``params`` is the bandit's :class:`~mjxcoach.teach.zpdes.ZPDESParams` (traced; default: the
    maxima and temperature 1), bounded by the static ``max_*`` (see ``make_zpdes``).
    ``select(state, key) -> Lesson``; ``update(state, lesson, outcome, key) -> state``.
    """
    num_skills = library.num_skills
    num_arms = max(num_skills, num_bins)
    pad = lambda x: jnp.zeros((num_arms,) + x.shape[1:], jnp.float32).at[: x.shape[0]].set(x)
    skill_serve = pad(jnp.asarray(library.s0, jnp.float32)[:, 2:4])
    skill_s_h = pad(jnp.asarray(library.s_h, jnp.float32))
    skill_family = pad(jnp.asarray(library.family, jnp.float32)).astype(jnp.int32)
    bin_serve = pad(jnp.asarray(partition_bins(serves, num_bins)))
    zpdes = make_zpdes(num_arms, max_zone_size, max_window, max_tau)
    arm_ids = jnp.arange(num_arms)

    def init(key, decomposition, bandit, params: ZPDESParams | None = None) -> CurriculumState:
        decomposition = jnp.asarray(decomposition, bool)
        valid = arm_ids < jnp.where(decomposition, num_skills, num_bins)
        return CurriculumState(zpdes.init(key, params, valid), decomposition,
                               jnp.asarray(bandit, bool))

    def select(state: CurriculumState, key) -> Lesson:
        k_zpdes, k_uniform, k_serve = jax.random.split(key, 3)
        bandit_arm = zpdes.select(state.zpdes, k_zpdes)
        uniform_skill = jax.random.randint(k_uniform, (), 0, num_skills)
        d, b = state.decomposition, state.bandit
        arm = jnp.where(b, bandit_arm, jnp.where(d, uniform_skill, -1))
        played = ~b | (bandit_arm >= 0)
        a = jnp.maximum(arm, 0)
        arm_serve = jnp.where(d, skill_serve[a], bin_serve[a])
        serve = jnp.where(arm >= 0, arm_serve, random_serve(k_serve, serves))
        skill = jnp.where(d & (arm >= 0), arm, -1)
        instruction = d & (arm >= 0)
        s_h = jnp.where(instruction, skill_s_h[a], jnp.zeros(4))
        family = jnp.where(instruction, skill_family[a], -1).astype(jnp.int32)
        return Lesson(serve, arm.astype(jnp.int32), skill.astype(jnp.int32), instruction, s_h,
                      played, family)

    def update(state: CurriculumState, lesson: Lesson, outcome, key) -> CurriculumState:
        arm = jnp.where(state.bandit & lesson.played, lesson.arm, -1)
        return state._replace(zpdes=zpdes.update(state.zpdes, arm, outcome, key))

    return Teacher(init, select, update)


def make_teacher(variant: str, library, serves: ServeRange, num_bins: int = 16,
                 max_zone_size: int = 5, max_window: int = 4, max_tau: int = 3) -> Teacher:
    """One variant: ``init(key, params=None)``, ``select``, ``update`` as above."""
    if variant not in FACTORS:
        raise ValueError(f"variant={variant!r} is invalid: must be one of {', '.join(GROUPS)}")
    decomposition, bandit = FACTORS[variant]
    inner = make_factorial_teacher(library, serves, num_bins, max_zone_size, max_window, max_tau)
    init = lambda key, params=None: inner.init(key, decomposition, bandit, params)
    return Teacher(init, inner.select, inner.update)
