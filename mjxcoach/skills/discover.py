"""From a trained VQ-VAE to the teachable skill library (paper section IV-B, last paragraph).

"After decoding the embedding into sub-skills, we merge similar sub-skills based on the state
similarity and sample 15 sub-skills for teaching." Here, from the successful repels of every
expert of the population pooled:

1. every code with support (at least one successful repel assigned to it) is decoded into a
   candidate skill (s0, s_h); its family is the family most of its repels have. A candidate
   whose decoded path (``mjxcoach.sim.analytic.trace`` from its s_h) misses the goal or takes
   another family (a code that mixes neighbouring shots decodes to a shot between them) is
   replaced by the nearest of its own repels of that family, so every skill's path scores;
2. candidates of one family closer than ``merge_threshold`` (RMS distance per feature, in
   normalised units) are merged greedily, most supported first, into their support-weighted
   mean;
3. ``num_skills`` are selected by farthest-point sampling over the whole normalised pair
   (serve and hitting state): first an equal share of them within each family present
   (starting from its most supported candidate), the rest over all candidates left, so every
   family the experts produce is represented and each is spread over the pair's range;
4. each skill's ``expert_success`` is the success rate, over the rolled-out serves nearest the
   skill's serve, of the experts aimed at its family (goals of that family; with no such expert,
   any goal of every player).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import ml_collections
import numpy as np

from mjxcoach.config import InputError
from mjxcoach.skills import vqvae
from mjxcoach.skills.library import FAMILIES, SkillLibrary, path_families

if TYPE_CHECKING:  # for annotations only
    from mjxcoach.sim.analytic import TableSpec
    from mjxcoach.skills.collect import Repels

STATE_DIM = 4  # (x, y, vx, vy)
_SERVE_VEL = slice(2, 4)  # s0's (vx, vy): the serve varies only in velocity


class SkillDiscoveryError(InputError):
    """The data or settings cannot give the requested library; the message says what to change."""


def candidate_skills(model, params, normalizer, data) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """Decoded codes (normalised units), their support over ``data`` (raw (N, 8)) and the
    index of the code each row is assigned to."""
    x = normalizer.normalize(np.asarray(data, np.float32))
    idx = np.asarray(vqvae.assign(model, params, x))
    decoded = np.asarray(vqvae.decode_codes(model, params))
    support = np.bincount(idx, minlength=decoded.shape[0])
    keep = support > 0
    return decoded[keep], support[keep], np.cumsum(keep)[idx] - 1


def majority(labels: np.ndarray, groups: np.ndarray, num_groups: int) -> np.ndarray:
    """The most frequent label (>= 0) in each group."""
    counts = np.zeros((num_groups, int(labels.max()) + 1), int)
    np.add.at(counts, (groups, labels), 1)
    return counts.argmax(1)


def merge_similar(states: np.ndarray, support: np.ndarray, threshold: float,
                  labels: np.ndarray | None = None):
    """Greedy merge of candidates (normalised (M, D)) closer than ``threshold`` RMS per feature
    (only within one label, when ``labels`` are given) -> (merged, support, labels)."""
    labels = np.zeros(len(states), int) if labels is None else np.asarray(labels)
    order = np.argsort(-support, kind="stable")
    groups: list[list[int]] = []
    for i in order:
        for g in groups:
            if labels[g[0]] == labels[i] and np.sqrt(np.mean((states[i] - states[g[0]]) ** 2)
                                                     ) < threshold:
                g.append(i)
                break
        else:
            groups.append([i])
    merged = np.stack([np.average(states[g], axis=0, weights=support[g]) for g in groups])
    return (merged, np.array([support[g].sum() for g in groups]),
            np.array([labels[g[0]] for g in groups]))


def snap_to_members(states, assigned, points, family, code_family, spec, normalizer):
    """Candidates (normalised (M, 8)) whose decoded hitting state's path does not score by
    their code's family (a code mixing neighbouring shots decodes between them) are replaced
    by the nearest of their own successful repels of that family (``points``: the normalised
    data, ``assigned``: each row's candidate)."""
    decoded = np.asarray(normalizer.denormalize(states))
    points = np.asarray(points)  # indexed below with row sets of every size: on the host
    ok = np.asarray(path_families(spec, decoded[:, STATE_DIM:])) == code_family
    states = np.array(states, copy=True)
    for i in np.flatnonzero(~ok):
        rows = np.flatnonzero((assigned == i) & (family == code_family[i]))
        states[i] = points[rows[np.argmin(np.linalg.norm(points[rows] - states[i], axis=1))]]
    return states


def select_covering(points: np.ndarray, support: np.ndarray, n: int,
                    chosen: list[int] | None = None) -> np.ndarray:
    """Indices of ``n`` rows of ``points`` (normalised (M, d)) by farthest-point sampling,
    continuing from ``chosen`` (else starting from the most supported row)."""
    chosen = list(chosen or [])
    if not chosen:
        chosen = [int(np.argmax(support))]
    dist = np.min(np.linalg.norm(points[:, None] - points[chosen][None], axis=-1), axis=1)
    while len(chosen) < n:
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.array(chosen)


def select_by_family(points: np.ndarray, support: np.ndarray, family: np.ndarray,
                     n: int) -> np.ndarray:
    """``n`` rows: ``n // F`` by farthest-point sampling within each of the F families present
    (fewer where a family has fewer rows), the rest continuing over all rows."""
    present = np.unique(family)
    share = n // len(present)
    chosen: list[int] = []
    for f in present:
        rows = np.flatnonzero(family == f)
        k = min(share, len(rows))
        chosen += rows[select_covering(points[rows], support[rows], k)].tolist()
    return select_covering(points, support, n, chosen)


def expert_success_near(skill_serves, all_serves, all_success, k: int = 16) -> np.ndarray:
    """Success rate over the ``k`` rolled-out serves nearest each skill's serve; ``all_success``
    is (N,) or, per skill, (K, N) with NaN for the serves that do not count."""
    out = []
    success = np.broadcast_to(np.asarray(all_success, np.float64),
                              (len(skill_serves), len(all_serves)))
    for serve, row in zip(skill_serves, success):
        ok = np.isfinite(row)
        d = np.linalg.norm(all_serves[ok] - serve, axis=-1)
        nearest = np.argsort(d)[: min(k, int(ok.sum()))]
        out.append(row[ok][nearest].mean() if nearest.size else 0.0)
    return np.asarray(out)


def build_library(skills: ml_collections.ConfigDict, model: vqvae.VQVAE, params: Any,
                  normalizer: vqvae.Normalizer, repels: Repels, spec: TableSpec,
                  member_families: tuple = ()) -> SkillLibrary:
    """The library from all rolled-out episodes ``repels`` (``skills.collect.Repels``: s0, s_h,
    success, family, expert). ``skills`` is the ``skills`` section, ``spec`` the table's
    ``analytic.TableSpec``, ``member_families`` the aim (``sim.reward.aim``) of each expert of
    the population (empty for the scripted striker); the VQ-VAE was fitted on the successful
    rows."""
    s0, s_h = np.asarray(repels.s0), np.asarray(repels.s_h)
    success = np.asarray(repels.success, bool)
    family, expert = np.asarray(repels.family), np.asarray(repels.expert)
    n = int(skills.library.num_skills)
    if not success.any():
        raise SkillDiscoveryError(
            f"the experts repelled none of the {len(success)} serves into the goal: there are "
            "no successful repels to learn skills from; train the experts longer (python "
            "train.py expert --preset paper) or use the shipped skill library (python train.py "
            "skills --from-checkpoint)"
        )
    data = np.concatenate([s0, s_h], axis=1)[success]
    states, support, assigned = candidate_skills(model, params, normalizer, data)
    code_family = majority(family[success], assigned, len(states))
    states = snap_to_members(states, assigned, normalizer.normalize(data), family[success],
                             code_family, spec, normalizer)
    merged, merged_support, merged_family = merge_similar(
        states, support, float(skills.library.merge_threshold), code_family)
    if len(merged) < n:
        raise SkillDiscoveryError(
            f"only {len(merged)} distinct skills remain after merging (skills.library."
            f"merge_threshold={skills.library.merge_threshold}, {int(success.sum())} successful "
            f"repels), fewer than skills.library.num_skills={n}: lower the merge threshold or "
            "num_skills, or collect more serves (skills.collect.n_serves)"
        )
    pick = select_by_family(merged, merged_support, merged_family, n)
    raw = np.asarray(normalizer.denormalize(merged[pick]))
    skill_s0, skill_sh = raw[:, :STATE_DIM].copy(), raw[:, STATE_DIM:]
    # the serve spot is fixed (the coach always strikes from the same place): snap it exactly
    skill_s0[:, :2] = np.median(s0[:, :2], axis=0)
    skill_family = merged_family[pick]
    mean, std = np.asarray(normalizer.mean), np.asarray(normalizer.std)
    all_serves = (s0[:, _SERVE_VEL] - mean[_SERVE_VEL]) / std[_SERVE_VEL]
    aimed = np.array([[member_families[e] == FAMILIES[f] if e >= 0 else True for e in expert]
                      for f in skill_family]) if member_families else None
    if aimed is not None and aimed.any(1).all():
        own = (family[None] == skill_family[:, None]) & success[None]
        counted = np.where(aimed, own.astype(float), np.nan)
    else:
        counted = success
    expert_success = expert_success_near(merged[pick][:, _SERVE_VEL], all_serves, counted)
    return SkillLibrary(skill_s0, skill_sh, merged_support[pick], expert_success,
                        skill_family.astype(np.int32))
