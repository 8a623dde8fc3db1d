"""Overhead puck tracker like the paper's 240 Hz camera (off by default: ``tracking.enabled``).

The camera takes a frame every ``1 / rate_hz`` seconds; what is observed at time ``t`` is the
latest frame taken at or before ``t - latency_s``, held until the next one: the puck position
plus Gaussian noise (``noise_std``, metres) and the puck velocity at that frame (the tracker's
velocity estimate). Pure function over a puck-state history.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def frame_time(t: jax.Array, sim) -> jax.Array:
    """Time of the latest camera frame visible at time ``t`` (latency included)."""
    rate = sim.tracking.rate_hz
    return jnp.floor((t - sim.tracking.latency_s) * rate + 1e-4) / rate


def observe(rng: jax.Array, times: jax.Array, states: jax.Array, t: jax.Array,
            previous: jax.Array, sim) -> jax.Array:
    """Tracked puck (x, y, vx, vy) at time ``t``.

    ``times`` (n,) increasing sample times of the true puck states ``states`` (n, 4); the frame
    is the latest sample at or before :func:`frame_time`. If the history has none that early
    (``previous`` is then returned: the held observation).
    """
    ft = frame_time(t, sim)
    ok = times <= ft + 1e-6
    idx = jnp.maximum(jnp.sum(ok) - 1, 0)
    state = states[idx]
    noise = sim.tracking.noise_std * jax.random.normal(rng, (2,), states.dtype)
    seen = state.at[:2].add(noise)
    return jnp.where(jnp.any(ok), seen, previous)
