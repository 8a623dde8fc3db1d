"""Skill library: K teachable sub-skills, each a (serve s0, hitting state s_h) pair.

``skills.json`` (the public format) is a JSON list with one object per skill::

    [{"s0": [x, y, vx, vy], "s_h": [x, y, vx, vy], "support": 12, "expert_success": 0.95,
      "family": "bank_left", "path": [[x, y], ...]}, ...]

``s0`` is the puck state of the coach's serve, ``s_h`` the puck state right after the expert's hit
(table frame, metres and m/s), ``support`` how many expert repels the skill summarises,
``expert_success`` the expert's success rate on it, ``family`` the shot family of its path
(``direct``, ``bank_left`` off the +y rim, ``bank_right`` off the -y rim) and ``path`` the
puck's expected path from ``s_h`` to the goal (the hitting position, each rim bounce, the goal
entry; ``mjxcoach.sim.analytic.trace``). The skills stage (VQ-VAE) writes it; until then
:func:`synthetic_library` makes a plausible one from the analytic round model.

**A skill a learner can execute.** The expert hits the puck where its arm meets it; a person
meets it elsewhere (the study's learners on their own hitting line) and sees only the picture:
the serve, the expert's hitting state as an arrow and its path to the goal. A player who meets
the served puck at ``p`` reads the picture (:func:`~mjxcoach.sim.analytic.picture_angle`):
it plays the drawn family from ``p`` (straight at the goal, or at the goal's mirror image in
the rim the path touches) at the arrow's speed, or copies the arrow's direction, or a mix
(the learner's ``copying``). Every shipped skill read so without noise scores in both round
models (``tests/test_checkpoints.py``); the arrows that miss when copied as drawn are listed
by :func:`reading_misses` and in the skills report.
"""

from __future__ import annotations

import functools
import json
import math
import os
import pathlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from mjxcoach import artifacts
from mjxcoach.config import InputError
from mjxcoach.io.rundir import atomic_write_text, json_text
from mjxcoach.sim import analytic

FAMILIES = analytic.FAMILIES  # ("direct", "bank_left", "bank_right")


class SkillLibrary(NamedTuple):
    """K teachable skills: a serve and the hitting state an expert repelled it with (positions
    in m, velocities in m/s, table frame), their data support and the expert's success near
    the serve, and the shot family."""

    s0: jax.Array  # (K, 4) serve: x, y, vx, vy
    s_h: jax.Array  # (K, 4) hitting state: x, y, vx, vy
    support: jax.Array  # (K,)
    expert_success: jax.Array  # (K,)
    family: jax.Array  # (K,) int32 index in FAMILIES

    @property
    def num_skills(self) -> int:
        return int(np.shape(self.s0)[0])


class LibraryError(InputError):
    """A skills.json file is malformed; the message names the skill and field."""


@functools.partial(jax.jit, static_argnums=0)
def _trace_all(spec: analytic.TableSpec, position, velocity) -> analytic.Path:
    """:func:`~mjxcoach.sim.analytic.trace` of each row, compiled once per table and shape
    (vmapped eagerly, each of its operations would compile on its own)."""
    return jax.vmap(analytic.trace, (None, 0, 0))(spec, position, velocity)


def skill_paths(spec: analytic.TableSpec, library: SkillLibrary) -> list[list[list[float]]]:
    """Per skill, its expected path from ``s_h``: the hitting position, each event (rim bounce)
    before the goal, the goal entry (:func:`mjxcoach.sim.analytic.trace`)."""
    paths = _trace_all(spec, library.s_h[:, :2], library.s_h[:, 2:])
    out = []
    for k in range(library.num_skills):
        pts = [np.asarray(library.s_h[k, :2])]
        events = np.asarray(paths.events[k])
        pts += [e for e in events if np.all(np.isfinite(e))]
        entry = np.asarray(paths.entry[k])
        if np.all(np.isfinite(entry)):
            pts.append(entry)
        out.append([[round(float(v), 4) for v in p] for p in pts])
    return out


def path_families(spec: analytic.TableSpec, s_h) -> jax.Array:
    """(K,) family index of the path from each hitting state (K, 4); -1 where it misses."""
    s_h = jnp.asarray(s_h, jnp.float32)
    return _trace_all(spec, s_h[:, :2], s_h[:, 2:]).family


@functools.partial(jax.jit, static_argnums=0)
def learner_hitting_states(spec: analytic.TableSpec, library: SkillLibrary,
                           copying: float = 0.0) -> jax.Array:
    """(K, 4) each skill as a player who meets its serve on ``spec.hit_x`` reads it off the
    picture and executes it without noise: the contact point and the strike of the arrow's
    speed at :func:`~mjxcoach.sim.analytic.picture_angle` (``copying`` 0: the drawn family
    from one's own contact point; 1: the arrow's direction copied)."""
    hits = jax.vmap(analytic.serve_to_hit, (None, 0))(spec, library.s0[:, 2:])
    speed = jnp.linalg.norm(library.s_h[:, 2:], axis=-1)
    angle = analytic.picture_angle(spec, hits.position, library.s_h[:, 2:], library.family,
                                   copying)
    strike = speed[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    return jnp.concatenate([hits.position, strike], -1)


def missed_when_read(spec: analytic.TableSpec, library: SkillLibrary,
                     copying: float = 0.0) -> np.ndarray:
    """Indices of the skills that miss the goal (analytic round model) when a noise-free
    player on the learner's hitting line reads their picture with ``copying``
    (:func:`learner_hitting_states`): 0 plays the drawn family from there, 1 copies the arrow
    as drawn."""
    return np.flatnonzero(~np.asarray(_read_scores(spec, library, copying)))


@functools.partial(jax.jit, static_argnums=0)
def _read_scores(spec: analytic.TableSpec, library: SkillLibrary, copying) -> jax.Array:
    """(K,) whether each skill scores when read with ``copying`` (one program per table)."""
    executed = learner_hitting_states(spec, library, copying)
    return jax.vmap(analytic.round_outcome, (None, 0, 0))(spec, library.s0[:, 2:],
                                                          executed[:, 2:])


def reading_misses(spec: analytic.TableSpec, library: SkillLibrary) -> dict:
    """``{"read": [...], "copied": [...]}``: the skills that miss when their family is played
    from the learner's contact point, and when their arrow is copied as drawn."""
    return {"read": [int(k) for k in missed_when_read(spec, library, 0.0)],
            "copied": [int(k) for k in missed_when_read(spec, library, 1.0)]}


def skill_records(library: SkillLibrary) -> list[dict]:
    """The library as :func:`load_json` reads it (``s0``, ``s_h``, ``support``,
    ``expert_success``, ``family``; no ``path``, which needs the table)."""
    return [{"s0": [float(v) for v in np.asarray(library.s0[k])],
             "s_h": [float(v) for v in np.asarray(library.s_h[k])],
             "support": int(library.support[k]),
             "expert_success": float(library.expert_success[k]),
             "family": FAMILIES[int(library.family[k])]} for k in range(library.num_skills)]


def save_json(library: SkillLibrary, path: os.PathLike, spec: analytic.TableSpec
              ) -> pathlib.Path:
    """Write ``skills.json``; ``spec`` (the table the library was found on) gives the paths."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    skills = [{**record, "path": path}
              for record, path in zip(skill_records(library), skill_paths(spec, library))]
    atomic_write_text(path, json_text(skills, indent=2))
    return path


def load_json(path: os.PathLike) -> SkillLibrary:
    """A ``skills.json`` (as :func:`save_json` writes it) -> :class:`SkillLibrary`; a file
    that is not one is refused naming what is wrong (:class:`~mjxcoach.config.InputError`)."""
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise LibraryError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, list) or not data:
        raise LibraryError(f"{path}: must be a non-empty JSON list of skills")
    s0, s_h, support, success, family = [], [], [], [], []
    for k, skill in enumerate(data):
        where = f"{path}: skill {k}"
        if not isinstance(skill, dict):
            raise LibraryError(f"{where}: must be an object with s0, s_h, support, "
                               "expert_success, family")
        for field in ("s0", "s_h", "support", "expert_success", "family"):
            if field not in skill:
                raise LibraryError(f"{where}: missing field {field!r}")
        for field, out in (("s0", s0), ("s_h", s_h)):
            value = skill[field]
            ok = isinstance(value, list) and len(value) == 4 and all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in value)
            if not ok:
                raise LibraryError(f"{where}: field {field!r}={value!r} must be 4 finite numbers "
                                   "[x, y, vx, vy]")
            out.append(value)
        sup = skill["support"]
        if not isinstance(sup, int) or isinstance(sup, bool) or sup < 0:
            raise LibraryError(f"{where}: field 'support'={sup!r} must be an integer >= 0")
        es = skill["expert_success"]
        if not isinstance(es, int | float) or isinstance(es, bool) or not 0 <= es <= 1:
            raise LibraryError(f"{where}: field 'expert_success'={es!r} must be in [0, 1]")
        fam = skill["family"]
        if fam not in FAMILIES:
            raise LibraryError(f"{where}: field 'family'={fam!r} must be one of "
                               f"{', '.join(FAMILIES)}")
        support.append(sup)
        success.append(es)
        family.append(FAMILIES.index(fam))
    return SkillLibrary(jnp.asarray(s0, jnp.float32), jnp.asarray(s_h, jnp.float32),
                        jnp.asarray(support, jnp.int32), jnp.asarray(success, jnp.float32),
                        jnp.asarray(family, jnp.int32))


def synthetic_library(sim: ml_collections.ConfigDict, n: int = 15, key: jax.Array | None = None,
                      bank_fraction: float = 0.4, num_checks: int = 64) -> SkillLibrary:
    """A plausible library from the analytic round model, for tests and examples that need one
    without experts (a discovered library comes from :func:`mjxcoach.skills.build_library`).

    Serves spread over the serve range (a jittered grid); each hitting state is where that serve
    reaches the learner's hitting line, with a strike aimed at the goal centre either directly or
    banked off the nearer side rim (``bank_fraction`` of the skills). ``expert_success`` is the
    analytic success rate of that strike under a small angular noise (0.02 rad, ``num_checks``
    draws); ``support`` is a made-up count proportional to it. ``sim`` is the sim section.
    """

    key = jax.random.PRNGKey(0) if key is None else key
    spec = analytic.table_spec(sim)
    serve = (tuple(sim.serve.speed_x), tuple(sim.serve.vy))
    s0, s_h, success, family = _synthetic(spec, serve, key, n, int(round(bank_fraction * n)),
                                          num_checks)
    support = jnp.round(10 + 40 * success).astype(jnp.int32)
    return SkillLibrary(s0.astype(jnp.float32), s_h.astype(jnp.float32), support,
                        success.astype(jnp.float32), family.astype(jnp.int32))


@functools.partial(jax.jit, static_argnums=(0, 1, 3, 4, 5))
def _synthetic(spec, serve, key, n, num_bank, num_checks):

    (lo, hi), (vy_lo, vy_hi) = serve
    k_grid, k_bank, k_speed, k_noise = jax.random.split(key, 4)
    u = (jnp.arange(n) + jax.random.uniform(k_grid, (n,))) / n  # stratified in |vx|
    golden = jnp.mod(jnp.arange(n) * 0.618034 + 0.5 / n, 1.0)  # spread in vy
    serve_v = jnp.stack([-(lo + (hi - lo) * u), vy_lo + (vy_hi - vy_lo) * golden], -1)
    hit = jax.vmap(analytic.serve_to_hit, (None, 0))(spec, serve_v)
    banked = jnp.zeros(n, bool).at[jax.random.permutation(k_bank, n)[:num_bank]].set(True)
    speed = 1.3 + 0.5 * jax.random.uniform(k_speed, (n,))
    angle = jnp.where(banked, analytic.bank_angle(spec, hit.position),
                      analytic.direct_angle(spec, hit.position))
    strike_v = speed[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    noise = 0.02 * jax.random.normal(k_noise, (n, num_checks))

    def success_rate(h, a, s, eps):
        def one(e):
            v = s * jnp.stack([jnp.cos(a + e), jnp.sin(a + e)])
            return analytic.strike_outcome(spec, h, v)
        return jnp.mean(jax.vmap(one)(eps).astype(jnp.float32))

    success = jax.vmap(success_rate)(hit, angle, speed, noise)
    s0 = jnp.concatenate([jnp.tile(jnp.array([spec.serve_x, 0.0]), (n, 1)), serve_v], -1)
    s_h = jnp.concatenate([hit.position, strike_v], -1)
    side = jnp.where(hit.position[:, 1] >= 0, 1, -1)  # bank_angle's default rim
    family = analytic.family_of_side(jnp.where(banked, side, 0))
    return s0, s_h, success, family


# ---------------------------------------- finding a library (mjxcoach.artifacts' order)


def check_library_folder(config, folder: os.PathLike | None = None):
    """The skill library in ``folder`` (default: the shipped one), with every
    ``artifacts.LIBRARY_FILES`` present and discovered on this run's table; else an
    ``artifacts.ArtifactError``."""
    shipped = artifacts.shipped(artifacts.SKILLS_DIR)
    folder = pathlib.Path(folder if folder is not None else shipped)
    missing = [name for name in artifacts.LIBRARY_FILES if not (folder / name).exists()]
    if missing:
        raise artifacts.ArtifactError(
            f"--from-checkpoint: no shipped skill library at {folder} (missing "
            f"{', '.join(missing)}); discover one with `python train.py skills --preset paper` "
            "and copy its run's skills.json, regions.json, config.json and "
            "figures/skills_sheet.png there, or run without --from-checkpoint")
    lib = load_json(folder / "skills.json")  # validated before anything is used
    key, ours, theirs = artifacts.library_table_mismatch(config.sim, folder)
    if key is not None:
        raise artifacts.ArtifactError(
            f"--from-checkpoint: the shipped skill library at {folder} was discovered with "
            f"sim.{key}={theirs!r} but this run has sim.{key}={ours!r}: run with "
            f"--set sim.{key}={theirs!r}, or without --from-checkpoint to discover skills "
            "for this table")
    return lib


def find_library(config, run_skills: os.PathLike | None = None):
    """``(library, origin)`` in ``mjxcoach.artifacts``' order (``origin``: an
    ``artifacts.Origin``): the skills stage of the same run (``run_skills``: its directory, if
    any), else the shipped library where it was discovered on this run's table, else the
    synthetic library."""
    candidates = ([("run", pathlib.Path(run_skills) / "skills.json")] if run_skills else []) + [
        ("shipped", artifacts.shipped(f"{artifacts.SKILLS_DIR}/skills.json"))]
    passed_over = None
    for kind, path in candidates:
        if not path.exists():
            continue
        if kind == "shipped":
            # the shipped library holds serves and hitting states of its own table
            field, ours, theirs = artifacts.library_table_mismatch(config.sim, path.parent)
            if field is not None:
                passed_over = (artifacts.shown(path), f"sim.{field}", ours, theirs)
                continue
        return load_json(path), artifacts.Origin(kind, path, artifacts.shown(path))
    key = jax.random.PRNGKey(config.seed + 1)
    lib = synthetic_library(config.sim, config.teach.library.num_synthetic, key,
                            config.teach.library.bank_fraction)
    return lib, artifacts.Origin("synthetic", passed_over=passed_over)


def coach_library(config, path: os.PathLike | None = None):
    """``(library, origin)`` for the browser coach and ``study --library``: the skills.json at
    ``path`` (the file, or the folder holding it; checked against this run's table when its
    folder holds the config it was discovered with), else :func:`find_library`'s."""
    if path is None:
        return find_library(config)
    path = pathlib.Path(path)
    file = path / "skills.json" if path.is_dir() else path
    if not file.exists():
        raise artifacts.ArtifactError(f"--library {path}: no skills.json there")
    key, ours, theirs = artifacts.library_table_mismatch(config.sim, file.parent)
    if key is not None:
        raise artifacts.ArtifactError(
            f"--library {path}: discovered with sim.{key}={theirs!r} but this study has "
            f"sim.{key}={ours!r}: run with --set sim.{key}={theirs!r}")
    return load_json(file), artifacts.Origin("named", file, artifacts.shown(file))
