"""Orbax checkpoints: a manager for resumable training, and small standalone pytrees."""

from __future__ import annotations

import os
import pathlib
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


class Checkpoints:
    """Keep the latest ``max_to_keep`` checkpoints of a training state under ``directory``.

    >>> ckpt = Checkpoints(run.sub("checkpoints"))
    >>> ckpt.save(step, state); ckpt.latest_step(); ckpt.restore(step, like=state)
    """

    def __init__(self, directory: os.PathLike, max_to_keep: int = 2):
        self.directory = pathlib.Path(directory).absolute()
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    def save(self, step: int, state: Any) -> None:
        self._manager.save(int(step), args=ocp.args.StandardSave(_to_numpy(state)), force=True)
        self._manager.wait_until_finished()

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def restore(self, step: int | None = None, like: Any = None) -> Any:
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {self.directory}")
        args = ocp.args.StandardRestore(_abstract(like) if like is not None else None)
        return self._manager.restore(int(step), args=args)

    def close(self) -> None:
        self._manager.close()


def _to_numpy(tree: Any) -> Any:
    return jax.tree.map(np.asarray, tree)


def _abstract(tree: Any) -> Any:
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), tree)


def save_pytree(path: os.PathLike, tree: Any) -> None:
    """Save one pytree (e.g. shipped policy params) to ``path`` (a folder), replacing it."""
    path = pathlib.Path(path).absolute()
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(path, _to_numpy(tree), force=True)


def load_pytree(path: os.PathLike, like: Any = None) -> Any:
    """Load a pytree saved by :func:`save_pytree`; ``like`` fixes structure, shapes and dtypes."""
    path = pathlib.Path(path).absolute()
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    with ocp.StandardCheckpointer() as ckptr:
        return ckptr.restore(path, _abstract(like) if like is not None else None)
