"""ZPDES: the multi-armed-bandit teacher of Algorithm 1 (Play-to-Coach, section IV-C).

A teacher is a pair of pure functions over an explicit state, like optax's
``GradientTransformation``::

    teacher = make_zpdes(num_arms=15, max_zone_size=5, max_window=4, max_tau=3)
    state = teacher.init(key, ZPDESParams(zone_size=5, window=4, tau=3, temperature=1.0))
    arm = teacher.select(state, key)            # an arm of the zone (-1 when Omega is empty)
    state = teacher.update(state, arm, outcome, key)

The arms are the skills (Play-to-Coach) or the serve-velocity bins (Partition). Static (they fix
shapes): ``num_arms``, ``max_zone_size`` (zone slots), and the history depth
``H = max(max_window, max_tau)``. Traced: the hyperparameters :class:`ZPDESParams` (zone size
``n``, window ``d``, ``tau``, softmax temperature) live in the state, so a sweep over any of them
is a ``vmap`` over ``init`` (``init(key)`` uses the maxima and temperature 1). Everything vmaps
over participants. The random streams depend on the shapes (the selection draws one number per
zone slot), so a run reproduces another only when both use the same ``max_zone_size``.

Hyperparameters: ``1 <= n <= max_zone_size``, ``d`` even with ``2 <= d <= max_window``,
``1 <= tau <= max_tau``. :func:`check_params` (also run by ``init``) raises on concrete values
outside these ranges; traced values (inside ``jit``/``vmap``) cannot be checked and are clipped
into range by ``init`` (an odd ``d`` rounds down to even), so ``state.params`` holds what is used.

Algorithm 1, as implemented:

* ``J(w)`` counts the tries of arm ``w``; its last ``H`` outcomes ``C_j`` are kept (newest last).
  Before an arm has ``d`` tries the missing older outcomes count as 0, i.e. eq. 6 reads its sums
  over tries that exist.
* Reward, eq. 6: ``r(w) = 2/d * (sum of the newest d/2 outcomes - sum of the d/2 before)``, the
  newest ``d`` of the ``H`` kept outcomes selected by a mask.
* Selection: softmax of ``r(w) / temperature`` over the zone Z (``n`` arms sampled from Omega
  without replacement at ``init`` into the first ``n`` of the ``max_zone_size`` slots; the
  other slots stay empty, -1); the arm is drawn from it, so it never leaves Z.
* ``n`` larger than Omega at ``init`` (e.g. a library of 3 skills with the paper's ``n = 5``):
  Z is the whole of Omega and the spare slots stay empty, as Algorithm 1 cannot draw more arms
  than exist.
* Exclusion: after an update, if ``J(w) > tau`` and the last ``tau`` outcomes (masked) are all
  successes, ``w`` leaves Omega and its zone slot gets a uniformly drawn arm of ``Omega \\ Z``.
  Empty slots are never filled, so Z never holds more than ``n`` arms.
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
import numpy as np


class Teacher(NamedTuple):
    """``init(key, ...) -> state``, ``select(state, key) -> action``,
    ``update(state, action, outcome, key) -> state``: pure functions."""

    init: Any
    select: Any
    update: Any


class ZPDESParams(NamedTuple):
    """Algorithm 1's hyperparameters; each may be a traced (or batched) array."""

    zone_size: Any  # () int32, n = |Z| at init, <= max_zone_size
    window: Any  # () int32, d of eq. 6 (even), <= max_window
    tau: Any  # () int32, exclusion threshold, <= max_tau
    temperature: Any  # () float32, softmax temperature


class ZPDESState(NamedTuple):
    tries: jax.Array  # (A,) int32, J(w)
    history: jax.Array  # (A, H) float32, last H = max(max_window, max_tau) outcomes, newest last
    reward: jax.Array  # (A,) r(w), eq. 6
    omega: jax.Array  # (A,) bool, still teachable (not yet excluded)
    zone: jax.Array  # (max_zone_size,) int32 arm per zone slot, -1 = empty slot
    params: ZPDESParams  # () arrays, as used (clipped into range)


def zpdes_params(zone_size=5, window=4, tau=3, temperature=1.0) -> ZPDESParams:
    """:class:`ZPDESParams` as arrays (int32 sizes, float32 temperature); the paper's defaults."""
    return ZPDESParams(jnp.asarray(zone_size, jnp.int32), jnp.asarray(window, jnp.int32),
                       jnp.asarray(tau, jnp.int32), jnp.asarray(temperature, jnp.float32))


def check_params(params: ZPDESParams, max_zone_size: int, max_window: int, max_tau: int) -> None:
    """Raise ``ValueError`` naming the field for concrete values out of range (traced: skipped).

    Batched concrete values are checked element-wise, so a sweep can be checked before ``vmap``.
    """
    rules = {"zone_size": (1, max_zone_size, "max_zone_size"),
             "window": (2, max_window, "max_window"), "tau": (1, max_tau, "max_tau")}
    for name, (lo, hi, bound) in rules.items():
        value = getattr(params, name)
        if isinstance(value, jax.core.Tracer):
            continue
        v = np.asarray(value)
        if not np.all((v >= lo) & (v <= hi)) or not np.all(v == np.round(v)):
            raise ValueError(f"{name}={v.tolist()!r} is invalid: must be integers in "
                             f"[{lo}, {hi}] ({bound}={hi})")
        if name == "window" and np.any(v % 2):
            raise ValueError(f"window={v.tolist()!r} is invalid: must be even (eq. 6 compares "
                             "two halves of d)")
    t = params.temperature
    if not isinstance(t, jax.core.Tracer) and not np.all(np.asarray(t) > 0):
        raise ValueError(f"temperature={np.asarray(t).tolist()!r} is invalid: must be > 0")


def learning_progress(history: jax.Array, window) -> jax.Array:
    """Eq. 6: ``2/d (sum newest d/2 - sum previous d/2)`` over the last axis (newest last).

    ``window`` (d) may be traced; outcomes older than the last axis count as 0.
    """
    age = jnp.arange(history.shape[-1])[::-1]  # 0 = newest
    half = window // 2
    sign = jnp.where(age < half, 1.0, jnp.where(age < 2 * half, -1.0, 0.0))
    return (2.0 / window) * (history * sign).sum(-1)


def sample_zone(key, omega: jax.Array, num_slots: int, zone_size=None) -> jax.Array:
    """(num_slots,) zone: ``zone_size`` (traced; default all slots) distinct arms drawn uniformly
    from ``omega`` (mask) in the first slots; -1 in the others and where ``omega`` has too few."""
    priority = jnp.where(omega, jax.random.uniform(key, omega.shape), jnp.inf)
    order = jnp.argsort(priority)
    if num_slots > omega.shape[0]:
        order = jnp.concatenate([order, jnp.full(num_slots - omega.shape[0], -1, order.dtype)])
    zone = order[:num_slots].astype(jnp.int32)
    valid = jnp.where(zone >= 0, omega[jnp.maximum(zone, 0)], False)
    if zone_size is not None:
        valid &= jnp.arange(num_slots) < zone_size
    return jnp.where(valid, zone, -1)


def zone_probabilities(state: ZPDESState) -> jax.Array:
    """(max_zone_size,) softmax of r / temperature over the zone slots; 0 for empty slots."""
    valid = state.zone >= 0
    logits = state.reward[jnp.maximum(state.zone, 0)] / state.params.temperature
    logits = jnp.where(valid, logits, -jnp.inf)
    any_valid = valid.any()
    probs = jax.nn.softmax(jnp.where(any_valid, logits, 0.0))
    return jnp.where(valid, probs, 0.0)


def make_zpdes(num_arms: int, max_zone_size: int = 5, max_window: int = 4,
               max_tau: int = 3) -> Teacher:
    """Algorithm 1 over ``num_arms`` arms; static maxima fix the shapes (see the module docstring).

    ``init(key, params=None, valid=None)``: ``params`` a :class:`ZPDESParams` (default: the
    maxima, temperature 1); ``valid`` (A,) bool marks the arms that exist (padding for smaller
    arm sets).
    """
    if max_window % 2 or max_window <= 0:
        raise ValueError(f"max_window={max_window} is invalid: must be even and > 0")
    for name, value in (("num_arms", num_arms), ("max_zone_size", max_zone_size),
                        ("max_tau", max_tau)):
        if value <= 0:
            raise ValueError(f"{name}={value} is invalid: must be > 0")
    depth = max(max_window, max_tau)
    age = jnp.arange(depth)[::-1]  # 0 = newest outcome of a history row

    def init(key, params: ZPDESParams | None = None, valid=None) -> ZPDESState:
        params = zpdes_params(max_zone_size, max_window, max_tau) if params is None else params
        check_params(params, max_zone_size, max_window, max_tau)
        params = zpdes_params(*params)
        window = jnp.clip(params.window, 2, max_window)
        params = params._replace(  # traced values out of range: clipped (module docstring)
            zone_size=jnp.clip(params.zone_size, 1, max_zone_size), window=window - window % 2,
            tau=jnp.clip(params.tau, 1, max_tau))
        omega = jnp.ones(num_arms, bool) if valid is None else jnp.asarray(valid, bool)
        return ZPDESState(
            tries=jnp.zeros(num_arms, jnp.int32),
            history=jnp.zeros((num_arms, depth), jnp.float32),
            reward=jnp.zeros(num_arms, jnp.float32),
            omega=omega,
            zone=sample_zone(key, omega, max_zone_size, params.zone_size),
            params=params,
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
        tau = state.params.tau
        row = jnp.concatenate([state.history[a, 1:], c[None]])
        tries = state.tries.at[a].add(1)
        history = state.history.at[a].set(row)
        reward = state.reward.at[a].set(learning_progress(row, state.params.window))  # eq. 6
        mastered = (tries[a] > tau) & (jnp.where(age < tau, row, 0.0).sum() == tau)
        omega = state.omega.at[a].set(state.omega[a] & ~mastered)
        in_zone = jnp.zeros(num_arms, bool).at[jnp.maximum(state.zone, 0)].max(state.zone >= 0)
        outside = omega & ~in_zone
        priority = jnp.where(outside, jax.random.uniform(key, (num_arms,)), jnp.inf)
        replacement = jnp.where(outside.any(), jnp.argmin(priority), -1).astype(jnp.int32)
        zone = jnp.where(mastered & (state.zone == a), replacement, state.zone)
        new = ZPDESState(tries, history, reward, omega, zone, state.params)
        return jax.tree.map(lambda n, o: jnp.where(played, n, o), new, state)

    return Teacher(init, select, update)
