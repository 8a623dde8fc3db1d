"""Sharding of the batched axes (envs, participants, replications, cohorts) over devices.

One 1-D mesh, axis ``"batch"``, over the visible devices (or the first ``n``). Arrays whose
leading axis is a batch are placed with :func:`shard_batch`; everything else is replicated.
Under ``jax.jit`` the computation then runs data-parallel (GSPMD): a vmapped rollout runs on each
device's slice, and a mean over the batch (e.g. PPO's loss, hence its gradient) becomes an
all-reduce, so gradients are averaged across devices with no change to the algorithm's code. With
one device every function here is the identity, so the single-device path is the same code.
Several hosts: call ``jax.distributed.initialize()`` before anything else (see README).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm import tqdm

from mjxcoach.config import ConfigError

AXIS = "batch"


def make_mesh(n_devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first ``n_devices`` devices (default: all)."""
    devices = jax.devices()
    n = len(devices) if n_devices is None else int(n_devices)
    if not 1 <= n <= len(devices):
        raise ConfigError(
            f"devices={n_devices!r} is invalid: must be in [1, {len(devices)}] "
            f"(this machine has {len(devices)} {devices[0].platform} device(s))"
        )
    return Mesh(np.asarray(devices[:n]), (AXIS,))


def check_divisible(batch: int, mesh: Mesh, field: str) -> None:
    """The batch must split evenly over the mesh; the error names the config field."""
    n = mesh.devices.size
    if batch % n:
        raise ConfigError(
            f"{field}={batch} is invalid: must be a multiple of the number of devices ({n}); "
            f"use {max(n, batch - batch % n)} or pass --devices"
        )


def batch_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
    """Split along ``axis`` (e.g. 1 when a seed axis comes first), replicate the rest."""
    return NamedSharding(mesh, PartitionSpec(*([None] * axis), AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def shard_batch(tree: Any, mesh: Mesh, axis: int = 0) -> Any:
    """Place every leaf of ``tree`` split along ``axis`` over the mesh (0-d leaves replicated)."""
    split, whole = batch_sharding(mesh, axis), replicated(mesh)
    return jax.tree.map(lambda x: jax.device_put(x, split if np.ndim(x) > axis else whole), tree)


def replicate(tree: Any, mesh: Mesh) -> Any:
    return jax.device_put(tree, replicated(mesh))


def chunk_size(total: int, chunk: int, devices: int | None = None) -> int:
    """Keys per call of :func:`map_chunks` for ``total`` keys: ``chunk`` (0 = all), at most
    ``total``, rounded up to a multiple of the devices (``devices``: how many, default all)."""
    n_devices = make_mesh(devices).devices.size
    chunk = total if chunk == 0 else min(int(chunk), total)
    return -(-max(chunk, 1) // n_devices) * n_devices


def padded_map(f, xs, batch: int):
    """``lax.map(f, xs, batch_size=batch)`` with ``xs`` (one leading axis) padded to a multiple
    of ``batch`` by repeating its first row, the padding's results dropped: ``f`` is traced once
    (``lax.map`` traces and compiles a second program for a remainder batch)."""
    n = jax.tree.leaves(xs)[0].shape[0]
    pad = -n % batch
    if pad:
        xs = jax.tree.map(lambda x: jax.numpy.concatenate([x, jax.numpy.repeat(x[:1], pad, 0)]),
                          xs)
    out = jax.lax.map(f, xs, batch_size=batch)
    return jax.tree.map(lambda y: y[:n], out) if pad else out


def map_chunks(fn, keys, chunk: int, devices: int | None = None, progress: bool = True,
               desc: str = "chunks") -> list:
    """``[jax.device_get(fn(batch)) for batch in chunks of keys]``: ``chunk`` keys per call (0 =
    all in one call; rounded up to a multiple of the devices, each call sharded over them; the
    last call padded with the last key so every call has the compiled shape). The caller trims
    the padding (results for ``len(keys)`` keys come first, in order)."""
    mesh = make_mesh(devices)
    n_devices = mesh.devices.size
    total = len(keys)
    chunk = chunk_size(total, chunk, n_devices)
    pad = -(-total // chunk) * chunk - total
    if pad:
        keys = jax.numpy.concatenate([keys, jax.numpy.repeat(keys[-1:], pad, 0)])
    parts = []
    for start in tqdm(range(0, total, chunk), desc=desc, disable=not progress, unit="chunk"):
        batch = keys[start:start + chunk]
        if n_devices > 1:
            batch = shard_batch(batch, mesh)
        parts.append(jax.device_get(fn(batch)))
    return parts


def device_memory_bytes() -> int | None:
    """What the first device can hold: its allocator's limit on an accelerator, the machine's
    physical memory on the CPU (None where neither is known)."""
    import os

    device = jax.devices()[0]
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"])
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def check_batch_fits(one_state: Any, batch: int, field: str, devices: int = 1,
                     shared: Any = None) -> None:
    """Refuse a batch whose states alone (``one_state``: a pytree of arrays or shape structs
    for one element, e.g. ``jax.eval_shape(env.reset, key)``) exceed the devices' memory: a
    lower bound of what the run needs, checked before anything is allocated. ``shared``: a
    pytree of bools shaped like ``one_state``, True at leaves the whole batch holds once (e.g.
    ``mjxcoach.sim.env.shared_warp_leaves``)."""
    def nbytes(x):
        return int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize

    leaves = jax.tree.leaves(one_state)
    once = jax.tree.leaves(shared) if shared is not None else [False] * len(leaves)
    per = sum(nbytes(x) for x, s in zip(leaves, once, strict=True) if not s)
    need = per * int(batch) + sum(nbytes(x) for x, s in zip(leaves, once, strict=True) if s)
    have = device_memory_bytes()
    if have is not None and need > have * max(int(devices), 1):
        raise ConfigError(
            f"{field}={batch} is invalid: its states alone need {need / 2**30:.1f} GiB "
            f"({per / 1024:.1f} KiB each), more than the {have * max(int(devices), 1) / 2**30:.1f}"
            " GiB this machine's devices hold; use a smaller batch")
