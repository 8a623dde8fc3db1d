"""Run directories: ``runs/<name>/`` with config.json, metrics.jsonl, figures/, report.md.

A run directory is never silently overwritten: opening an existing, non-empty one needs
``resume=True`` (and then its stored config must match), otherwise :class:`RunDirError`.
"""

from __future__ import annotations

import dataclasses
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
        append_jsonl(self.metrics_path, metrics)

    def write_json(self, name: str, data: Any) -> pathlib.Path:
        """``data`` as strict JSON (NaN and infinities written as null) to ``name``."""
        out = self.path / name
        atomic_write_text(out, json.dumps(json_safe(data), indent=2, sort_keys=True,
                                          allow_nan=False))
        return out


def _json_default(x):
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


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
    os.replace(tmp, path)


def append_jsonl(path: os.PathLike, record: dict) -> None:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(record, default=_json_default) + "\n")
        f.flush()


def read_jsonl(path: os.PathLike) -> list[dict]:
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
    code retired them unread (``config.RETIRED_KEYS``)."""
    if defaults is None:
        defaults = _defaults()
    a, b, d = _flatten(old), _flatten(new), _flatten(defaults)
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
    run = RunDir(path, resumed=exists)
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
