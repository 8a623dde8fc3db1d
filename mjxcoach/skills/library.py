"""Skill library: K teachable sub-skills, each a (serve s0, hitting state s_h) pair.

``skills.json`` (DESIGN.md) is a JSON list with one object per skill::

    [{"s0": [x, y, vx, vy], "s_h": [x, y, vx, vy], "support": 12, "expert_success": 0.95}, ...]

``s0`` is the puck state of the coach's serve, ``s_h`` the puck state right after the expert's hit
(table frame, metres and m/s), ``support`` how many expert repels the skill summarises, and
``expert_success`` the expert's success rate on it. The skills stage (VQ-VAE) writes it; until
then :func:`synthetic_library` makes a plausible one from the analytic round model.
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
import numpy as np

from mjxcoach.config import InputError
from mjxcoach.sim import analytic


class SkillLibrary(NamedTuple):
    s0: jax.Array  # (K, 4) serve: x, y, vx, vy
    s_h: jax.Array  # (K, 4) hitting state: x, y, vx, vy
    support: jax.Array  # (K,)
    expert_success: jax.Array  # (K,)

    @property
    def num_skills(self) -> int:
        return int(np.shape(self.s0)[0])


class LibraryError(InputError):
    """A skills.json file is malformed; the message names the skill and field."""


def save_json(library: SkillLibrary, path: os.PathLike) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    skills = [
        {"s0": [float(v) for v in np.asarray(library.s0[k])],
         "s_h": [float(v) for v in np.asarray(library.s_h[k])],
         "support": int(np.asarray(library.support[k])),
         "expert_success": float(np.asarray(library.expert_success[k]))}
        for k in range(library.num_skills)
    ]
    path.write_text(json.dumps(skills, indent=2))
    return path


def load_json(path: os.PathLike) -> SkillLibrary:
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise LibraryError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, list) or not data:
        raise LibraryError(f"{path}: must be a non-empty JSON list of skills")
    s0, s_h, support, success = [], [], [], []
    for k, skill in enumerate(data):
        where = f"{path}: skill {k}"
        if not isinstance(skill, dict):
            raise LibraryError(f"{where}: must be an object with s0, s_h, support, expert_success")
        for field in ("s0", "s_h", "support", "expert_success"):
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
        support.append(sup)
        success.append(es)
    return SkillLibrary(jnp.asarray(s0, jnp.float32), jnp.asarray(s_h, jnp.float32),
                        jnp.asarray(support, jnp.int32), jnp.asarray(success, jnp.float32))


def synthetic_library(config, n: int = 15, key: jax.Array | None = None,
                      bank_fraction: float = 0.4, num_checks: int = 64) -> SkillLibrary:
    """A plausible library from the analytic round model, until the VQ-VAE exists.

    Serves spread over the serve range (a jittered grid); each hitting state is where that serve
    reaches the learner's hitting line, with a strike aimed at the goal centre either directly or
    banked off the nearer side rim (``bank_fraction`` of the skills). ``expert_success`` is the
    analytic success rate of that strike under a small angular noise (0.02 rad, ``num_checks``
    draws); ``support`` is a made-up count proportional to it. ``config`` is the whole config.
    """

    key = jax.random.PRNGKey(0) if key is None else key
    spec = analytic.table_spec(config.sim)
    serve = (tuple(config.sim.serve.speed_x), tuple(config.sim.serve.vy))
    s0, s_h, success = _synthetic(spec, serve, key, n, int(round(bank_fraction * n)), num_checks)
    support = jnp.round(10 + 40 * success).astype(jnp.int32)
    return SkillLibrary(s0.astype(jnp.float32), s_h.astype(jnp.float32), support,
                        success.astype(jnp.float32))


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
    return s0, s_h, success
