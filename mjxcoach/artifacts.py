"""Where the expert population and the skill library come from, and whether they fit this run.

Shipped artifacts are package data under ``mjxcoach/checkpoints/`` (found with
:mod:`importlib.resources`, so an installed wheel finds them as a clone does):

* ``experts/``: the expert population (``mjxcoach.rl.population``);
* ``skills/``: the skill library (``skills.json``, ``regions.json``, ``config.json``,
  ``skills_sheet.png``).

This module is the one place that finds and loads them, in one documented order each:

* **the expert population the expert stage evaluates instead of training**
  (:func:`load_shipped_population`; whether it does is the stage's ``rl.shipped`` rule);

* **the experts a stage rolls out** (:func:`find_experts`, the skills stage):
  ``skills.expert_checkpoint`` where set (a population's ``experts/``, one expert's folder, or a
  run directory holding either), else the population trained in the same run (where its
  weakest expert repels at least ``skills.min_expert_success`` of held-out serves), else the
  shipped population, else none (the caller's scripted striker stands in);
* **the skill library of a study** (:func:`find_library`, the study stage): the skills stage of
  the same run, else the shipped library where it was discovered on this run's table, else the
  synthetic library (``mjxcoach.skills.library.synthetic_library``).

An artifact fits when the sim fields in :data:`MUST_MATCH` are this run's (the table, goal,
serve distance, arm and control step it was made on) and, for an expert, when its network's
observation and action sizes are those of this run's env (``mjxcoach.rl.networks.check_fits``).
Each refusal names the field, both values and what to run instead.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import logging
import os
import pathlib

from mjxcoach import config as config_lib

log = logging.getLogger(__name__)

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
    """Where :func:`find_experts`, :func:`find_library` or :func:`coach_library` found what it
    returns (values: each stage's report puts them in words).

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


# ---------------------------------------------------------------------------------- experts


def expert_folder(path: os.PathLike) -> pathlib.Path | None:
    """The population (or single expert) folder at ``path``: itself, or the ``experts/`` of a
    run directory; None where there is none (a run that loaded the shipped population)."""
    from mjxcoach.rl import population  # noqa: PLC0415

    path = pathlib.Path(path)
    for folder in (path / EXPERTS_DIR, path):
        if population.is_population(folder) or (folder / "sizes.json").exists():
            return folder
    return None


def _load_members(folder: pathlib.Path):
    """(members, the config they were trained with, its env) of the population, or the one
    expert, saved in ``folder`` (one config and env for all members)."""
    from mjxcoach.rl import atacom, networks, population  # noqa: PLC0415

    if population.is_population(folder):
        members, _ = population.load(folder)
    else:
        expert, trained, network = networks.load_expert(folder)
        members = [population.Member(trained.sim.reward.aim, expert, trained, network)]
    trained = population.trained_config(members)
    return members, trained, atacom.build_env(trained)


def load_experts(folder: os.PathLike, config) -> list:
    """The members (``rl.population.Member``) of a saved population, or of one saved expert
    (its family: the ``sim.reward.aim`` it was trained with), checked to fit ``config``'s
    table (:data:`MUST_MATCH`) and their own env's observation and action sizes."""
    from mjxcoach.rl import networks  # noqa: PLC0415

    folder = pathlib.Path(folder)
    members, _, env = _load_members(folder)
    for m in members:
        key, ours, theirs = table_mismatch(config.sim, m.config.sim)
        if key is not None:
            raise ArtifactError(
                f"the expert at {folder} ({m.family}) was trained with sim.{key}={theirs!r} but "
                f"this run has sim.{key}={ours!r}: train experts for this table (python "
                f"train.py expert --set sim.{key}=...) or run with --set sim.{key}={theirs!r}")
        networks.check_fits(m.expert, env, folder)
    return members


def load_shipped_population(config, folder: os.PathLike | None = None):
    """-> (members, config to evaluate in): the shipped population (or the one in ``folder``),
    each expert checked against the env it was trained in.

    The config is the one the population was trained with (its env), with this run's
    ``rl.eval``.
    """
    from mjxcoach.rl import networks, population  # noqa: PLC0415

    folder = pathlib.Path(folder if folder is not None else shipped(EXPERTS_DIR))
    if not population.is_population(folder):
        raise ArtifactError(
            f"no shipped expert population at {folder}; train one with `python train.py "
            "expert --preset paper` and copy its run's experts/ folder there")
    members, trained, env = _load_members(folder)
    for m in members:
        networks.check_fits(m.expert, env, folder / m.family)
    with trained.unlocked():
        trained.rl.eval = config.rl.eval
    return members, trained


def _weakest_success(run_dir: pathlib.Path) -> float | None:
    path = run_dir / "eval.json"
    return json.loads(path.read_text())["success_rate"] if path.exists() else None


def find_experts(config, run_expert: os.PathLike | None = None):
    """``(origin, members)`` of the experts to roll out, in the module's order: an
    :class:`Origin` and the members (``rl.population.Member``), or ``(Origin("none", ...),
    None)`` where there is none.

    ``run_expert``: the expert stage's directory of the same run, if any.
    """
    candidates = []
    passed_over = None
    named = config.skills.expert_checkpoint
    if named:
        if expert_folder(named) is None:
            raise ArtifactError(
                f"skills.expert_checkpoint={named!r}: no expert there (expected an experts/ "
                "folder with population.json, or one expert's folder with sizes.json, "
                "config.json and params/, as `train.py expert` writes)")
        candidates.append(("named", pathlib.Path(named)))
    if run_expert is not None:
        score = _weakest_success(pathlib.Path(run_expert))
        least = config.skills.min_expert_success
        if score is not None and score < least:
            passed_over = (shown(run_expert), "skills.min_expert_success", least, score)
            log.warning("[skills] this run's experts repel %.0f%% of held-out serves (the "
                        "weakest; < skills.min_expert_success=%.0f%%): using the shipped "
                        "population, or the scripted striker where none ships, instead",
                        100 * score, 100 * least)
        else:
            candidates.append(("run", pathlib.Path(run_expert)))
    candidates.append(("shipped", shipped(EXPERTS_DIR)))
    for kind, path in candidates:
        folder = expert_folder(path)
        if folder is not None:
            members = load_experts(folder, config)
            families = tuple(m.family for m in members)
            return Origin(kind, folder, shown(folder), families, passed_over), members
    return Origin("none", passed_over=passed_over), None


# ---------------------------------------------------------------------------- skill library


def check_library_folder(config, folder: os.PathLike | None = None):
    """The skill library in ``folder`` (default: the shipped one), with every
    :data:`LIBRARY_FILES` present and discovered on this run's table; else an ArtifactError."""
    from mjxcoach.skills import library  # noqa: PLC0415

    folder = pathlib.Path(folder if folder is not None else shipped(SKILLS_DIR))
    missing = [name for name in LIBRARY_FILES if not (folder / name).exists()]
    if missing:
        raise ArtifactError(
            f"--from-checkpoint: no shipped skill library at {folder} (missing "
            f"{', '.join(missing)}); discover one with `python train.py skills --preset paper` "
            "and copy its run's skills.json, regions.json, config.json and "
            "figures/skills_sheet.png there, or run without --from-checkpoint")
    lib = library.load_json(folder / "skills.json")  # validated before anything is used
    key, ours, theirs = library_table_mismatch(config.sim, folder)
    if key is not None:
        raise ArtifactError(
            f"--from-checkpoint: the shipped skill library at {folder} was discovered with "
            f"sim.{key}={theirs!r} but this run has sim.{key}={ours!r}: run with "
            f"--set sim.{key}={theirs!r}, or without --from-checkpoint to discover skills "
            "for this table")
    return lib


def find_library(config, run_skills: os.PathLike | None = None):
    """``(library, origin)`` in the module's order (``origin``: an :class:`Origin`);
    ``run_skills``: the skills stage's directory of the same run, if any."""
    import jax  # noqa: PLC0415

    from mjxcoach.skills import library  # noqa: PLC0415

    candidates = ([("run", pathlib.Path(run_skills) / "skills.json")] if run_skills else []) + [
        ("shipped", shipped(f"{SKILLS_DIR}/skills.json"))]
    passed_over = None
    for kind, path in candidates:
        if not path.exists():
            continue
        if kind == "shipped":
            # the shipped library holds serves and hitting states of its own table
            field, ours, theirs = library_table_mismatch(config.sim, path.parent)
            if field is not None:
                passed_over = (shown(path), f"sim.{field}", ours, theirs)
                continue
        return library.load_json(path), Origin(kind, path, shown(path))
    key = jax.random.PRNGKey(config.seed + 1)
    lib = library.synthetic_library(config.sim, config.teach.library.num_synthetic, key,
                                    config.teach.library.bank_fraction)
    return lib, Origin("synthetic", passed_over=passed_over)


def coach_library(config, path: os.PathLike | None = None):
    """``(library, origin)`` for the browser coach and ``study --library``: the skills.json at
    ``path`` (the file, or the folder holding it; checked against this run's table when its
    folder holds the config it was discovered with), else :func:`find_library`'s."""
    from mjxcoach.skills import library  # noqa: PLC0415

    if path is None:
        return find_library(config)
    path = pathlib.Path(path)
    file = path / "skills.json" if path.is_dir() else path
    if not file.exists():
        raise ArtifactError(f"--library {path}: no skills.json there")
    key, ours, theirs = library_table_mismatch(config.sim, file.parent)
    if key is not None:
        raise ArtifactError(
            f"--library {path}: discovered with sim.{key}={theirs!r} but this study has "
            f"sim.{key}={ours!r}: run with --set sim.{key}={theirs!r}")
    return library.load_json(file), Origin("named", file, shown(file))
