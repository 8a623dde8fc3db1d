"""A Flax VQ-VAE over normalised (s0, s_h) pairs: the paper's skill discovery (section IV-B).

Input x = [s0, s_h], each a puck state (x, y, vx, vy), normalised per feature. Encoder phi (MLP)
gives z; z is quantised to the nearest of K codes (eq. 2); decoder psi reconstructs x from the
code. Loss (eqs. 3-5):

    L = ||s0 - s0_hat|| + ||s_h - s_h_hat||      (reconstruction, eq. 3)
      + ||sg(z) - z_q||                           (quantisation, eq. 4; dropped with ema=True)
      + beta ||z - sg(z_q)||                      (commitment, eq. 5)

with L2 norms as the paper writes them (``squared=True`` gives the usual squared errors). The
decoder sees ``z + sg(z_q - z)`` (straight-through estimator), so reconstruction gradients reach
the encoder. Two options guard against codebook collapse, which the reference VQ-VAE
skill-discovery code has no defence against: an EMA codebook (van den Oord et al. 2017, appendix)
and dead-code restart (codes whose running usage falls below a threshold are re-seeded from
encoder outputs of the current batch).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

if TYPE_CHECKING:  # for annotations only
    from mjxcoach.io.rundir import RunDir

_EPS = 1e-8


class VQOutput(NamedTuple):
    quantized: jax.Array  # (B, D) straight-through: forward = code, backward = identity to z
    codes: jax.Array  # (B, D) the selected code vectors z_q
    indices: jax.Array  # (B,) int
    quantization_loss: jax.Array  # eq. 4
    commitment_loss: jax.Array  # eq. 5, beta included
    perplexity: jax.Array  # exp(entropy of the batch's code usage)
    usage: jax.Array  # (K,) share of the batch assigned to each code


class Normalizer(NamedTuple):
    mean: jax.Array
    std: jax.Array

    def normalize(self, x):
        return (x - self.mean) / self.std

    def denormalize(self, x):
        return x * self.std + self.mean


def fit_normalizer(data: jax.Array, min_std: float = 1e-6) -> Normalizer:
    """Per-feature mean/std; a std below ``min_std`` is raised to it, so a feature that hardly
    varies (the serve spot, a hitting line) is not blown up into unit-variance noise."""
    data = jnp.asarray(data)
    return Normalizer(data.mean(0), jnp.maximum(data.std(0), min_std))


def _norm(x: jax.Array, squared: bool) -> jax.Array:
    sq = jnp.sum(jnp.square(x), axis=-1)
    return sq if squared else jnp.sqrt(sq + _EPS)


def quantize(z: jax.Array, codebook: jax.Array, beta: float, squared: bool = False) -> VQOutput:
    """Nearest-code quantisation of z (B, D) with codebook (K, D) (eq. 2) and its losses."""
    dist = (
        jnp.sum(z**2, -1, keepdims=True) - 2.0 * z @ codebook.T + jnp.sum(codebook**2, -1)[None]
    )
    indices = jnp.argmin(dist, axis=-1)
    codes = codebook[indices]
    quantization_loss = jnp.mean(_norm(jax.lax.stop_gradient(z) - codes, squared))  # eq. 4
    commitment_loss = beta * jnp.mean(_norm(z - jax.lax.stop_gradient(codes), squared))  # eq. 5
    usage = jnp.mean(jax.nn.one_hot(indices, codebook.shape[0]), axis=0)
    perplexity = jnp.exp(-jnp.sum(usage * jnp.log(usage + 1e-10)))
    quantized = z + jax.lax.stop_gradient(codes - z)
    return VQOutput(quantized, codes, indices, quantization_loss, commitment_loss, perplexity,
                    usage)


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.gelu(nn.Dense(width)(x))
        return nn.Dense(self.out)(x)


class VQVAE(nn.Module):
    """Encoder phi, codebook E = {e_1..e_K} (param ``codebook``), decoder psi."""

    input_dim: int
    num_codes: int
    code_dim: int
    hidden: Sequence[int] = (64, 64)

    def setup(self):
        self.encoder = MLP(tuple(self.hidden), self.code_dim)
        self.decoder = MLP(tuple(self.hidden)[::-1], self.input_dim)
        self.codebook = self.param(
            "codebook", nn.initializers.uniform(scale=2.0), (self.num_codes, self.code_dim)
        )

    def encode(self, x):
        return self.encoder(x)

    def decode(self, z_q):
        return self.decoder(z_q)

    def __call__(self, x, beta: float = 0.25, squared: bool = False):
        z = self.encode(x)
        vq = quantize(z, self.codebook - 1.0, beta, squared)  # uniform(-1, 1) init
        return self.decode(vq.quantized), z, vq


def _codebook(params) -> jax.Array:
    return params["params"]["codebook"] - 1.0


def _set_codebook(params, codebook):
    inner = dict(params["params"])
    inner["codebook"] = codebook + 1.0
    return {**params, "params": inner}


def reconstruction_loss(x, recon, state_dim: int, squared: bool) -> jax.Array:
    """eq. 3: ||s0 - s0_hat|| + ||s_h - s_h_hat||, averaged over the batch."""
    err = x - recon
    return jnp.mean(_norm(err[:, :state_dim], squared) + _norm(err[:, state_dim:], squared))


def vqvae_loss(params, model: VQVAE, x, beta, squared: bool, ema: bool):
    """Total loss and metrics for a normalised batch x (B, 2 * state_dim)."""
    recon, z, vq = model.apply(params, x, beta, squared)
    rec = reconstruction_loss(x, recon, x.shape[-1] // 2, squared)
    loss = rec + vq.commitment_loss + jnp.where(ema, 0.0, vq.quantization_loss)
    metrics = dict(loss=loss, reconstruction=rec, quantization=vq.quantization_loss,
                   commitment=vq.commitment_loss, perplexity=vq.perplexity)
    return loss, (metrics, z, vq)


def _codebook_labels(params):
    labels = jax.tree.map(lambda _: "net", params)
    return {**labels, "params": {**labels["params"], "codebook": "code"}}


class TrainState(NamedTuple):
    params: dict
    opt_state: optax.OptState
    usage: jax.Array  # (K,) running (EMA) share of samples per code
    ema_count: jax.Array  # (K,) EMA codebook statistics (used with ema=True)
    ema_sum: jax.Array  # (K, D)
    step: jax.Array
    key: jax.Array


def make_train(vqvae, data_dim: int):
    """``vqvae`` is the ``skills.vqvae`` section. Returns (model, init, train_chunk).

    ``init(key) -> TrainState``; ``train_chunk(state, data) -> (state, metrics)`` runs
    ``steps_per_chunk`` steps in one ``lax.scan`` (data: normalised (N, data_dim)).
    """
    model = VQVAE(data_dim, vqvae.num_codes, vqvae.code_dim, tuple(vqvae.hidden))
    k = vqvae.num_codes
    beta, squared, ema = float(vqvae.beta), bool(vqvae.squared), bool(vqvae.ema)
    decay, restart = float(vqvae.ema_decay), bool(vqvae.dead_code_restart)
    threshold, batch = float(vqvae.dead_code_threshold), int(vqvae.batch_size)
    optimizer = optax.adam(vqvae.learning_rate)
    if ema:  # the codebook follows its EMA statistics, not gradients
        optimizer = optax.multi_transform(
            {"net": optimizer, "code": optax.set_to_zero()}, _codebook_labels
        )

    def init(key) -> TrainState:
        k_init, k_state = jax.random.split(key)
        params = model.init(k_init, jnp.zeros((1, data_dim)))
        cb = _codebook(params)
        return TrainState(params, optimizer.init(params), jnp.full((k,), 1.0 / k),
                          jnp.ones((k,)), cb, jnp.zeros((), jnp.int32), k_state)

    def _step(state: TrainState, data):
        key, k_batch, k_restart = jax.random.split(state.key, 3)
        x = data[jax.random.randint(k_batch, (batch,), 0, data.shape[0])]
        grad_fn = jax.grad(vqvae_loss, has_aux=True)
        grads, (metrics, z, vq) = grad_fn(state.params, model, x, beta, squared, ema)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        usage = 0.99 * state.usage + 0.01 * vq.usage
        ema_count, ema_sum = state.ema_count, state.ema_sum
        if ema:
            onehot = jax.nn.one_hot(vq.indices, k)
            ema_count = decay * ema_count + (1 - decay) * onehot.sum(0)
            ema_sum = decay * ema_sum + (1 - decay) * onehot.T @ jax.lax.stop_gradient(z)
            n = ema_count.sum()
            smoothed = (ema_count + 1e-5) / (n + k * 1e-5) * n  # Laplace smoothing
            params = _set_codebook(params, ema_sum / smoothed[:, None])
        if restart:
            dead = usage < threshold
            pick = jax.random.randint(k_restart, (k,), 0, batch)
            fresh = jax.lax.stop_gradient(z)[pick]
            cb = jnp.where(dead[:, None], fresh, _codebook(params))
            params = _set_codebook(params, cb)
            usage = jnp.where(dead, 1.0 / k, usage)
            ema_count = jnp.where(dead, 1.0, ema_count)
            ema_sum = jnp.where(dead[:, None], fresh, ema_sum)
            metrics["restarted"] = dead.sum()
        metrics["codes_in_use"] = jnp.sum(usage > threshold)
        new = TrainState(params, opt_state, usage, ema_count, ema_sum, state.step + 1, key)
        return new, metrics

    def train_chunk(state: TrainState, data):
        state, metrics = jax.lax.scan(lambda s, _: _step(s, data), state, None,
                                      length=vqvae.steps_per_chunk)
        return state, jax.tree.map(jnp.mean, metrics)

    return model, init, train_chunk


@functools.partial(jax.jit, static_argnums=0)
def assign(model: VQVAE, params, x) -> jax.Array:
    """Code index of each normalised sample x (N, data_dim)."""
    z = model.apply(params, x, method=VQVAE.encode)
    return quantize(z, _codebook(params), 0.0).indices


@functools.partial(jax.jit, static_argnums=0)
def decode_codes(model: VQVAE, params) -> jax.Array:
    """Decoder output (normalised units) of every code, (K, data_dim)."""
    return model.apply(params, _codebook(params), method=VQVAE.decode)


def fit(vqvae: ml_collections.ConfigDict, data: np.ndarray | jax.Array, key: jax.Array,
        run: RunDir | None = None, resume: bool = False,
        progress: bool = True) -> tuple[VQVAE, Any, Normalizer, list[dict]]:
    """Train on raw (N, 8) (s0, s_h) data. Returns (model, params, normalizer, history).

    With ``run`` (a RunDir) each chunk appends metrics to metrics.jsonl and saves an orbax
    checkpoint under ``run/vqvae_checkpoints``; ``resume`` continues from the latest one.
    """
    from tqdm.auto import tqdm

    from mjxcoach.io.checkpoints import Checkpoints

    data = np.asarray(data, np.float32)
    if data.ndim != 2 or data.shape[0] == 0:
        raise ValueError(f"VQ-VAE data must be a non-empty (N, 8) array of (s0, s_h); got "
                         f"shape {data.shape}")
    normalizer = fit_normalizer(data, float(vqvae.min_std))
    x = normalizer.normalize(jnp.asarray(data))
    model, init, train_chunk = make_train(vqvae, data.shape[1])
    state = jax.jit(init)(key)  # one program, not an eager op per layer
    ckpt = Checkpoints(run.sub("vqvae_checkpoints")) if run is not None else None
    if ckpt is not None and resume and ckpt.latest_step() is not None:
        state = ckpt.restore_latest(like=state)[1]
    n_chunks = -(-vqvae.num_steps // vqvae.steps_per_chunk)
    done = int(state.step) // vqvae.steps_per_chunk
    chunk = jax.jit(train_chunk)
    history = []
    bar = tqdm(total=n_chunks, initial=done, desc="vq-vae", disable=not progress)
    try:
        for _ in range(done, n_chunks):
            state, metrics = chunk(state, x)
            metrics = {k: float(v) for k, v in metrics.items()}
            metrics["step"] = int(state.step)
            history.append(metrics)
            if run is not None:
                run.log(stage="vqvae", **metrics)
                ckpt.save(int(state.step), state)
            bar.set_postfix(rec=f"{metrics['reconstruction']:.3f}",
                            ppl=f"{metrics['perplexity']:.1f}",
                            codes=int(metrics["codes_in_use"]))
            bar.update(1)
    finally:
        bar.close()
    return model, state.params, normalizer, history
