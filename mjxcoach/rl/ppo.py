"""PPO as one compiled program (purejaxrl style): ``make_train(rl, env) -> train(key)``.

Nesting: update (``lax.scan`` over updates) -> rollout (``lax.scan`` over env steps of vmapped
envs with auto-reset) -> GAE (reverse scan) -> epochs (scan) -> minibatches (scan). Sizes are
Python ints fixed here; coefficients (learning rate, gamma, lambda, clip, loss weights, reward
scale, grad-norm bound) live in :class:`Hyper` arrays inside the train state, so seeds and sweeps
vmap. For chunked training, :func:`make_trainer` exposes ``init(key) -> TrainState`` and
``train_chunk(state) -> (state, metrics)`` (``updates_per_chunk`` updates per call);
:func:`fit` runs chunks with a progress bar, JSONL metrics and orbax checkpoints, and resumes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from brax.envs.base import Env, State, Wrapper

from mjxcoach import sharding as sharding_lib
from mjxcoach.rl import config as rl_config_lib
from mjxcoach.rl import networks
from mjxcoach.sim.env import PERSISTENT_INFO, holds_warp_data, where_tree, with_aim

if TYPE_CHECKING:  # for annotations only
    from mjxcoach.io.rundir import RunDir


class Hyper(NamedTuple):
    """Traced PPO coefficients (vmappable)."""

    learning_rate: jax.Array
    gamma: jax.Array
    gae_lambda: jax.Array
    clip_eps: jax.Array
    vf_coef: jax.Array
    ent_coef: jax.Array
    max_grad_norm: jax.Array
    reward_scale: jax.Array


def hyper_from_config(rl_config) -> Hyper:
    p = rl_config.ppo
    return Hyper(*(jnp.asarray(getattr(p, k), jnp.float32) for k in Hyper._fields))


class Transition(NamedTuple):
    obs: jax.Array  # normalised observation the policy saw
    raw_obs: jax.Array
    action: jax.Array  # unclipped Gaussian sample
    log_prob: jax.Array
    value: jax.Array  # V(obs), computed for the whole rollout after it (one batched call)
    reward: jax.Array  # scaled
    done: jax.Array
    # logging (unscaled, at episode ends)
    episode_return: jax.Array
    episode_length: jax.Array
    success: jax.Array
    violation: dict  # "violation*" metrics of the env (max positive parts), if any


class EpisodeBook(NamedTuple):
    ret: jax.Array  # (num_envs,)
    length: jax.Array
    success: jax.Array


@flax.struct.dataclass
class TrainState:
    params: Any
    opt_state: Any
    obs_stats: networks.RunningStats
    env_state: State
    book: EpisodeBook
    key: jax.Array
    update: jax.Array  # int32, updates done
    hyper: Hyper


class AutoResetEnv(Wrapper):
    """Reset with a fresh key when done (brax's AutoResetWrapper replays the first state).

    The returned state keeps the terminal step's reward, done and metrics; its pipeline state,
    observation and info are those of the new episode. :meth:`fresh` is the state an episode
    that ends now restarts from (a new serve, from the state's ``autoreset_key``); ``step``
    draws it each step unless it is given. The PPO rollout draws it once every
    ``rl.ppo.reset_every`` steps and passes it to those steps, which saves that many resets
    less one (each a reset's physics pass, ``sim.env.reset_positions``). The key moves on
    only when an episode ends, so no fresh state is used twice, except by an env that ends two
    episodes within those steps (the share of envs that did is the metric ``reset_reuse``).
    """

    def reset(self, rng: jax.Array) -> State:
        rng, key = jax.random.split(rng)
        state = self.env.reset(key)
        return state.replace(info=dict(state.info, autoreset_key=rng))

    def fresh(self, state: State) -> State:
        rng, key = jax.random.split(state.info["autoreset_key"])
        fresh = self.env.reset(key)
        # what belongs to the player, not the round (the aim of an expert), carries over
        kept = {k: state.info[k] for k in PERSISTENT_INFO if k in state.info}
        return fresh.replace(info=dict(fresh.info, autoreset_key=rng, **kept))

    def step(self, state: State, action: jax.Array, fresh: State | None = None) -> State:
        nstate = self.env.step(state, action)
        fresh = self.fresh(state) if fresh is None else fresh
        done = nstate.done > 0.5
        pick = lambda a, b: jnp.where(done, a, b)
        info = jax.tree.map(pick, fresh.info, nstate.info)
        data = where_tree(done, fresh.pipeline_state, nstate.pipeline_state)
        return nstate.replace(pipeline_state=data, obs=pick(fresh.obs, nstate.obs), info=info)


# --- losses -----------------------------------------------------------------------------------
def gae(rewards, values, dones, last_value, gamma, gae_lambda):
    """Generalised advantage estimates and returns; arrays (T, ...), last_value (...).

    delta_t = r_t + gamma (1 - d_t) V_{t+1} - V_t,  A_t = delta_t + gamma lambda (1 - d_t) A_{t+1}.
    """

    def step(carry, x):
        adv, next_value = carry
        r, v, d = x
        delta = r + gamma * (1.0 - d) * next_value - v
        adv = delta + gamma * gae_lambda * (1.0 - d) * adv
        return (adv, v), adv

    _, adv = jax.lax.scan(step, (jnp.zeros_like(last_value), last_value),
                          (rewards, values, dones), reverse=True)
    return adv, adv + values


def ppo_loss(log_prob: jax.Array, old_log_prob: jax.Array, advantages: jax.Array,
             value: jax.Array, old_value: jax.Array, returns: jax.Array, entropy: jax.Array,
             clip_eps: float, vf_coef: float, ent_coef: float):
    """Clipped surrogate + clipped value loss - entropy bonus; all arrays of shape (B,).

    loss = -mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A))
           + vf_coef * 0.5 * mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))
           - ent_coef * mean(entropy),   rho = exp(log_prob - old_log_prob).
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    surr = jnp.minimum(ratio * advantages,
                       jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantages)
    policy_loss = -jnp.mean(surr)
    v_clipped = old_value + jnp.clip(value - old_value, -clip_eps, clip_eps)
    value_loss = 0.5 * jnp.mean(jnp.maximum((value - returns) ** 2, (v_clipped - returns) ** 2))
    ent = jnp.mean(entropy)
    loss = policy_loss + vf_coef * value_loss - ent_coef * ent
    metrics = {
        "policy_loss": policy_loss, "value_loss": value_loss, "entropy": ent,
        "approx_kl": jnp.mean((ratio - 1.0) - jnp.log(ratio)),
        "clip_frac": jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)),
    }
    return loss, metrics


# --- the trainer ------------------------------------------------------------------------------
class Trainer(NamedTuple):
    init: Callable  # (key, aim=None) -> TrainState
    train_chunk: Callable  # TrainState -> (TrainState, metrics (updates_per_chunk,))
    train: Callable  # key -> (TrainState, metrics (num_updates,))
    network: networks.ActorCritic
    env: Env  # the training env (auto-reset, not vmapped)
    num_updates: int
    updates_per_chunk: int
    num_chunks: int
    steps_per_update: int


def make_trainer(rl: ml_collections.ConfigDict, env: Env) -> Trainer:
    """PPO for ``env`` (a single brax env whose actions live in [-1, 1]^action_size); ``rl`` is
    the rl section (``get_config().rl``)."""
    p = rl.ppo
    num_envs, horizon = int(p.num_envs), int(p.rollout_length)
    batch = num_envs * horizon
    num_mb, num_epochs = int(p.num_minibatches), int(p.num_epochs)
    if batch % num_mb:
        raise ValueError(f"rl.ppo.num_minibatches={num_mb} must divide num_envs * rollout_length"
                         f" = {batch}")
    mb_size = batch // num_mb
    num_updates, upc, num_chunks = rl_config_lib.schedule(rl)
    anneal = bool(p.anneal_lr)
    normalize_adv = bool(p.normalize_advantages)

    env = AutoResetEnv(env)
    network = networks.make_network(rl, env.action_size)
    adam = optax.scale_by_adam(eps=1e-5)
    v_reset, v_step = jax.vmap(env.reset), jax.vmap(env.step)
    obs_size = env.observation_size

    def init(key: jax.Array, aim=None) -> TrainState:
        """A fresh train state; ``aim`` (int, may be traced) sets the env's ``info["aim"]``
        (the shot family the expert is rewarded for, ``mjxcoach.sim.env``)."""
        k_net, k_env, k_run = jax.random.split(key, 3)
        params = network.init(k_net, jnp.zeros((obs_size,)))
        env_state = v_reset(jax.random.split(k_env, num_envs))
        if aim is not None:
            env_state = jax.vmap(with_aim, (0, None))(env_state, aim)
        zeros = jnp.zeros((num_envs,))
        return TrainState(params=params, opt_state=adam.init(params),
                          obs_stats=networks.stats_init(obs_size), env_state=env_state,
                          book=EpisodeBook(zeros, zeros, zeros), key=k_run,
                          update=jnp.zeros((), jnp.int32), hyper=hyper_from_config(rl))

    v_fresh = jax.vmap(env.fresh)
    reset_every = int(p.reset_every)
    if horizon % reset_every:
        raise ValueError(f"rl.ppo.reset_every={reset_every} must divide rl.ppo.rollout_length"
                         f" = {horizon}")

    def rollout(state: TrainState, key):
        h = state.hyper

        def env_step(carry, key, fresh):
            env_state, book, ends = carry
            obs = networks.normalize(state.obs_stats, env_state.obs)
            mean, log_std, _ = network.apply(state.params, obs)
            action = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
            log_prob = networks.gaussian_log_prob(action, mean, log_std)
            nstate = v_step(env_state, jnp.clip(action, -1.0, 1.0), fresh)
            r, d = nstate.reward, nstate.done
            goal = nstate.metrics.get("goal", jnp.zeros_like(r))
            ret, length = book.ret + r, book.length + 1.0
            success = jnp.maximum(book.success, goal)
            viol = {k: v for k, v in nstate.metrics.items() if k.startswith("violation")}
            viol.setdefault("violation", jnp.zeros_like(r))
            t = Transition(obs, env_state.obs, action, log_prob, None,  # value: after it
                           r * h.reward_scale, d, ret, length, success, viol)
            keep = 1.0 - d
            return (nstate, EpisodeBook(ret * keep, length * keep, success * keep), ends + d), t

        def segment(carry, keys):  # reset_every steps that share one pre-drawn restart state
            env_state, book = carry
            fresh = v_fresh(env_state)
            (env_state, book, ends), traj = jax.lax.scan(
                lambda c, k: env_step(c, k, fresh), (env_state, book, jnp.zeros((num_envs,))),
                keys)
            return (env_state, book), (traj, jnp.sum(ends > 1.5))

        keys = jax.random.split(key, horizon)
        keys = keys.reshape((horizon // reset_every, reset_every) + keys.shape[1:])
        (env_state, book), (traj, reused) = jax.lax.scan(
            segment, (state.env_state, state.book), keys)
        traj = jax.tree.map(lambda x: x.reshape((horizon,) + x.shape[2:]), traj)
        # envs that ended two episodes within one segment (their second start repeated a serve)
        return env_state, book, traj, jnp.sum(reused) / (num_envs * (horizon // reset_every))

    def loss_fn(params, mb, h: Hyper):
        mean, log_std, value = network.apply(params, mb["obs"])
        log_prob = networks.gaussian_log_prob(mb["action"], mean, log_std)
        entropy = jnp.broadcast_to(networks.gaussian_entropy(log_std), log_prob.shape)
        adv = mb["advantages"]
        if normalize_adv:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        return ppo_loss(log_prob, mb["log_prob"], adv, value, mb["value"], mb["returns"],
                        entropy, h.clip_eps, h.vf_coef, h.ent_coef)

    def sgd_step(carry, mb):
        params, opt_state, h, lr = carry
        (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb, h)
        norm = optax.tree.norm(grads)
        grads = jax.tree.map(lambda g: g * jnp.minimum(1.0, h.max_grad_norm / (norm + 1e-12)),
                             grads)
        updates, opt_state = adam.update(grads, opt_state, params)
        params = jax.tree.map(lambda w, u: w - lr * u, params, updates)
        return (params, opt_state, h, lr), dict(metrics, grad_norm=norm)

    def update(state: TrainState, _):
        key, k_roll, k_perm = jax.random.split(state.key, 3)
        h = state.hyper
        env_state, book, traj, reset_reuse = rollout(state, k_roll)
        # the values of the rollout's observations and of the last one in one batched call
        # (out of the sequential rollout: fewer, larger kernels)
        last_obs = networks.normalize(state.obs_stats, env_state.obs)
        _, _, values = network.apply(state.params,
                                     jnp.concatenate([traj.obs, last_obs[None]], axis=0))
        traj = traj._replace(value=values[:-1])
        last_value = values[-1]
        adv, returns = gae(traj.reward, traj.value, traj.done, last_value, h.gamma, h.gae_lambda)
        data = {"obs": traj.obs, "action": traj.action, "log_prob": traj.log_prob,
                "value": traj.value, "advantages": adv, "returns": returns}
        data = jax.tree.map(lambda x: x.reshape((batch,) + x.shape[2:]), data)
        frac = 1.0 - state.update.astype(jnp.float32) / num_updates if anneal else 1.0
        lr = h.learning_rate * frac

        def epoch(carry, key):
            params, opt_state = carry
            perm = jax.random.permutation(key, batch)
            mbs = jax.tree.map(lambda x: x[perm].reshape((num_mb, mb_size) + x.shape[1:]), data)
            (params, opt_state, _, _), m = jax.lax.scan(sgd_step, (params, opt_state, h, lr), mbs)
            return (params, opt_state), m

        (params, opt_state), m = jax.lax.scan(epoch, (state.params, state.opt_state),
                                              jax.random.split(k_perm, num_epochs))
        ends = traj.done
        n_ends = jnp.sum(ends)
        per_end = lambda x: jnp.sum(x * ends) / jnp.maximum(n_ends, 1.0)
        metrics = {k: jnp.mean(v) for k, v in m.items()}
        metrics.update({f"max_{k}": jnp.max(v) for k, v in traj.violation.items()})
        metrics.update(
            env_steps=(state.update + 1).astype(jnp.float32) * batch,
            episodes=n_ends, episode_return=per_end(traj.episode_return),
            episode_length=per_end(traj.episode_length), success_rate=per_end(traj.success),
            mean_violation=jnp.mean(traj.violation["violation"]),
            reward=jnp.mean(traj.reward) / h.reward_scale, learning_rate=lr,
            reset_reuse=reset_reuse,
        )
        new = state.replace(params=params, opt_state=opt_state,
                            obs_stats=networks.stats_update(state.obs_stats, traj.raw_obs),
                            env_state=env_state, book=book, key=key, update=state.update + 1)
        return new, metrics

    def train_chunk(state: TrainState):
        return jax.lax.scan(update, state, None, length=upc)

    def train(key: jax.Array):
        return jax.lax.scan(update, init(key), None, length=num_updates)

    return Trainer(init, train_chunk, train, network, env, num_updates, upc, num_chunks, batch)


def check_finite_chunk(metrics: dict, params, chunk: int, updates_per_chunk: int) -> None:
    """Raise :class:`~mjxcoach.rl.evaluate.NonFiniteError` where a chunk's metrics (losses,
    gradient norm, returns: arrays whose last axis is the chunk's updates) or the parameters
    after it are not finite, naming the first update and what diverged."""
    from mjxcoach.rl.evaluate import NonFiniteError

    bad = {k: np.asarray(v) for k, v in metrics.items() if not np.isfinite(np.asarray(v)).all()}
    # on the host: the parameters are small, and an eager jnp check compiles once per shape
    params_ok = all(np.isfinite(x).all() for x in jax.tree.leaves(jax.device_get(params)))
    if not bad and params_ok:
        return
    first = min((int(np.argmax(~np.isfinite(v).reshape(-1, v.shape[-1]).all(0)))
                 for v in bad.values() if v.ndim), default=0)
    update = chunk * updates_per_chunk + first + 1
    what = ", ".join(sorted(bad)) + ("" if params_ok else (", and the parameters" if bad
                                                           else "the parameters"))
    raise NonFiniteError(
        f"expert training diverged at update {update} (chunk {chunk + 1}): {what} stopped being "
        f"finite; the checkpoint of chunk {chunk} is kept. Lower rl.ppo.learning_rate (or the "
        "initial log-std) and start a new run")


def make_train(rl: ml_collections.ConfigDict, env: Env) -> Callable:
    """``train(key) -> (TrainState, metrics)``, pure; ``jax.vmap(train)(keys)`` for seeds."""
    return make_trainer(rl, env).train


def expert_of(state: TrainState) -> networks.Expert:
    return networks.Expert(state.params, state.obs_stats)


def map_members(fn, sequential: bool = False):
    """``jax.vmap(fn)`` over the leading (member: seed or population) axis of every argument;
    ``sequential``: ``lax.map`` of it, the same results one member at a time. MuJoCo Warp's
    calls from JAX take one batch axis, the envs', so members on Warp run in sequence (each
    member's state holds its own copy of Warp's shared buffers, sliced out with it)."""
    if not sequential:
        return jax.vmap(fn)
    return lambda *args: jax.lax.map(lambda member: fn(*member), args)


def init_members(trainer: Trainer, keys: jax.Array, aims=None) -> TrainState:
    """The initial states of ``len(keys)`` members (member ``i`` from ``keys[i]`` and
    ``aims[i]``), stacked over a leading member axis, one member at a time: a vmapped init
    batches the networks' orthogonal initialisers (QR), and on a CPU jaxlib 0.10's batched
    LAPACK QR can deadlock. One program maps the init over the members (``lax.map``), except
    on MuJoCo Warp: on a GPU, states initialised inside that loop trained to NaN at the first
    update, so there each member is one call of the compiled init and one compiled program
    stacks them (no compile per leaf either way). The loop's own trace says which, so on JAX
    the init is traced once."""
    aims = None if aims is None else np.asarray(aims, np.int32)
    mapped = jax.jit(lambda ks, a: jax.lax.map(lambda ka: trainer.init(*ka), (ks, a))).trace(
        keys, aims)
    if not holds_warp_data(mapped.out_info.env_state):
        return mapped.lower().compile()(keys, aims)
    init, host_keys = jax.jit(trainer.init), np.asarray(keys)  # indexed on the host
    members = [init(host_keys[i], None if aims is None else aims[i])
               for i in range(len(host_keys))]
    return jax.jit(lambda ms: jax.tree.map(lambda *xs: jnp.stack(xs), *ms))(members)


def select(tree, i):
    """Member ``i`` of a pytree stacked over seeds or population members (may be traced)."""
    return jax.tree.map(lambda x: x[i], tree)


def fit(trainer: Trainer, key: jax.Array, run: RunDir | None = None, num_seeds: int = 1,
        resume: bool = False,
        stop_after_chunks: int | None = None, progress: bool = True,
        devices: int | None = None, aims: jax.Array | None = None,
        on_chunk: Callable[[int, TrainState], bool | None] | None = None):
    """Run the compiled chunks: progress bar, ``run.log`` per update, a checkpoint per chunk.

    ``num_seeds > 1`` trains seeds side by side (vmap); metrics are logged for each seed with a
    ``seed`` field. ``aims`` (a sequence of ints, one per member, overriding ``num_seeds``)
    trains a population: member ``i`` has its own seed and the env aim ``aims[i]``
    (``mjxcoach.sim.env.with_aim``), all in one vmapped program (on MuJoCo Warp, one member
    after another: :func:`map_members`); its records also carry ``aim``. With ``resume`` (and
    a checkpoint under ``run.path/checkpoints``) training
    continues from the latest chunk and ends where the uninterrupted run ends. Returns the final
    (batched, if num_seeds > 1) TrainState and the list of logged records.

    ``devices`` (default: all visible) shards the env axis of the rollout state over a 1-D mesh
    (``mjxcoach.sharding``); parameters stay replicated, so the batch-mean loss and its gradient
    are all-reduced by XLA: gradients averaged across devices, the same algorithm as on one.

    ``on_chunk(chunks_done, state)`` is called after each chunk is checkpointed (e.g. a held-out
    evaluation during training, ``rl.eval.every_chunks``); it reads ``state``, never changes it.
    When it returns True, training stops there (``rl.eval.stop_after``); a resumed run asks it
    first about the chunk it resumes from, so a run that had stopped stays stopped.
    """
    from tqdm.auto import tqdm

    from mjxcoach.io.checkpoints import Checkpoints

    if aims is not None:
        num_seeds = len(aims)
    batched = num_seeds > 1 or aims is not None
    keys = jax.random.split(key, num_seeds) if batched else key
    if batched:
        state = init_members(trainer, keys, aims)
    else:
        state = jax.jit(trainer.init)(keys)
    warp = holds_warp_data(state.env_state)
    chunk_fn = map_members(trainer.train_chunk, warp) if batched else trainer.train_chunk
    donate = (0,) if jax.default_backend() != "cpu" else ()
    chunk = jax.jit(chunk_fn, donate_argnums=donate)
    ckpt = Checkpoints(run.sub("checkpoints")) if run is not None else None
    start = 0
    if resume and ckpt is not None and ckpt.latest_step() is not None:
        # by field name (another layout is refused, naming the field); a damaged one: the one
        # before
        step, state = ckpt.restore_latest(like=state)
        start = int(step)
    mesh = sharding_lib.make_mesh(devices)
    if mesh.devices.size > 1:
        env_axis = 1 if batched else 0
        sharding_lib.check_divisible(int(state.book.ret.shape[env_axis]), mesh, "rl.ppo.num_envs")
        state = state.replace(
            env_state=sharding_lib.shard_batch(state.env_state, mesh, env_axis),
            book=sharding_lib.shard_batch(state.book, mesh, env_axis),
            **{f: sharding_lib.replicate(getattr(state, f), mesh)
               for f in ("params", "opt_state", "obs_stats", "key", "update", "hyper")})
        # pin the layout: every chunk gets and returns the same shardings (no recompiles)
        layout = jax.tree.map(lambda x: x.sharding, state)
        chunk = jax.jit(chunk_fn, donate_argnums=donate, in_shardings=(layout,),
                        out_shardings=(layout, sharding_lib.replicated(mesh)))
    records = []
    bar = tqdm(total=trainer.num_updates * trainer.steps_per_update * num_seeds,
               initial=start * trainer.updates_per_chunk * trainer.steps_per_update * num_seeds,
               unit="step", unit_scale=True, disable=not progress, desc="expert")
    try:  # the bar is closed before an error (a diverged chunk) reaches the caller
        done = 0
        stopped = start > 0 and on_chunk is not None and bool(on_chunk(start, state))
        for c in range(start, trainer.num_chunks):
            if stopped or (stop_after_chunks is not None and done >= stop_after_chunks):
                break
            t0 = time.perf_counter()
            state, metrics = chunk(state)
            metrics = jax.tree.map(np.asarray, jax.device_get(metrics))
            wall = time.perf_counter() - t0
            sps = trainer.updates_per_chunk * trainer.steps_per_update * num_seeds / wall
            for s in range(num_seeds):
                m = select(metrics, s) if batched else metrics
                for i in range(trainer.updates_per_chunk):
                    rec = {k: float(v[i]) for k, v in m.items()}
                    rec.update(chunk=c, steps_per_s=sps, wall_s=wall / trainer.updates_per_chunk)
                    if batched:
                        rec["seed"] = s
                    if aims is not None:
                        rec["aim"] = int(aims[s])
                    records.append(rec)
                    if run is not None:
                        run.log(**rec)
            # a diverged chunk is logged (its lines show where) but never checkpointed: the last
            # good checkpoint stays the one a resume starts from
            check_finite_chunk(metrics, state.params, c, trainer.updates_per_chunk)
            if ckpt is not None:
                ckpt.save(c + 1, state)
            stopped = on_chunk is not None and bool(on_chunk(c + 1, state))
            last = records[-1]
            bar.update(trainer.updates_per_chunk * trainer.steps_per_update * num_seeds)
            bar.set_postfix(ret=f"{last['episode_return']:.2f}",
                            succ=f"{last['success_rate']:.2f}",
                            viol=f"{last['max_violation']:.3g}", sps=f"{sps:.0f}")
            done += 1
    finally:  # and the checkpoints written so far are complete on disk
        bar.close()
        if ckpt is not None:
            ckpt.close()
    return state, records
