"""Policy and value networks (Flax Linen), the Gaussian policy head, the observation normaliser
and the saved expert (params + normaliser + config).

The policy is a clipped Gaussian: actions a ~ N(mean(obs), exp(log_std)) are clipped to [-1, 1]
by the env (ATACOM's u), log-probabilities are those of the unclipped sample. The deterministic
expert acts with clip(mean, -1, 1).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from collections.abc import Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections

from mjxcoach import config as config_lib
from mjxcoach.io.checkpoints import load_pytree, save_pytree
from mjxcoach.io.rundir import atomic_write_text, json_text

ACTIVATIONS = {"tanh": nn.tanh, "relu": nn.relu, "elu": nn.elu, "swish": nn.swish}
OBS_CLIP = 10.0


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int
    activation: str = "tanh"
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        for h in self.hidden:
            x = act(nn.Dense(h, kernel_init=nn.initializers.orthogonal(math.sqrt(2)))(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale))(x)


class ActorCritic(nn.Module):
    """obs (..., obs_size) -> (mean (..., act), log_std (act,), value (...))."""

    action_size: int
    policy_hidden: Sequence[int] = (64, 64)
    value_hidden: Sequence[int] = (64, 64)
    activation: str = "tanh"
    init_log_std: float = -0.5

    @nn.compact
    def __call__(self, obs):
        mean = MLP(self.policy_hidden, self.action_size, self.activation, 0.01, name="policy")(obs)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std),
                             (self.action_size,))
        value = MLP(self.value_hidden, 1, self.activation, 1.0, name="value")(obs)[..., 0]
        return mean, log_std, value


def make_network(rl_config, action_size: int) -> ActorCritic:
    n = rl_config.network
    return ActorCritic(action_size, tuple(n.policy_hidden), tuple(n.value_hidden),
                       n.activation, float(n.init_log_std))


def gaussian_log_prob(x, mean, log_std):
    """Sum over the last axis of log N(x; mean, exp(log_std))."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi), axis=-1)


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * math.log(2 * math.pi * math.e), axis=-1)


# --- running observation normalisation (Welford / Chan et al. parallel update) ---------------
class RunningStats(NamedTuple):
    mean: jax.Array  # (obs_size,)
    var: jax.Array  # (obs_size,) population variance
    count: jax.Array  # () float


def stats_init(size: int) -> RunningStats:
    return RunningStats(jnp.zeros(size), jnp.ones(size), jnp.zeros(()))


def stats_update(stats: RunningStats, batch: jax.Array) -> RunningStats:
    """Merge a batch (..., obs_size) into the running mean/variance."""
    x = batch.reshape(-1, batch.shape[-1])
    n = jnp.asarray(x.shape[0], jnp.float32)
    b_mean = jnp.mean(x, axis=0)
    b_var = jnp.var(x, axis=0)
    total = stats.count + n
    delta = b_mean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.var * stats.count + b_var * n + delta**2 * stats.count * n / total
    return RunningStats(mean, m2 / total, total)


def normalize(stats: RunningStats, obs: jax.Array) -> jax.Array:
    return jnp.clip((obs - stats.mean) / jnp.sqrt(stats.var + 1e-8), -OBS_CLIP, OBS_CLIP)


# --- the saved expert -----------------------------------------------------------------------
class Expert(NamedTuple):
    """A trained expert: the ActorCritic's Flax params and the running observation statistics
    its policy normalises with (mean and variance, each (observation_size,))."""

    params: dict
    obs_stats: RunningStats


def expert_policy(network: ActorCritic, expert: Expert):
    """Deterministic policy obs -> u = clip(mean, -1, 1) (works batched)."""

    def act(obs):
        mean, _, _ = network.apply(expert.params, normalize(expert.obs_stats, obs))
        return jnp.clip(mean, -1.0, 1.0)

    return act


def save_expert(directory: os.PathLike, expert: Expert,
                config: ml_collections.ConfigDict) -> pathlib.Path:
    """``directory/``: ``params/`` (orbax: params + normaliser), ``config.json``, ``sizes.json``."""
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    save_pytree(directory / "params", {"params": expert.params,
                                       "obs_stats": expert.obs_stats._asdict()})
    atomic_write_text(directory / "config.json", config_lib.to_json(config))
    sizes = {"obs_size": int(expert.obs_stats.mean.shape[0]), "action_size": 3}
    atomic_write_text(directory / "sizes.json", json_text(sizes))
    return directory


class ExpertError(config_lib.InputError):
    """A saved expert that is missing or does not fit this version's env."""


def check_fits(expert: Expert, env, directory: os.PathLike) -> None:
    """Raise :class:`ExpertError` if ``expert`` was trained on another observation layout."""
    obs_size = int(expert.obs_stats.mean.shape[0])
    if obs_size != env.observation_size:
        raise ExpertError(
            f"the expert in {directory} observes {obs_size} values but this version's env "
            f"observes {env.observation_size}: retrain it (python train.py expert --preset paper)")


def load_expert(directory: os.PathLike):
    """-> (Expert, config, network) from a folder written by :func:`save_expert`."""
    directory = pathlib.Path(directory)
    if not (directory / "config.json").exists():
        raise ExpertError(f"no expert at {directory} (expected config.json and params/)")
    config = config_lib.from_json((directory / "config.json").read_text())
    sizes = json.loads((directory / "sizes.json").read_text())
    obs_size = sizes["obs_size"]
    network = make_network(config.rl, sizes["action_size"])
    # shapes only: an eager init would compile each layer's initialiser
    like = jax.eval_shape(lambda: {
        "params": network.init(jax.random.PRNGKey(0), jnp.zeros((obs_size,))),
        "obs_stats": stats_init(obs_size)._asdict()})
    tree = load_pytree(directory / "params", like=like)
    stats = RunningStats(**{k: jnp.asarray(v) for k, v in tree["obs_stats"].items()})
    params = jax.tree.map(jnp.asarray, tree["params"])
    return Expert(params, stats), config, network

