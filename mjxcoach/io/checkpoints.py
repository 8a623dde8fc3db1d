"""Orbax checkpoints: a manager for resumable training, and small standalone pytrees.

A state is saved and restored by field name: every leaf under the path of dataclass fields,
dict keys and sequence positions that leads to it (``params.policy.Dense_0.kernel``,
``env_state.pipeline_state.qpos``). Before a restore the saved layout is compared with the
state it restores into, and a field missing on one side, or saved with another shape or dtype,
is a :class:`CheckpointLayoutError` naming it, never a state loaded silently wrong. A training
checkpoint saved by position (each leaf under its index, an older layout) is still read where
every leaf has the shape and dtype of this state's leaf at that index.
"""

from __future__ import annotations

import os
import pathlib
import re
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
        self._manager = ocp.CheckpointManager(  # its handler named: the layout is readable
            self.directory, options=options, item_handlers=ocp.StandardCheckpointHandler())

    def save(self, step: int, state: Any) -> None:
        """Save ``state`` (any pytree) by field name (:func:`by_name`)."""
        self._manager.save(int(step), args=ocp.args.StandardSave(_to_numpy(by_name(state))),
                           force=True)
        self._manager.wait_until_finished()

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def restore(self, step: int | None = None, like: Any = None) -> Any:
        """The state saved at ``step`` (default: the latest) as a pytree like ``like`` (its
        structure, shapes and dtypes), each leaf from the saved field of its name; a layout
        that differs is a :class:`CheckpointLayoutError` naming the field. Without ``like``,
        the saved nested dict."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {self.directory}")
        if like is None:
            return self._manager.restore(int(step), args=ocp.args.StandardRestore(None))
        where = self.directory / str(step)
        saved = self._manager.item_metadata(int(step)).tree
        if _positional(saved):
            check_positional_layout(saved, like, where)
            raw = self._manager.restore(int(step), args=ocp.args.StandardRestore(None))
            return _from_positions(like, raw)
        named = by_name(like)
        check_layout(saved, named, where)
        raw = self._manager.restore(int(step), args=ocp.args.StandardRestore(_abstract(named)))
        return from_names(like, raw)

    def restore_latest(self, like: Any = None) -> tuple[int | None, Any]:
        """``(step, state)`` of the newest checkpoint that reads back, ``(None, None)`` where
        there is none. A damaged one (a truncated file, a killed write) is named in a warning
        and the one before it is tried; :class:`CheckpointError` where every one is damaged."""
        damaged, steps = [], []
        for step in sorted(self._manager.all_steps(), reverse=True):
            try:
                state = self.restore(step, like)
            except CheckpointLayoutError:  # a whole checkpoint of another layout: not damage
                raise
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


class CheckpointLayoutError(CheckpointError):
    """A checkpoint whose fields are not those of the state it would restore into; the
    message names the first field that differs."""


# ------------------------------------------------------------------------ fields by name


def _key_name(key) -> str:
    for attr in ("name", "key", "idx"):  # GetAttrKey, DictKey / FlattenedIndexKey, SequenceKey
        if hasattr(key, attr):
            return str(getattr(key, attr))
    return str(key)


def _named_leaves(tree: Any, keep_empty: bool = False) -> list[tuple[tuple[str, ...], Any]]:
    """``(path of names, leaf)`` of every leaf in flattening order; zero-size leaves (orbax
    cannot save them, e.g. ``mjx.Data.act``) left out unless ``keep_empty``."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(tuple(_key_name(k) for k in path), leaf) for path, leaf in leaves
            if keep_empty or np.size(leaf)]


def by_name(tree: Any) -> dict:
    """``tree``'s leaves as nested dicts of names: ``state.params["policy"]["w"]`` is
    ``out["params"]["policy"]["w"]``, a sequence's items under ``"0"``, ``"1"``, ...
    (zero-size leaves left out)."""
    out: dict = {}
    for path, leaf in _named_leaves(tree):
        if not path:
            raise ValueError("a checkpoint holds a tree of named fields, not a single array")
        node = out
        for name in path[:-1]:
            node = node.setdefault(name, {})
        node[path[-1]] = leaf
    return out


def from_names(like: Any, named: dict) -> Any:
    """The inverse of :func:`by_name`: a pytree like ``like`` whose every leaf is ``named``'s
    field of the same path (a zero-size leaf stays ``like``'s)."""
    leaves, treedef = jax.tree.flatten(like)
    out = []
    for (path, _), leaf in zip(_named_leaves(like, keep_empty=True), leaves):
        if not np.size(leaf):
            out.append(leaf)
            continue
        node = named
        for name in path:
            node = node[name]
        out.append(jax.numpy.asarray(node))
    return jax.tree.unflatten(treedef, out)


def _spec(leaf) -> tuple[tuple[int, ...], str]:
    """(shape, dtype name) of an array, a Python number or orbax's metadata of an array."""
    if not hasattr(leaf, "shape") or not hasattr(leaf, "dtype"):
        leaf = np.asarray(leaf)
    return tuple(leaf.shape), np.dtype(leaf.dtype).name


def _layout(tree: Any) -> dict[str, tuple[tuple[int, ...], str]]:
    """dotted field name -> (shape, dtype) of a tree of arrays or of orbax's metadata."""
    return {".".join(path): _spec(leaf) for path, leaf in _named_leaves(tree)}


def _shown(shape_dtype) -> str:
    shape, dtype = shape_dtype
    return f"{dtype}{list(shape)}"


def check_layout(saved: Any, like: Any, where: os.PathLike) -> None:
    """Raise :class:`CheckpointLayoutError` where the saved tree ``saved`` (orbax's metadata or
    arrays) and ``like`` differ in a field's name, shape or dtype, naming the first."""
    ours, theirs = _layout(like), _layout(saved)
    for name, spec in ours.items():
        if name not in theirs:
            raise CheckpointLayoutError(
                f"checkpoint {where} has no field {name} (this state's {_shown(spec)}): it was "
                "saved from another layout; start without --resume, or restore it with the "
                "code that saved it")
        if theirs[name] != spec:
            raise CheckpointLayoutError(
                f"checkpoint {where}: field {name} is {_shown(theirs[name])} there but "
                f"{_shown(spec)} in this state: it was saved from another layout (or config); "
                "start without --resume, or restore it with the code that saved it")
    extra = [name for name in theirs if name not in ours]
    if extra:
        raise CheckpointLayoutError(
            f"checkpoint {where} has field {extra[0]} ({_shown(theirs[extra[0]])}), which this "
            f"state has not{f' (and {len(extra) - 1} more)' if len(extra) > 1 else ''}: it was "
            "saved from another layout; start without --resume, or restore it with the code "
            "that saved it")


_POSITION = re.compile(r"\d{5}")


def _positional(saved: Any) -> bool:
    """Whether a saved tree is the older layout by position: a dict of leaves under 5-digit
    indices (``00000``, ...), or a list at the top."""
    if isinstance(saved, (list, tuple)):
        return True
    return bool(saved) and isinstance(saved, dict) and all(
        isinstance(k, str) and _POSITION.fullmatch(k) for k in saved)


def check_positional_layout(saved: Any, like: Any, where: os.PathLike) -> None:
    """A checkpoint saved by position fits ``like`` where it holds as many leaves and each has
    the shape and dtype of ``like``'s non-empty leaf at that index; else a
    :class:`CheckpointLayoutError` naming the index and the field it is in this state."""
    theirs = [_spec(x) for x in jax.tree.leaves(saved)]
    ours = [(".".join(path), _spec(x)) for path, x in _named_leaves(like)]
    for i, ((name, spec), other) in enumerate(zip(ours, theirs)):
        if spec != other:
            raise CheckpointLayoutError(
                f"checkpoint {where} (saved by position): leaf {i} is {_shown(other)} there but "
                f"this state's leaf {i}, field {name}, is {_shown(spec)}: it was saved from "
                "another layout; start without --resume")
    if len(ours) != len(theirs):
        raise CheckpointLayoutError(
            f"checkpoint {where} (saved by position) holds {len(theirs)} arrays, this state "
            f"{len(ours)}: it was saved from another layout; start without --resume")


def _from_positions(like: Any, raw: Any) -> Any:
    values = iter(jax.tree.leaves(raw))
    leaves, treedef = jax.tree.flatten(like)
    out = [jax.numpy.asarray(next(values)) if np.size(x) else x for x in leaves]
    return jax.tree.unflatten(treedef, out)


def _first_line(error: Exception) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}"[:200]


def _to_numpy(tree: Any) -> Any:
    return jax.tree.map(np.asarray, tree)


def _abstract(tree: Any) -> Any:
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(*_spec(x)), tree)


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
            if like is not None:
                check_layout(ckptr.metadata(path).item_metadata.tree, like, path)
            return ckptr.restore(path, _abstract(like) if like is not None else None)
    except CheckpointLayoutError:
        raise
    except Exception as e:  # a damaged checkpoint: name it, not orbax's internals
        raise CheckpointError(f"checkpoint {path} cannot be read ({_first_line(e)})") from e
