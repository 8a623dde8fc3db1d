"""Decoding, merging and selecting skills from a VQ-VAE fitted on (s0, s_h) pairs."""

import jax
import numpy as np
import pytest

from mjxcoach import config as config_lib
from mjxcoach.sim import analytic
from mjxcoach.skills import collect, discover, library, vqvae


def _skills_config(**library):
    c = config_lib.get_config("quick").skills.copy_and_resolve_references()
    with c.unlocked():
        c.vqvae.update(dict(num_codes=32, num_steps=1500, steps_per_chunk=500))
        c.library.update(library)
    return c


@pytest.fixture(scope="module")
def spec():
    return analytic.table_spec(config_lib.get_config("quick").sim)


@pytest.fixture(scope="module")
def repels(spec):
    """20 true skills: 10 serve velocities x 2 ways to repel (a direct shot, and a bank off the
    +y rim for even serves, off the -y rim for odd ones), each executed from where the serve
    crosses the hitting line; the serve spot is fixed."""
    rng = np.random.default_rng(0)
    vx = np.linspace(-0.85, -0.5, 5)
    vy = np.array([-0.15, 0.15])
    serves = np.array([(a, b) for a in vx for b in vy], np.float32)
    hits = jax.vmap(analytic.serve_to_hit, (None, 0))(spec, serves)
    true, true_family = [], []
    for i in range(10):
        for family in (0, 1 + i % 2):
            strike = analytic.family_strike(spec, hits.position[i], family, 1.4)
            true.append(np.concatenate([[spec.serve_x, 0.0], serves[i],
                                        np.asarray(hits.position[i]), np.asarray(strike)]))
            true_family.append(family)
    true, true_family = np.array(true), np.array(true_family)
    labels = rng.integers(0, 20, 3000)
    data = true[labels] + 0.003 * rng.normal(size=(3000, 8))
    data[:, :2] = [spec.serve_x, 0.0]
    # the expert fails on serves with vy > 0 one time in two
    success = ~((data[:, 3] > 0) & (rng.random(3000) < 0.5))
    family = np.where(success, true_family[labels], -1)
    episodes = collect.Repels(data[:, :4], data[:, 4:], success, success, np.ones(3000),
                              family, -np.ones(3000, int))
    return true, true_family, episodes


@pytest.fixture(scope="module")
def fitted(repels):
    _, _, episodes = repels
    cfg = _skills_config()
    data = np.concatenate([episodes.s0, episodes.s_h], 1)[episodes.success]
    model, params, norm, _ = vqvae.fit(cfg.vqvae, data, jax.random.PRNGKey(0), progress=False)
    return model, params, norm


def test_library_skills_are_true_skills_covering_the_serves_and_families(repels, fitted, spec):
    true, true_family, episodes = repels
    lib = discover.build_library(_skills_config(), *fitted, episodes, spec)
    assert lib.num_skills == 15
    skills = np.concatenate([lib.s0, lib.s_h], 1)
    d = np.linalg.norm(skills[:, None] - true[None], axis=-1)
    assert d.min(1).max() < 0.1  # every selected skill is one of the true ones
    assert len({tuple(np.round(s, 2)) for s in skills}) == 15  # all distinct
    # each skill carries the family of the true skill it is, and its path takes that family
    np.testing.assert_array_equal(lib.family, true_family[d.argmin(1)])
    np.testing.assert_array_equal(library.path_families(spec, lib.s_h), lib.family)
    # an equal share of each family (5 true bank skills per rim: all of them are taken)
    np.testing.assert_array_equal(np.bincount(lib.family, minlength=3), [5, 5, 5])
    # coverage: every true serve velocity has a selected skill within one grid step
    serve_gap = np.linalg.norm(true[:, None, 2:4] - lib.s0[None, :, 2:4], axis=-1).min(1)
    assert serve_gap.max() < 0.1
    np.testing.assert_allclose(lib.s0[:, :2], np.tile([spec.serve_x, 0.0], (15, 1)), atol=1e-6)
    # expert success is the success share of the 16 serves nearest each skill's serve (in the
    # normaliser's coordinates), by brute force; it follows the rule that made the data: 1 for
    # vy < 0 serves, 0.5 for vy > 0 ones. Pooled over the skills: each one's share is
    # Binomial(16, 0.5) / 16 (sd 0.125), so one of seven falls outside 0.5 +- 0.35 in about one
    # study in 35; their mean (five serves, sd about 0.06) is held to 0.5 +- 0.2
    _, _, norm = fitted
    mean, std = np.asarray(norm.mean)[2:4], np.asarray(norm.std)[2:4]
    serves = (episodes.s0[:, 2:4] - mean) / std
    for serve, rate in zip((lib.s0[:, 2:4] - mean) / std, lib.expert_success):
        nearest = np.argsort(np.linalg.norm(serves - serve, axis=1))[:16]
        assert rate == pytest.approx(episodes.success[nearest].mean())
    pos = lib.s0[:, 3] > 0
    assert pos.sum() >= 5 and np.all(lib.expert_success[~pos] == 1.0)
    assert abs(lib.expert_success[pos].mean() - 0.5) < 0.2
    assert lib.support.sum() <= episodes.success.sum() and np.all(lib.support > 0)


def test_selection_by_family_takes_a_covering_share_of_each():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(30, 2))
    family = np.repeat([0, 1, 2], [20, 6, 4])  # the last family has fewer than its share
    support = rng.integers(1, 50, 30)
    pick = discover.select_by_family(pts, support, family, 14)
    assert len(set(pick.tolist())) == 14
    # shares of 14 // 3 = 4: all 4 of family 2; within each family, farthest-point order from
    # its most supported row
    for f, k in ((0, 4), (1, 4), (2, 4)):
        rows = np.flatnonzero(family == f)
        ours = [i for i in pick if family[i] == f][:k]
        expected = rows[discover.select_covering(pts[rows], support[rows], k)]
        np.testing.assert_array_equal(ours, expected)
    # the last 2 continue the farthest-point sampling over everything chosen so far
    for i in (12, 13):
        d = np.linalg.norm(pts[:, None] - pts[pick[:i]][None], axis=-1).min(1)
        assert pick[i] == int(np.argmax(d))


def test_merge_is_greedy_by_support_within_a_family():
    states = np.array([[0.0, 0.0], [0.05, 0.0], [1.0, 1.0], [0.02, 0.0]])
    merged, support, family = discover.merge_similar(
        states, np.array([3, 1, 2, 5]), threshold=0.1, labels=np.array([0, 0, 0, 1]))
    # the closest candidate of another family stays apart
    np.testing.assert_allclose(merged, [[0.02, 0.0], [0.0125, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(support, [5, 4, 2])
    np.testing.assert_array_equal(family, [1, 0, 0])


def test_farthest_point_selection_brute_force():
    pts = np.random.default_rng(3).normal(size=(12, 2))
    pick = discover.select_covering(pts, np.arange(12), 4)
    assert pick[0] == 11
    for i in range(1, 4):  # each next point is the one farthest from those chosen
        d = np.linalg.norm(pts[:, None] - pts[pick[:i]][None], axis=-1).min(1)
        assert pick[i] == int(np.argmax(d))


def test_errors_say_what_to_change(repels, fitted, spec):
    _, _, episodes = repels
    none = episodes._replace(success=np.zeros(3000, bool))
    with pytest.raises(discover.SkillDiscoveryError, match="none of the 3000 serves"):
        discover.build_library(_skills_config(), *fitted, none, spec)
    with pytest.raises(discover.SkillDiscoveryError, match="merge_threshold"):
        discover.build_library(_skills_config(merge_threshold=5.0), *fitted, episodes, spec)
    with pytest.raises(config_lib.ConfigError, match="skills.vqvae.num_codes"):
        config_lib.get_config("quick", ["skills.vqvae.num_codes=8"])
