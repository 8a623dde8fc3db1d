"""Serves s0: the coach strikes the puck from a fixed spot toward the learner.

A serve is the puck velocity ``(vx, vy)`` with ``vx = -speed`` (toward the learner end, -x),
``speed`` in ``serve.speed_x`` and ``vy`` in ``serve.vy``; the puck starts at
``x = length/2 - serve.distance_from_coach_end``, ``y = 0``. The paper's Partition variant splits
the (|vx|, vy) range into ``serve.num_bins`` = 16 bins (a 4 x 4 grid).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import ml_collections


def serve_start_x(sim) -> float:
    return sim.table.length / 2 - sim.serve.distance_from_coach_end


def serve_state(serve: jax.Array, sim) -> jax.Array:
    """s0 = puck (x, y, vx, vy) for serve velocities ``serve`` (..., 2)."""
    serve = jnp.asarray(serve, jnp.float32)
    xy = jnp.broadcast_to(jnp.array([serve_start_x(sim), 0.0], jnp.float32), serve.shape)
    return jnp.concatenate([xy, serve], axis=-1)


def spawn_states(rng: jax.Array, n: int, sim) -> jax.Array:
    """``n`` puck states (n, 4) spawned as the paper's Fig. 5 trains (``serve.spawn =
    "opposite_half"``): position uniform on the coach's half (x in ``serve.spawn_x``, the puck
    centre anywhere between the side rims), velocity toward a point uniform on the learner's
    hitting zone (x = ``hitting_zone_x``, |y| up to the rims) at a speed uniform in
    ``serve.speed_x``."""
    k_x, k_y, k_target, k_speed = jax.random.split(rng, 4)
    wall = sim.table.width / 2 - sim.table.puck_radius
    x = jax.random.uniform(k_x, (n,), jnp.float32, *sim.serve.spawn_x)
    y = jax.random.uniform(k_y, (n,), jnp.float32, -wall, wall)
    target_y = jax.random.uniform(k_target, (n,), jnp.float32, -wall, wall)
    d = jnp.stack([hitting_zone_x(sim) - x, target_y - y], -1)
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    speed = jax.random.uniform(k_speed, (n,), jnp.float32, *sim.serve.speed_x)
    return jnp.concatenate([jnp.stack([x, y], -1), speed[:, None] * d], -1)


def hitting_zone_x(sim) -> float:
    """x of the line the spawned pucks aim at: the middle of the learner's half."""
    return -sim.table.length / 4


def sample_serves(rng: jax.Array, n: int, sim: ml_collections.ConfigDict) -> jax.Array:
    """``n`` serves (n, 2) from the serve distribution: (-uniform(speed_x), uniform(vy))."""
    k_speed, k_vy = jax.random.split(rng)
    lo, hi = sim.serve.speed_x
    speed = jax.random.uniform(k_speed, (n,), jnp.float32, lo, hi)
    vlo, vhi = sim.serve.vy
    vy = jax.random.uniform(k_vy, (n,), jnp.float32, vlo, vhi)
    return jnp.stack([-speed, vy], axis=-1)


def serve_grid(n_x: int, n_y: int, sim) -> jax.Array:
    """A regular grid of serves (n_x * n_y, 2) spanning the serve ranges (speed-major order)."""
    speed = jnp.linspace(*sim.serve.speed_x, n_x, dtype=jnp.float32)
    vy = jnp.linspace(*sim.serve.vy, n_y, dtype=jnp.float32)
    s, v = jnp.meshgrid(speed, vy, indexing="ij")
    return jnp.stack([-s.ravel(), v.ravel()], axis=-1)


def bin_shape(num_bins: int) -> tuple[int, int]:
    """(n_speed, n_vy) of the Partition grid: n_speed * n_vy = ``num_bins``, n_speed the largest
    divisor <= sqrt(num_bins) (16 -> 4 x 4, 12 -> 3 x 4, a prime p -> 1 x p)."""
    n = int(num_bins)
    if n < 1:
        raise ValueError(f"serve.num_bins must be a positive integer, got {num_bins!r}")
    n_s = max(d for d in range(1, math.isqrt(n) + 1) if n % d == 0)
    return n_s, n // n_s


def bin_index(serve, speed_x, vy, num_bins: int) -> jax.Array:
    """Index of the Partition bin (speed-major, :func:`bin_shape` grid of the ranges
    ``speed_x`` = (lo, hi) of |vx| and ``vy``) holding serve velocities ``serve`` (..., 2);
    serves outside the ranges go to the nearest edge bin."""
    n_s, n_v = bin_shape(num_bins)
    lo, hi = speed_x
    vlo, vhi = vy
    fs = (-serve[..., 0] - lo) / max(hi - lo, 1e-12)
    fv = (serve[..., 1] - vlo) / max(vhi - vlo, 1e-12)
    i = jnp.clip(jnp.floor(fs * n_s), 0, n_s - 1).astype(jnp.int32)
    j = jnp.clip(jnp.floor(fv * n_v), 0, n_v - 1).astype(jnp.int32)
    return i * n_v + j


def partition_bins(sim) -> jax.Array:
    """Bin bounds (num_bins, 2, 2): ``bins[i] = [[speed_lo, speed_hi], [vy_lo, vy_hi]]``.

    The paper's Partition variant: the (|vx|, vy) range cut into a :func:`bin_shape` grid (16
    bins: 4 x 4), speed-major (bin ``i`` has speed index ``i // n_vy`` and vy index
    ``i % n_vy``).
    """
    n_s, n_v = bin_shape(sim.serve.num_bins)
    s_edges = jnp.linspace(*sim.serve.speed_x, n_s + 1, dtype=jnp.float32)
    v_edges = jnp.linspace(*sim.serve.vy, n_v + 1, dtype=jnp.float32)
    i, j = jnp.meshgrid(jnp.arange(n_s), jnp.arange(n_v), indexing="ij")
    i, j = i.ravel(), j.ravel()
    speed = jnp.stack([s_edges[i], s_edges[i + 1]], axis=-1)
    vy = jnp.stack([v_edges[j], v_edges[j + 1]], axis=-1)
    return jnp.stack([speed, vy], axis=1)


def sample_in_bin(rng: jax.Array, bin_index, sim) -> jax.Array:
    """One serve (2,) uniform in bin ``bin_index`` of :func:`partition_bins`."""
    bounds = partition_bins(sim)[bin_index]
    u = jax.random.uniform(rng, (2,), jnp.float32)
    speed, vy = bounds[:, 0] + u * (bounds[:, 1] - bounds[:, 0])
    return jnp.stack([-speed, vy])


def bin_of_serve(serve: jax.Array, sim) -> jax.Array:
    """Index of the partition bin holding ``serve`` (..., 2) (edges clipped into range)."""
    return bin_index(serve, sim.serve.speed_x, sim.serve.vy, sim.serve.num_bins)
