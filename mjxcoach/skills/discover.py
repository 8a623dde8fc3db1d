"""From a trained VQ-VAE to the teachable skill library (paper section IV-B, last paragraph).

"After decoding the embedding into sub-skills, we merge similar sub-skills based on the state
similarity and sample 15 sub-skills for teaching." Here:

1. every code with support (at least one successful repel assigned to it) is decoded into a
   candidate skill (s0, s_h);
2. candidates closer than ``merge_threshold`` (RMS distance per feature, in normalised units) are
   merged greedily, most supported first, into their support-weighted mean;
3. ``num_skills`` are selected by farthest-point sampling over the serve (s0's velocity),
   starting from the most supported, so the library covers the serve range;
4. each skill's ``expert_success`` is the expert's success rate over the rolled-out serves
   nearest to the skill's serve (successes and failures alike).
"""

from __future__ import annotations

import numpy as np

from mjxcoach.config import InputError
from mjxcoach.skills import vqvae
from mjxcoach.skills.library import SkillLibrary

STATE_DIM = 4  # (x, y, vx, vy)
_SERVE_VEL = slice(2, 4)  # s0's (vx, vy): the serve varies only in velocity


class SkillDiscoveryError(InputError):
    """The data or settings cannot give the requested library; the message says what to change."""


def candidate_skills(model, params, normalizer, data) -> tuple[np.ndarray, np.ndarray]:
    """Decoded codes (normalised units) and their support over ``data`` (raw (N, 8))."""
    x = normalizer.normalize(np.asarray(data, np.float32))
    idx = np.asarray(vqvae.assign(model, params, x))
    decoded = np.asarray(vqvae.decode_codes(model, params))
    support = np.bincount(idx, minlength=decoded.shape[0])
    keep = support > 0
    return decoded[keep], support[keep]


def merge_similar(states: np.ndarray, support: np.ndarray, threshold: float):
    """Greedy merge of candidates (normalised (M, D)) closer than ``threshold`` RMS per feature."""
    order = np.argsort(-support, kind="stable")
    groups: list[list[int]] = []
    for i in order:
        for g in groups:
            if np.sqrt(np.mean((states[i] - states[g[0]]) ** 2)) < threshold:
                g.append(i)
                break
        else:
            groups.append([i])
    merged = np.stack([np.average(states[g], axis=0, weights=support[g]) for g in groups])
    return merged, np.array([support[g].sum() for g in groups])


def select_covering(serves: np.ndarray, support: np.ndarray, n: int) -> np.ndarray:
    """Indices of ``n`` rows of ``serves`` (normalised (M, d)) by farthest-point sampling."""
    chosen = [int(np.argmax(support))]
    dist = np.linalg.norm(serves - serves[chosen[0]], axis=1)
    for _ in range(n - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(serves - serves[nxt], axis=1))
    return np.array(chosen)


def expert_success_near(skill_serves, all_serves, all_success, k: int = 16) -> np.ndarray:
    """Success rate of the expert over the ``k`` rolled-out serves nearest each skill's serve."""
    d = np.linalg.norm(all_serves[None] - skill_serves[:, None], axis=-1)
    nearest = np.argsort(d, axis=1)[:, : min(k, len(all_serves))]
    return np.asarray(all_success, np.float64)[nearest].mean(1)


def build_library(config, model, params, normalizer, s0, s_h, success) -> SkillLibrary:
    """The library from all rolled-out serves: ``s0``, ``s_h`` (N, 4), ``success`` (N,) bool.

    ``config`` is the ``skills`` section; the VQ-VAE was fitted on the successful rows.
    """
    success = np.asarray(success, bool)
    n = int(config.library.num_skills)
    if not success.any():
        raise SkillDiscoveryError(
            f"the expert repelled none of the {len(success)} serves into the goal: there are no "
            "successful repels to learn skills from; train the expert longer (python train.py "
            "expert --preset paper) or use the shipped skill library (python train.py skills "
            "--from-checkpoint)"
        )
    data = np.concatenate([s0, s_h], axis=1)[success]
    states, support = candidate_skills(model, params, normalizer, data)
    merged, merged_support = merge_similar(states, support, float(config.library.merge_threshold))
    if len(merged) < n:
        raise SkillDiscoveryError(
            f"only {len(merged)} distinct skills remain after merging (skills.library."
            f"merge_threshold={config.library.merge_threshold}, {int(success.sum())} successful "
            f"repels), fewer than skills.library.num_skills={n}: lower the merge threshold or "
            "num_skills, or collect more serves (skills.collect.n_serves)"
        )
    serve_feats = merged[:, _SERVE_VEL]
    pick = select_covering(serve_feats, merged_support, n)
    raw = np.asarray(normalizer.denormalize(merged[pick]))
    skill_s0, skill_sh = raw[:, :STATE_DIM].copy(), raw[:, STATE_DIM:]
    # the serve spot is fixed (the coach always strikes from the same place): snap it exactly
    skill_s0[:, :2] = np.median(np.asarray(s0)[:, :2], axis=0)
    mean, std = np.asarray(normalizer.mean), np.asarray(normalizer.std)
    all_serves = (np.asarray(s0)[:, _SERVE_VEL] - mean[_SERVE_VEL]) / std[_SERVE_VEL]
    expert_success = expert_success_near(serve_feats[pick], all_serves, success)
    return SkillLibrary(skill_s0, skill_sh, merged_support[pick], expert_success)
