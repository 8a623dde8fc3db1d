"""brax's own PPO (``brax.training.agents.ppo.train.train``) on mjxcoach's envs.

:class:`~mjxcoach.sim.AirHockeyEnv` is a ``brax.envs.base.Env``, so brax's trainer runs on it
as on brax's own envs. On the pinned versions it needs one shim: brax 0.14's PPO calls
``jax.device_put_replicated``, which jax removed in 0.10. :func:`brax_compat` gives brax's PPO
module (and only it, only inside the ``with``) a view of ``jax`` that has an equivalent (a
leading device axis, sharded over the devices); ``jax`` itself is never patched:

>>> with brax_compat():
...     make_policy, params, metrics = brax.training.agents.ppo.train.train(
...         environment=AirHockeyEnv(config.sim), num_timesteps=..., ...)

:func:`train` is that call with the PPO sizes and coefficients of ``config.rl``:

>>> make_policy, params, metrics = train(AirHockeyEnv(config.sim), config)

The brax trainer knows nothing of ATACOM: its actions go to the env unconstrained (wrap the env
in ``rl.atacom.ConstraintMonitor`` to count violations, as the expert-vs-brax benchmark does).
"""

from __future__ import annotations

import contextlib
import functools
import types
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from brax.envs.base import Env


def _device_put_replicated(x, devices):
    """``x`` with a leading axis of ``len(devices)`` copies, one on each device."""
    mesh = jax.sharding.Mesh(np.array(devices), ("d",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
    return jax.tree.map(lambda a: jax.device_put(jnp.stack([a] * len(devices)), sharding), x)


class _JaxView(types.ModuleType):
    """``jax`` as brax's PPO module sees it inside :func:`brax_compat`: every name is jax's,
    plus ``device_put_replicated``."""

    def __init__(self):
        super().__init__("jax")
        self.device_put_replicated = _device_put_replicated

    def __getattr__(self, name):
        return getattr(jax, name)


@contextlib.contextmanager
def brax_compat():
    """Inside the ``with``, brax's PPO (``brax.training.agents.ppo.train``) runs on this jax:
    where jax lacks ``device_put_replicated`` (removed in jax 0.10; brax 0.14 calls it once),
    that module's ``jax`` is a view with an equivalent, and is jax again on leaving, exception
    or not. ``jax`` itself is never changed, so nothing else in the process sees the shim.
    Nests; a jax that still has the function is left to brax as it is."""
    from brax.training.agents.ppo import train as brax_train  # noqa: PLC0415

    if hasattr(jax, "device_put_replicated") or brax_train.jax is not jax:
        yield  # nothing to shim, or an outer brax_compat already did
        return
    brax_train.jax = _JaxView()
    try:
        yield
    finally:
        brax_train.jax = jax


def train(env: Env, config: ml_collections.ConfigDict, episode_length: int | None = None,
          **kwargs: Any):
    """``brax.training.agents.ppo.train.train`` on ``env`` with the PPO sizes and coefficients
    of ``config.rl`` (``rl.ppo``, ``rl.network``); ``kwargs`` override or add brax's own
    arguments (``num_evals``, ``progress_fn``, ...). -> ``(make_policy, params, metrics)`` as
    brax returns them. ``episode_length`` defaults to the evaluation's episode length."""
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_train

    from mjxcoach.rl import evaluate

    p, n = config.rl.ppo, config.rl.network
    factory = functools.partial(ppo_networks.make_ppo_networks,
                                policy_hidden_layer_sizes=tuple(n.policy_hidden),
                                value_hidden_layer_sizes=tuple(n.value_hidden))
    args = dict(
        environment=env, num_timesteps=int(p.total_env_steps),
        episode_length=int(episode_length or evaluate.num_eval_steps(config.sim)),
        num_envs=int(p.num_envs), unroll_length=int(p.rollout_length),
        batch_size=int(p.num_envs) // int(p.num_minibatches),
        num_minibatches=int(p.num_minibatches), num_updates_per_batch=int(p.num_epochs),
        learning_rate=float(p.learning_rate), entropy_cost=float(p.ent_coef),
        discounting=float(p.gamma), gae_lambda=float(p.gae_lambda),
        clipping_epsilon=float(p.clip_eps), max_grad_norm=float(p.max_grad_norm),
        reward_scaling=float(p.reward_scale), normalize_observations=True,
        network_factory=factory, seed=int(config.seed))
    args.update(kwargs)
    with brax_compat():
        return brax_train.train(**args)
