"""Decoding, merging and selecting skills from a VQ-VAE fitted on (s0, s_h) pairs."""

import jax
import numpy as np
import pytest

from mjxcoach import config as config_lib
from mjxcoach.skills import discover, vqvae


def _skills_config(**library):
    c = config_lib.get_config("quick").skills.copy_and_resolve_references()
    with c.unlocked():
        c.vqvae.update(dict(num_codes=32, num_steps=1500, steps_per_chunk=500))
        c.library.update(library)
    return c


@pytest.fixture(scope="module")
def repels():
    """20 true skills: 10 serve velocities x 2 ways to repel; the serve spot is fixed."""
    rng = np.random.default_rng(0)
    vx = np.linspace(-0.85, -0.5, 5)
    vy = np.array([-0.15, 0.15])
    serves = np.array([(a, b) for a in vx for b in vy])
    true_s0 = np.concatenate([np.tile([0.1, 0.0], (10, 1)), serves], 1)
    out_dirs = np.array([[1.2, 0.4], [1.2, -0.4]])
    true = np.concatenate([np.concatenate([true_s0[i], [-0.6, 0.2 * j - 0.1], out_dirs[j]])[None]
                           for i in range(10) for j in range(2)])
    labels = rng.integers(0, 20, 3000)
    data = true[labels] + 0.005 * rng.normal(size=(3000, 8))
    data[:, :2] = [0.1, 0.0]
    # the expert fails on serves with vy > 0 one time in two
    success = ~((data[:, 3] > 0) & (rng.random(3000) < 0.5))
    return true, data, success


@pytest.fixture(scope="module")
def fitted(repels):
    _, data, success = repels
    cfg = _skills_config()
    model, params, norm, _ = vqvae.fit(cfg.vqvae, data[success], jax.random.PRNGKey(0),
                                       progress=False)
    return model, params, norm


def test_library_skills_are_true_skills_covering_the_serves(repels, fitted):
    true, data, success = repels
    lib = discover.build_library(_skills_config(), *fitted, data[:, :4], data[:, 4:], success)
    assert lib.num_skills == 15
    skills = np.concatenate([lib.s0, lib.s_h], 1)
    err = np.linalg.norm(skills[:, None] - true[None], axis=-1).min(1)
    assert err.max() < 0.1  # every selected skill is one of the true ones
    assert len({tuple(np.round(s, 2)) for s in skills}) == 15  # all distinct
    # coverage: every true serve velocity has a selected skill within one grid step
    serve_gap = np.linalg.norm(true[:, None, 2:4] - lib.s0[None, :, 2:4], axis=-1).min(1)
    assert serve_gap.max() < 0.1
    np.testing.assert_allclose(lib.s0[:, :2], np.tile([0.1, 0.0], (15, 1)), atol=1e-6)
    # expert success follows the rule that made the data: ~0.5 for vy > 0 serves, 1 otherwise
    pos = lib.s0[:, 3] > 0
    assert np.all(lib.expert_success[~pos] == 1.0)
    assert np.all(np.abs(lib.expert_success[pos] - 0.5) < 0.35)
    assert lib.support.sum() <= success.sum() and np.all(lib.support > 0)


def test_merge_is_greedy_by_support():
    states = np.array([[0.0, 0.0], [0.05, 0.0], [1.0, 1.0]])
    merged, support = discover.merge_similar(states, np.array([3, 1, 2]), threshold=0.1)
    np.testing.assert_allclose(merged, [[0.0125, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(support, [4, 2])


def test_farthest_point_selection_brute_force():
    pts = np.random.default_rng(3).normal(size=(12, 2))
    pick = discover.select_covering(pts, np.arange(12), 4)
    assert pick[0] == 11
    for i in range(1, 4):  # each next point is the one farthest from those chosen
        d = np.linalg.norm(pts[:, None] - pts[pick[:i]][None], axis=-1).min(1)
        assert pick[i] == int(np.argmax(d))


def test_errors_say_what_to_change(repels, fitted):
    _, data, success = repels
    with pytest.raises(discover.SkillDiscoveryError, match="none of the 3000 serves"):
        discover.build_library(_skills_config(), *fitted, data[:, :4], data[:, 4:],
                               np.zeros(3000, bool))
    with pytest.raises(discover.SkillDiscoveryError, match="merge_threshold"):
        discover.build_library(_skills_config(merge_threshold=5.0), *fitted, data[:, :4],
                               data[:, 4:], success)
    with pytest.raises(config_lib.ConfigError, match="skills.vqvae.num_codes"):
        config_lib.get_config("quick", ["skills.vqvae.num_codes=8"])
