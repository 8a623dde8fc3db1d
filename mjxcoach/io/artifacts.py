"""Where shipped artifacts live: package data under ``mjxcoach/checkpoints/``.

Found with :mod:`importlib.resources`, so an installed wheel finds them as a clone does:

* ``experts/``: the expert population (``mjxcoach.rl.population``), loaded by the expert stage
  (``rl.shipped``, ``--from-checkpoint``), the skills stage and the notebooks;
* ``skills/``: the skill library (``skills.json``, ``regions.json``, ``config.json``), loaded by
  the skills stage (``--from-checkpoint``) and the study.
"""

from __future__ import annotations

import importlib.resources
import os
import pathlib


def root() -> pathlib.Path:
    """The folder of shipped artifacts (the package data folder ``checkpoints``)."""
    return pathlib.Path(str(importlib.resources.files("mjxcoach") / "checkpoints"))


def shipped(name: str) -> pathlib.Path:
    """A shipped artifact's path (``"experts"``, ``"skills"``, ``"skills/skills.json"``); it
    may not exist (a checkout or build without it)."""
    return root() / name


def shown(path: os.PathLike) -> str:
    """``path`` as a report shows it: from the folder holding the package (e.g.
    ``mjxcoach/checkpoints/skills/skills.json``) when it is under it, else as given."""
    path = pathlib.Path(path)
    base = pathlib.Path(str(importlib.resources.files("mjxcoach"))).resolve().parent
    resolved = path.resolve()
    return str(resolved.relative_to(base)) if resolved.is_relative_to(base) else str(path)
