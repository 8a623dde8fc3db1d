"""ZPDES: the multi-armed-bandit teacher of Algorithm 1 (Play-to-Coach, section IV-C).

A teacher is a pair of pure functions over an explicit state, like optax's
``GradientTransformation``::

    teacher = make_zpdes(num_arms=15, zone_size=5, window=4, tau=3)
    state = teacher.init(key, temperature=1.0)
    arm = teacher.select(state, key)            # an arm of the zone (-1 when Omega is empty)
    state = teacher.update(state, arm, outcome, key)

The arms are the skills (Play-to-Coach) or the serve-velocity bins (Partition). ``num_arms``,
``zone_size``, ``window`` (d) and ``tau`` fix shapes and are static; the softmax temperature
lives in the state, so sweeps over it are a ``vmap`` over ``init``. Everything vmaps over
participants.

Algorithm 1, as implemented:

* ``J(w)`` counts the tries of arm ``w``; its last ``max(d, tau)`` outcomes ``C_j`` are kept
  (newest last). Before an arm has ``d`` tries the missing older outcomes count as 0, i.e. eq. 6
  reads its sums over tries that exist.
* Reward, eq. 6: ``r(w) = 2/d * (sum of the newest d/2 outcomes - sum of the d/2 before)``.
* Selection: softmax of ``r(w) / temperature`` over the zone Z (5 arms sampled from Omega
  without replacement at ``init``); the arm is drawn from it, so it never leaves Z.
* Exclusion: after an update, if ``J(w) > tau`` and the last ``tau`` outcomes are all successes,
  ``w`` leaves Omega and its zone slot gets a uniformly drawn arm of ``Omega \\ Z``.
* ``Omega \\ Z`` empty at a replacement: the slot stays empty and the zone shrinks (the
  remaining zone arms are still in Omega, so teaching continues over them).
* Omega empty (every arm mastered) before the training rounds end: Algorithm 1 ``break``\\ s,
  i.e. training ends early. :func:`select` then returns ``-1`` and the study protocol plays no
  further training round for that participant (those rounds are marked not played, not
  logged, and the learner does not change; evaluation follows as usual).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Teacher(NamedTuple):
    """``init(key, ...) -> state``, ``select(state, key) -> action``,
    ``update(state, action, outcome, key) -> state``: pure functions."""

    init: Any
    select: Any
    update: Any


class ZPDESState(NamedTuple):
    tries: jax.Array  # (A,) int32, J(w)
    history: jax.Array  # (A, H) float32, the last H = max(d, tau) outcomes of each arm, newest last
    reward: jax.Array  # (A,) r(w), eq. 6
    omega: jax.Array  # (A,) bool, still teachable (not yet excluded)
    zone: jax.Array  # (n,) int32 arm per zone slot, -1 = empty slot
    temperature: jax.Array  # () softmax temperature


def learning_progress(history: jax.Array, window: int) -> jax.Array:
    """Eq. 6: ``2/d (sum newest d/2 - sum previous d/2)`` over the last axis (newest last)."""
    recent = history[..., -window:]
    half = window // 2
    return (2.0 / window) * (recent[..., half:].sum(-1) - recent[..., :half].sum(-1))


def sample_zone(key, omega: jax.Array, zone_size: int) -> jax.Array:
    """``zone_size`` distinct arms drawn uniformly from ``omega`` (mask); -1 pads if too few."""
    priority = jnp.where(omega, jax.random.uniform(key, omega.shape), jnp.inf)
    order = jnp.argsort(priority)
    if zone_size > omega.shape[0]:
        order = jnp.concatenate([order, jnp.full(zone_size - omega.shape[0], -1, order.dtype)])
    zone = order[:zone_size].astype(jnp.int32)
    valid = jnp.where(zone >= 0, omega[jnp.maximum(zone, 0)], False)
    return jnp.where(valid, zone, -1)


def zone_probabilities(state: ZPDESState) -> jax.Array:
    """(n,) softmax of r / temperature over the zone slots; 0 for empty slots."""
    valid = state.zone >= 0
    logits = state.reward[jnp.maximum(state.zone, 0)] / state.temperature
    logits = jnp.where(valid, logits, -jnp.inf)
    any_valid = valid.any()
    probs = jax.nn.softmax(jnp.where(any_valid, logits, 0.0))
    return jnp.where(valid, probs, 0.0)


def make_zpdes(num_arms: int, zone_size: int = 5, window: int = 4, tau: int = 3) -> Teacher:
    """Algorithm 1 over ``num_arms`` arms (static sizes; see the module docstring)."""
    if window % 2 or window <= 0:
        raise ValueError(f"window={window} is invalid: must be even and > 0")
    if zone_size <= 0 or tau <= 0 or num_arms <= 0:
        raise ValueError("num_arms, zone_size and tau must be > 0")
    depth = max(window, tau)

    def init(key, temperature=1.0, valid=None) -> ZPDESState:
        """``valid`` (A,) bool marks the arms that exist (padding for smaller arm sets)."""
        omega = jnp.ones(num_arms, bool) if valid is None else jnp.asarray(valid, bool)
        return ZPDESState(
            tries=jnp.zeros(num_arms, jnp.int32),
            history=jnp.zeros((num_arms, depth), jnp.float32),
            reward=jnp.zeros(num_arms, jnp.float32),
            omega=omega,
            zone=sample_zone(key, omega, zone_size),
            temperature=jnp.asarray(temperature, jnp.float32),
        )

    def select(state: ZPDESState, key) -> jax.Array:
        probs = zone_probabilities(state)
        empty = ~(state.zone >= 0).any()
        slot = jax.random.categorical(key, jnp.log(jnp.where(empty, 1.0, probs)))
        return jnp.where(empty, -1, state.zone[slot]).astype(jnp.int32)

    def update(state: ZPDESState, arm, outcome, key) -> ZPDESState:
        played = arm >= 0
        a = jnp.maximum(arm, 0)
        c = jnp.asarray(outcome, jnp.float32)
        row = jnp.concatenate([state.history[a, 1:], c[None]])
        tries = state.tries.at[a].add(1)
        history = state.history.at[a].set(row)
        reward = state.reward.at[a].set(learning_progress(row, window))  # eq. 6
        mastered = (tries[a] > tau) & (row[-tau:].sum() == tau)
        omega = state.omega.at[a].set(state.omega[a] & ~mastered)
        in_zone = jnp.zeros(num_arms, bool).at[jnp.maximum(state.zone, 0)].max(state.zone >= 0)
        outside = omega & ~in_zone
        priority = jnp.where(outside, jax.random.uniform(key, (num_arms,)), jnp.inf)
        replacement = jnp.where(outside.any(), jnp.argmin(priority), -1).astype(jnp.int32)
        zone = jnp.where(mastered & (state.zone == a), replacement, state.zone)
        new = ZPDESState(tries, history, reward, omega, zone, state.temperature)
        return jax.tree.map(lambda n, o: jnp.where(played, n, o), new, state)

    return Teacher(init, select, update)
