"""VQ-VAE (paper eqs. 2-5): quantiser against brute force, straight-through gradients, recovery of
known cluster centres, EMA codebook and dead-code restart."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach import config as config_lib
from mjxcoach.skills import vqvae


def _vq_config(**overrides):
    c = config_lib.get_config("quick").skills.vqvae.copy_and_resolve_references()
    with c.unlocked():
        c.update(dict(num_codes=16, num_steps=600, steps_per_chunk=300, batch_size=128))
        c.update(overrides)
    return c


@pytest.fixture(scope="module")
def clustered():
    rng = np.random.default_rng(0)
    centres = rng.uniform(-2.0, 2.0, (5, 8))
    labels = rng.integers(0, 5, 2000)
    return centres, centres[labels] + 0.02 * rng.normal(size=(2000, 8))


def test_quantize_matches_brute_force():
    rng = np.random.default_rng(1)
    z, codebook = rng.normal(size=(7, 3)), rng.normal(size=(4, 3))
    out = vqvae.quantize(jnp.asarray(z), jnp.asarray(codebook), beta=0.5)
    dists = np.linalg.norm(z[:, None] - codebook[None], axis=-1)
    idx = dists.argmin(1)
    np.testing.assert_array_equal(out.indices, idx)
    np.testing.assert_allclose(out.codes, codebook[idx], rtol=1e-6)
    expected = dists[np.arange(7), idx].mean()  # eq. 4 and eq. 5 (before beta) are equal values
    np.testing.assert_allclose(out.quantization_loss, expected, rtol=1e-4)
    np.testing.assert_allclose(out.commitment_loss, 0.5 * expected, rtol=1e-4)
    usage = np.bincount(idx, minlength=4) / 7
    np.testing.assert_allclose(out.usage, usage, rtol=1e-6)
    p = usage[usage > 0]
    np.testing.assert_allclose(out.perplexity, np.exp(-(p * np.log(p)).sum()), rtol=1e-4)


def test_straight_through_gradient_reaches_encoder():
    codebook = jnp.asarray(np.random.default_rng(2).normal(size=(5, 3)))
    z = jnp.asarray(np.random.default_rng(3).normal(size=(4, 3)))
    # d quantized / d z is the identity (the code itself has no gradient path to z)
    jac = jax.jacobian(lambda z: vqvae.quantize(z, codebook, 0.25).quantized)(z)
    np.testing.assert_allclose(jac.reshape(12, 12), np.eye(12), atol=1e-6)
    model = vqvae.VQVAE(8, 5, 3, (16,))
    params = model.init(jax.random.PRNGKey(0), jnp.zeros((1, 8)))
    x = jnp.asarray(np.random.default_rng(4).normal(size=(6, 8)))

    def rec(p):
        recon, _, _ = model.apply(p, x)
        return vqvae.reconstruction_loss(x, recon, 4, squared=False)

    grads = jax.grad(rec)(params)["params"]["encoder"]
    assert all(float(jnp.abs(g).max()) > 0 for g in jax.tree.leaves(grads))


@pytest.mark.parametrize("ema", [False, True])
def test_decoded_codes_recover_cluster_centres(clustered, ema):
    centres, data = clustered
    model, params, norm, hist = vqvae.fit(_vq_config(ema=ema), data, jax.random.PRNGKey(0),
                                          progress=False)
    decoded = np.asarray(norm.denormalize(vqvae.decode_codes(model, params)))
    idx = np.asarray(vqvae.assign(model, params, norm.normalize(jnp.asarray(data))))
    used = np.unique(idx)
    # each true centre is reproduced by some used code ...
    err_to_centre = np.linalg.norm(decoded[used][:, None] - centres[None], axis=-1)
    assert err_to_centre.min(0).max() < 0.15
    # ... and every used code decodes close to a true centre (no code between clusters)
    assert err_to_centre.min(1).max() < 0.3
    assert hist[-1]["perplexity"] >= 4.0


def test_dead_codes_restart_only_when_enabled(clustered):
    _, data = clustered
    norm = vqvae.fit_normalizer(data)
    x = norm.normalize(jnp.asarray(data))
    in_use = {}
    for restart in (False, True):
        cfg = _vq_config(dead_code_restart=restart, dead_code_threshold=0.01, num_steps=300,
                         steps_per_chunk=300)
        _, init, chunk = vqvae.make_train(cfg, 8)
        state = init(jax.random.PRNGKey(1))
        # collapse: every code far away in one direction, so one code wins every sample
        far = 50.0 + 0.01 * jax.random.normal(jax.random.PRNGKey(2), (cfg.num_codes, cfg.code_dim))
        state = state._replace(params=vqvae._set_codebook(state.params, far))
        state, metrics = jax.jit(chunk)(state, x)
        idx = np.asarray(jax.jit(vqvae.assign, static_argnums=0)(
            vqvae.VQVAE(8, cfg.num_codes, cfg.code_dim, tuple(cfg.hidden)), state.params, x))
        in_use[restart] = len(np.unique(idx))
    # without restart the collapse persists (fewer codes than the 5 clusters); with it the
    # dead codes are re-seeded from encoder outputs and cover every cluster
    assert in_use[False] < 5 <= in_use[True], in_use


def test_fit_rejects_empty_data():
    with pytest.raises(ValueError, match="non-empty"):
        vqvae.fit(_vq_config(), np.zeros((0, 8)), jax.random.PRNGKey(0), progress=False)


def test_resume_after_one_chunk_equals_uninterrupted(clustered, tmp_path):
    """A VQ-VAE fit stopped after its first chunk and resumed from that checkpoint (restored by
    field name) ends with the uninterrupted fit's parameters."""
    from mjxcoach.io.rundir import open_run_dir

    _, data = clustered
    config = config_lib.get_config("quick")
    key = jax.random.PRNGKey(0)
    _, full, _, _ = vqvae.fit(_vq_config(), data, key, progress=False)
    run = open_run_dir(tmp_path / "run", config)
    vqvae.fit(_vq_config(num_steps=300), data, key, run=run, progress=False)  # chunk 1 of 2
    assert sorted(p.name for p in (run.path / "vqvae_checkpoints").iterdir()) == ["300"]
    _, resumed, _, hist = vqvae.fit(_vq_config(), data, key, run=run, resume=True,
                                    progress=False)
    assert [h["step"] for h in hist] == [600]  # only the second chunk ran
    jax.tree.map(np.testing.assert_array_equal, resumed, full)
