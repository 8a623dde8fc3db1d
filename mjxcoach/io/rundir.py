"""Run directories: ``runs/<name>/`` with config.json, metrics.jsonl, figures/, report.md
(and, with ``io.tensorboard``, TensorBoard scalars under ``tensorboard/``: the
``tensorboard`` extra's tensorboardX).

A run directory is never silently overwritten: opening an existing, non-empty one needs
``resume=True`` (and then its stored config must match), otherwise :class:`RunDirError`.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import os
import pathlib
import tempfile
from typing import Any

import ml_collections

from mjxcoach import config as config_lib


class RunDirError(RuntimeError):
    """The run directory cannot be used as asked (exists, or holds a different config)."""


@dataclasses.dataclass(frozen=True)
class RunDir:
    path: pathlib.Path
    resumed: bool = False  # opened with files already in it (a resume), not created fresh
    tensorboard: bool = False  # io.tensorboard: log() also writes TensorBoard scalars

    @property
    def config_path(self) -> pathlib.Path:
        return self.path / "config.json"

    @property
    def metrics_path(self) -> pathlib.Path:
        return self.path / "metrics.jsonl"

    @property
    def figures(self) -> pathlib.Path:
        return self.path / "figures"

    @property
    def report_path(self) -> pathlib.Path:
        return self.path / "report.md"

    def sub(self, name: str) -> pathlib.Path:
        """A sub-folder (created) of the run directory, e.g. ``checkpoints``."""
        out = self.path / name
        out.mkdir(parents=True, exist_ok=True)
        return out

    def log(self, **metrics: Any) -> None:
        """One line of ``metrics.jsonl`` (strict JSON); with ``io.tensorboard`` also a
        TensorBoard scalar per numeric field, under ``tensorboard/``."""
        append_jsonl(self.metrics_path, metrics)
        if self.tensorboard:
            _tensorboard_scalars(self.path / "tensorboard", metrics)

    def close(self) -> None:
        """Close this run's TensorBoard writer, if one is open (the pipeline does at the end of
        each stage; a later :meth:`log` opens a new events file)."""
        writer = _WRITERS.pop(str(self.path / "tensorboard"), None)
        if writer is not None:
            writer[0].close()

    def __enter__(self) -> RunDir:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def write_json(self, name: str, data: Any) -> pathlib.Path:
        """``data`` as strict JSON (NaN and infinities written as null) to ``name``."""
        out = self.path / name
        atomic_write_text(out, json_text(data, indent=2, sort_keys=True))
        return out


def json_text(data: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`json_safe` ``(data)``: strict JSON (arrays as lists, NaN and
    infinities as null) that any reader accepts."""
    return json.dumps(json_safe(data), allow_nan=False, **kwargs)


# fields that give a metrics line its x axis in TensorBoard, first present wins
STEP_FIELDS = ("env_steps", "step", "update", "iteration", "round", "chunk")
_WRITERS: dict = {}


def _tensorboard_scalars(folder: pathlib.Path, metrics: dict) -> None:
    """Each finite numeric field of ``metrics`` as a scalar (tensorboardX's ``SummaryWriter``,
    which writes from a thread of its own: on disk within a second, and all of it when the run
    is closed; ``metrics.jsonl`` is written through); a population member's line (with a
    ``seed`` field) goes under ``<field>/member_<seed>``."""
    key = str(folder)
    if key not in _WRITERS:
        from tensorboardX import SummaryWriter  # noqa: PLC0415 (the tensorboard extra)

        folder.mkdir(parents=True, exist_ok=True)
        _WRITERS[key] = [SummaryWriter(logdir=key, flush_secs=1), 0]
    writer, count = _WRITERS[key]
    field = next((f for f in STEP_FIELDS if isinstance(metrics.get(f), int | float)
                  and not isinstance(metrics.get(f), bool)), None)
    step = count if field is None else int(metrics[field])
    suffix = f"/member_{metrics['seed']}" if "seed" in metrics else ""
    for name, value in json_safe(metrics).items():
        if (isinstance(value, int | float) and not isinstance(value, bool)
                and name not in ("seed", field)):
            writer.add_scalar(name + suffix, value, global_step=step)
    _WRITERS[key][1] = count + 1


TENSORBOARD_EXTRA = "io.tensorboard=true needs tensorboardX: pip install 'mjxcoach[tensorboard]'"


def json_safe(v: Any) -> Any:
    """``v`` with arrays as lists and every non-finite float (NaN: undefined, e.g. a correlation
    of a constant series) as None, so that it is strict JSON (null) for any reader."""
    if hasattr(v, "tolist"):  # NumPy / JAX arrays and scalars
        v = v.tolist()
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def atomic_write_text(path: os.PathLike, text: str) -> None:
    """Write via a temporary file + rename, so an interrupted write never leaves half a file."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o666 & ~_UMASK)  # what open() would give (mkstemp makes it 0600)
    os.replace(tmp, path)


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once, at import, before any writer thread runs


def append_jsonl(path: os.PathLike, record: dict) -> None:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json_text(record) + "\n")
        f.flush()


def read_jsonl(path: os.PathLike) -> list[dict]:
    """Every record of a ``metrics.jsonl`` (a line cut by an interruption is skipped); [] when
    the file does not exist."""
    path = pathlib.Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by an interruption
                continue
    return out


def _flatten(tree: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _defaults() -> dict:
    """The default config as its JSON tree (the values ``config.json`` holds)."""
    return json.loads(config_lib.to_json(config_lib.default_config()))


def config_changes(old: dict, new: dict, defaults: dict | None = None) -> list[str]:
    """Dotted keys whose values differ between a run's saved config and ``new``.

    A key that only ``new`` has was added by a newer version of the code; its default value
    (``defaults``, by default :func:`mjxcoach.config.default_config`) is the one under which the
    code behaves as it did before the key existed, so it counts only when ``new`` sets another
    value (a preset or ``--set``): e.g. a paper run saved before ``rl.ppo.reset_every`` resumes
    only with ``--set rl.ppo.reset_every=1``. Keys that only ``old`` has count too, unless the
    code retired them unread (``config.RETIRED_KEYS``). Sections that only say how a run writes
    (``config.OUTPUT_ONLY``: ``io``) never count."""
    if defaults is None:
        defaults = _defaults()
    a, b, d = (
        {k: v for k, v in _flatten(tree).items()
         if k.split(".", 1)[0] not in config_lib.OUTPUT_ONLY}
        for tree in (old, new, defaults))
    removed = [k for k in a if k not in b and k not in config_lib.RETIRED_KEYS]
    differ = [k for k in a if k in b and a[k] != b[k]]
    added = [k for k in b if k not in a and k in d and b[k] != d[k]]
    return sorted(removed + differ + added)


def open_run_dir(
    path: os.PathLike, config: ml_collections.ConfigDict | None = None, resume: bool = False
) -> RunDir:
    """Create (or, with ``resume``, reopen) a run directory and write ``config.json``."""
    path = pathlib.Path(path)
    exists = path.exists() and any(path.iterdir())
    tensorboard = bool(config is not None and "io" in config and config.io.tensorboard)
    if tensorboard and importlib.util.find_spec("tensorboardX") is None:
        raise config_lib.InputError(TENSORBOARD_EXTRA)
    run = RunDir(path, resumed=exists, tensorboard=tensorboard)
    if exists and not resume:
        raise RunDirError(
            f"run directory {run.path} already exists; pass --resume to continue it "
            "or --run-dir to write somewhere else"
        )
    run.path.mkdir(parents=True, exist_ok=True)
    run.figures.mkdir(exist_ok=True)
    if config is not None:
        text = config_lib.to_json(config)
        if exists and run.config_path.exists():
            saved = json.loads(run.config_path.read_text())
            defaults = _defaults()
            changed = config_changes(saved, json.loads(text), defaults)
            if changed:
                shown = ", ".join(changed[:5]) + (" ..." if len(changed) > 5 else "")
                added, flat_defaults = set(changed) - set(_flatten(saved)), _flatten(defaults)
                hint = "".join(f" --set {k}={json.dumps(flat_defaults[k], separators=(',', ':'))}"
                               for k in sorted(added))  # no spaces: one shell word each
                hint = (f" (added since the run began; to resume as it ran:{hint})"
                        if added else "")
                raise RunDirError(
                    f"cannot resume {run.path}: its config.json differs from this run's config "
                    f"in {shown}{hint}; resume with the same --preset/--set, or use a new "
                    "--run-dir"
                )
        atomic_write_text(run.config_path, text)  # on resume: adds keys a newer version added
    return run


def fresh_run_path(base: os.PathLike) -> pathlib.Path:
    """``base`` if unused, else ``base-1``, ``base-2``, ... (the first that is unused)."""
    base = pathlib.Path(base)
    if not base.exists() or not any(base.iterdir()):
        return base
    i = 1
    while True:
        cand = base.with_name(f"{base.name}-{i}")
        if not cand.exists() or not any(cand.iterdir()):
            return cand
        i += 1
