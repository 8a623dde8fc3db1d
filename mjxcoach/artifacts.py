"""Where the shipped expert population and skill library are, and whether an artifact fits
this run: the layer below the packages that find and load them.

Shipped artifacts are package data under ``mjxcoach/checkpoints/`` (found with
:mod:`importlib.resources`, so an installed wheel finds them as a clone does):

* ``experts/``: the expert population (``mjxcoach.rl.population``);
* ``skills/``: the skill library (``skills.json``, ``regions.json``, ``config.json``,
  ``skills_sheet.png``).

Each is found and loaded by the package whose format it is, in one documented order each, and
imports nothing of theirs (this module imports only the config):

* **the expert population the expert stage evaluates instead of training**
  (``mjxcoach.rl.population.load_shipped_population``; whether it does is the stage's
  ``rl.shipped`` rule);
* **the experts a stage rolls out** (``mjxcoach.skills.collect.find_experts``, the skills
  stage): ``skills.expert_checkpoint`` where set (a population's ``experts/``, one expert's
  folder, or a run directory holding either), else the population trained in the same run
  (where its weakest expert repels at least ``skills.min_expert_success`` of held-out serves),
  else the shipped population, else none (the caller's scripted striker stands in);
* **the skill library of a study** (``mjxcoach.skills.library.find_library``, the study stage):
  the skills stage of the same run, else the shipped library where it was discovered on this
  run's table, else the synthetic library (``mjxcoach.skills.library.synthetic_library``);
  ``mjxcoach.skills.library.coach_library``: a library named by ``--library`` first.

Each finder returns where it found what it returns as an :class:`Origin` (values; the stages'
reports write the words). An artifact fits when the sim fields in :data:`MUST_MATCH` are this
run's (the table, goal, serve distance, arm and control step it was made on) and, for an expert,
when its network's observation and action sizes are those of this run's env
(``mjxcoach.rl.networks.check_fits``). Each refusal names the field, both values and what to
run instead.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import os
import pathlib

from mjxcoach import config as config_lib

EXPERTS_DIR = "experts"
SKILLS_DIR = "skills"
# the files of a shipped skill library: name in skills/ -> path inside a run directory
LIBRARY_FILES = {"skills.json": "skills.json", "regions.json": "regions.json",
                 "skills_sheet.png": "figures/skills_sheet.png"}
# fields of the sim config an artifact must have been made with to be used in this run's env.
# Not the coach's mallet (sim.coach) nor the hand's reach (sim.hand.max_x), which the shipped
# artifacts predate: in their default places neither changes what an expert or a skill does
# (the mallet stands behind the mid-table goal, off every path that scores; strikes are made on
# the learner's hitting line; tests/test_checkpoints.py plays the shipped skills with and
# without the mallet). A mallet moved beside the goal can block banks: make a run's own.
MUST_MATCH = ("table.length", "table.width", "goal.center", "goal.size",
              "serve.distance_from_coach_end", "expert.link_lengths", "expert.base_x",
              "physics.control_dt")


@dataclasses.dataclass(frozen=True)
class Origin:
    """Where ``skills.collect.find_experts``, ``skills.library.find_library`` or
    ``skills.library.coach_library`` found what it returns (values: each stage's report puts
    them in words).

    ``kind``: ``"named"`` (``skills.expert_checkpoint`` or ``--library``), ``"run"`` (a stage
    of the same run), ``"shipped"``, ``"synthetic"`` (a library made for this run) or
    ``"none"`` (no expert: the caller's scripted striker stands in). ``path``: the folder or
    file (None for synthetic and none), ``shown``: that path as a report shows it
    (:func:`shown`). ``families``: the experts' shot families. ``passed_over``: why a candidate
    before it was not used, ``(the candidate as shown, field, this run's value, the
    candidate's)``: the shipped library's table (``"sim.table.length"``, ...), or
    ``"skills.min_expert_success"`` with the run's weakest expert's success as the candidate's
    value; None where none was passed over (a synthetic library then means that no skills.json
    was found)."""

    kind: str
    path: pathlib.Path | None = None
    shown: str | None = None
    families: tuple[str, ...] = ()
    passed_over: tuple | None = None


class ArtifactError(config_lib.InputError):
    """An expert or skill library that is missing or does not fit this run (one line: what,
    where, and what to run instead)."""


# ------------------------------------------------------------------------------------ paths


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


# ------------------------------------------------------------------------------ fit checks


def table_mismatch(sim, other_sim):
    """(key, ours, theirs) of the first :data:`MUST_MATCH` field where the sim sections
    ``sim`` and ``other_sim`` differ, else Nones."""
    for key in MUST_MATCH:
        ours, theirs = sim, other_sim
        for part in key.split("."):
            ours, theirs = ours[part], theirs[part]
        if ours != theirs:
            return key, ours, theirs
    return None, None, None


def library_table_mismatch(sim, folder: os.PathLike | None = None):
    """:func:`table_mismatch` of the sim section ``sim`` against the one a library folder
    (default: the shipped one) was discovered with (its ``config.json``); Nones where the
    folder has none."""
    path = pathlib.Path(folder if folder is not None else shipped(SKILLS_DIR)) / "config.json"
    if not path.exists():
        return None, None, None
    return table_mismatch(sim, config_lib.from_json(path.read_text()).sim)
