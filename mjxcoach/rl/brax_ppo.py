"""brax's own PPO (``brax.training.agents.ppo.train.train``) on mjxcoach's envs.

:class:`~mjxcoach.sim.AirHockeyEnv` is a ``brax.envs.base.Env``, so brax's trainer runs on it
as on brax's own envs. On the pinned versions it needs one shim: brax 0.14 calls
``jax.device_put_replicated``, which jax removed in 0.10; :func:`ensure_compat` puts back an
equivalent (a leading device axis, sharded over the devices) when it is missing.

>>> make_policy, params, metrics = train(AirHockeyEnv(config.sim), config)

The brax trainer knows nothing of ATACOM: its actions go to the env unconstrained (wrap the env
in ``rl.atacom.ConstraintMonitor`` to count violations, as the expert-vs-brax benchmark does).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


def _device_put_replicated(x, devices):
    """``x`` with a leading axis of ``len(devices)`` copies, one on each device."""
    mesh = jax.sharding.Mesh(np.array(devices), ("d",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
    return jax.tree.map(lambda a: jax.device_put(jnp.stack([a] * len(devices)), sharding), x)


def ensure_compat() -> None:
    """Give jax back ``device_put_replicated`` if it lacks it (what brax 0.14 calls)."""
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = _device_put_replicated


def train(env, config, episode_length: int | None = None, **kwargs):
    """``brax.training.agents.ppo.train.train`` on ``env`` with the PPO sizes and coefficients
    of ``config.rl`` (``rl.ppo``, ``rl.network``); ``kwargs`` override or add brax's own
    arguments (``num_evals``, ``progress_fn``, ...). -> ``(make_policy, params, metrics)`` as
    brax returns them. ``episode_length`` defaults to the evaluation's episode length."""
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_train

    from mjxcoach.rl import evaluate

    ensure_compat()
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
    return brax_train.train(**args)
