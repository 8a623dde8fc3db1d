"""Orbax checkpoints: a manager for resumable training, and small standalone pytrees."""

from __future__ import annotations

import os
import pathlib
import shutil
import warnings
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from mjxcoach.config import InputError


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

    def restore_latest(self, like: Any = None) -> tuple[int | None, Any]:
        """``(step, state)`` of the newest checkpoint that reads back, ``(None, None)`` where
        there is none. A damaged one (a truncated file, a killed write) is named in a warning
        and the one before it is tried; :class:`CheckpointError` where every one is damaged."""
        damaged, steps = [], []
        for step in sorted(self._manager.all_steps(), reverse=True):
            try:
                state = self.restore(step, like)
            except Exception as e:  # orbax raises several kinds for a damaged checkpoint
                damaged.append(f"{self.directory / str(step)} ({_first_line(e)})")
                steps.append(step)
                continue
            if damaged:  # kept, out of the way: the resumed run saves those steps again
                aside = self.directory.with_name(self.directory.name + "-damaged")
                aside.mkdir(parents=True, exist_ok=True)
                for bad in steps:
                    shutil.rmtree(aside / str(bad), ignore_errors=True)
                    shutil.move(str(self.directory / str(bad)), str(aside / str(bad)))
                self._manager.reload()
                warnings.warn(f"damaged checkpoint {damaged[0]}; resuming from step {step} "
                              f"instead (the damaged one moved to {aside})", stacklevel=2)
            return int(step), state
        if damaged:
            raise CheckpointError(f"every checkpoint under {self.directory} is damaged: "
                                  f"{'; '.join(damaged)}; start the run again without --resume")
        return None, None

    def close(self) -> None:
        self._manager.close()


class CheckpointError(InputError):
    """A checkpoint cannot be read back; the message names it."""


def _first_line(error: Exception) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}"[:200]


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
    try:
        with ocp.StandardCheckpointer() as ckptr:
            return ckptr.restore(path, _abstract(like) if like is not None else None)
    except Exception as e:  # a damaged checkpoint: name it, not orbax's internals
        raise CheckpointError(f"checkpoint {path} cannot be read ({_first_line(e)})") from e
