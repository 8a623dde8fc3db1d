"""The air-hockey table as a brax environment over MJX.

One env step is one control period (``physics.control_dt``) of ``n_substeps`` MJX steps in a
``lax.scan``. Inside the scan only what needs substep resolution is tracked (a touch lasts a few
milliseconds): the learner-side touches, the puck state when the first touch ends (the hitting
state s_h) and whether the hit puck entered the goal. Reward and termination are computed once per
control step.

Action, in [-1, 1]^action_size (clipped): the 3 arm joint-velocity commands scaled by
``expert.joint_vel_limits`` (if the expert is on), then the 2 hand velocity commands scaled by
``hand.max_speed`` (if the hand is on; the commanded speed is capped at ``max_speed``).

Observation, in this order: puck ``(x, y, vx, vy)`` (through the tracking model when
``tracking.enabled``), arm ``q`` (3), ``qd`` (3), its mallet centre ``(x, y)`` (forward
kinematics) and the puck relative to that mallet ``(dx, dy)`` if the expert is on, hand
``(x, y, vx, vy)`` if the hand is on. The mallet terms are functions of ``q`` and the puck; with
them the policy need not learn the kinematics to find the puck.

Episode bookkeeping lives in ``State.info`` and restarts whenever the physics time is 0, so brax's
``AutoResetWrapper`` (which swaps in the first pipeline state) also restarts it.

**Shot families and the aim.** After the hit the env records the first side rim the puck touches
before it enters the goal (``info["bank"]``: +1 the +y rim, -1 the -y rim, 0 none), so every goal
has a family (:data:`FAMILIES`: ``direct``, ``bank_left`` off the +y rim, ``bank_right`` off the
-y rim). ``info["aim"]`` (an int32: -1 for "any", else the index in :data:`FAMILIES`; from
``sim.reward.aim``, or set with :func:`with_aim`) is what the reward pays for: the goal term
counts a goal of the aimed family only, and the ``puck_velocity_to_goal`` shaping projects the
hitting state's velocity on the strike direction that reaches the goal centre along the aimed
family's path (``mjxcoach.sim.analytic``; for "any", the family closest to the strike). No
family is favoured: each gets the same terms, aimed at its own path. The aim is a property of the
player, not of the round: it survives resets (``mjxcoach.rl.ppo.AutoResetEnv`` keeps it), so a
population of experts is one vmap over ``info["aim"]``. ``info["goal"]`` is the round's outcome
whatever the path (a goal of another family still ends the round, unpaid).

**Physics implementation.** ``sim.physics.impl`` picks MJX's implementation: ``jax`` (pure
JAX, any device, differentiable; the default) or ``warp`` (MuJoCo Warp's kernels called from
JAX; needs warp-lang). Both step the same MJCF. Warp keeps one contact
buffer for every world of a batched call: :func:`warp_sizes` sizes it from the MJCF's contact
pairs for ``sim.physics.warp_worlds`` worlds (:func:`check_batch` refuses a larger batch).
Warp data is merged with :func:`where_tree` (``mjx.Data.where``) and indexed with
:func:`world`, never leaf by leaf: its shared buffers have no batch axis.

A goal that does not touch the coach end wall counts only on the puck's way in: once the struck
puck has touched that wall it can no longer score (a rebound into a mid-table goal is not a
repel into it); nor once it has touched the coach's mallet (``sim.coach``, a fixed body at the
coach's end; ``info["coach_mallet"]``). The hand mallet keeps to the learner's half
(``sim.hand.max_x``, the centre line, its joint range).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import mujoco
import numpy as np
from brax.envs.base import Env, State
from jax import lax
from mujoco import mjx

from mjxcoach import sharding as sharding_lib
from mjxcoach.config import ConfigError
from mjxcoach.sim import analytic, arm, mjcf, rules, serves, tracking
from mjxcoach.sim import config as sim_config

METRIC_NAMES = ("goal", "hit", "puck_velocity_to_goal", "approach")
FAMILIES = sim_config.FAMILIES  # ("direct", "bank_left", "bank_right")
RIM_TOLERANCE = rules.RIM_TOLERANCE
# info keys that belong to the player, not the round: kept across resets
PERSISTENT_INFO = ("aim",)


def aim_index(aim: str) -> int:
    """``sim.reward.aim`` as the int32 in ``info["aim"]``: -1 for "any", else its family index."""
    return -1 if aim == "any" else FAMILIES.index(aim)


def with_aim(state: State, aim) -> State:
    """``state`` with ``info["aim"]`` set to ``aim`` (int, -1 for "any"; may be traced)."""
    return state.replace(info=dict(state.info, aim=jnp.asarray(aim, jnp.int32)))


family_of_bank = analytic.family_of_side  # info["bank"] -> index in FAMILIES


def scan_until(body: Callable[[Any], tuple[Any, Any]], carry: Any, length: int,
               stop: Callable[[Any], jax.Array], outputs: bool = True) -> tuple[Any, Any]:
    """``lax.scan(body, carry, None, length)`` that stops once ``stop(carry)`` holds: a
    ``lax.while_loop`` over at most ``length`` steps, whose per-step outputs go in buffers of
    ``length`` rows (zeros for the steps not run). Returns (carry, stacked outputs), as the
    scan; the outputs of the steps run and the carry are the scan's whenever the rest of the
    scan would not change them, e.g. an episode whose state is frozen (or whose outputs are
    masked) once it is done. Under ``vmap`` the loop runs until every member stops: a batch of
    episodes costs its longest one, not the time limit. ``outputs=False``: ``body`` returns
    no outputs (None), and is traced once instead of twice (the buffers' shapes need a trace).
    """
    shapes = jax.eval_shape(body, carry, None)[1] if outputs else None
    buffers = jax.tree.map(lambda s: jnp.zeros((length, *s.shape), s.dtype), shapes)
    if holds_warp_data(carry):
        return _frozen_loop(body, carry, buffers, length, stop)

    def cond(state):
        i, carry, _ = state
        return (i < length) & ~stop(carry)

    def step(state):
        i, carry, buffers = state
        carry, out = body(carry, None)
        return i + 1, carry, _write(buffers, out, i)

    init = batched_together((jnp.zeros((), jnp.int32), carry, buffers))
    _, carry, buffers = lax.while_loop(cond, step, init)
    return carry, buffers


def _write(buffers, out, i):
    return jax.tree.map(lambda b, o: lax.dynamic_update_index_in_dim(b, o, i, 0), buffers, out)


@jax.custom_batching.custom_vmap
def _any_running(running: jax.Array) -> jax.Array:
    """``running`` (a bool); under ``vmap``, whether any member's is True, as one unbatched
    bool (at every level of nested vmaps): a loop predicate that does not batch the loop."""
    return running


@_any_running.def_vmap
def _any_running_rule(axis_size, in_batched, running):
    del axis_size
    return _any_running(jnp.any(running, axis=0) if in_batched[0] else running), False


def _frozen_loop(body, carry, buffers, length, stop):
    """:func:`scan_until` for a carry holding MuJoCo Warp data: a batched ``while_loop`` would
    batch all of its carry, Warp's shared buffers too, which must keep no batch axis. Here the
    loop's predicate is unbatched (any member still running, :func:`_any_running`), so the loop
    batches only what its body does; every member steps until the last one stops, and a member
    that has stopped keeps its carry and writes zero outputs: the same results as the batched
    loop, at the cost of the batch's longest member."""
    def cond(state):
        i, carry, _ = state
        return (i < length) & _any_running(~stop(carry))

    def step(state):
        i, carry, buffers = state
        new, out = body(carry, None)
        done = stop(carry)
        out = jax.tree.map(lambda o: jnp.where(done, jnp.zeros_like(o), o), out)
        return i + 1, where_tree(done, carry, new), _write(buffers, out, i)

    # the counter stays unbatched (the predicate needs it so); the rest batched together
    init = (jnp.zeros((), jnp.int32), *batched_together((carry, buffers)))
    _, carry, buffers = lax.while_loop(cond, step, init)
    return carry, buffers


def reset_positions(model, data, impl: str = "jax"):
    """The data a round starts from: on ``jax`` the position stage only (``mjx.kinematics`` and
    the centre-of-mass frames, ``mjx.com_pos``), on ``warp`` ``mjx.forward``.

    Nothing a reset reads needs more (observations and books come from ``qpos`` and ``qvel``),
    and every ``mjx.step`` runs its own forward pass from ``qpos``, ``qvel`` and the warm start
    (zero at a reset either way), so episodes are bit for bit those of a reset by
    ``mjx.forward`` (``tests/test_sim_env.py``). What it saves is compile time: a program
    that resets (an auto-resetting rollout, an evaluation) carries one constraint solver, the
    step's, not two. The velocity, force and constraint fields of the reset data stay as
    ``mjx.make_data`` leaves them, until the first step."""
    if impl == "warp":  # Warp's kernels compile outside XLA: nothing to save
        return mjx.forward(model, data)
    return mjx.com_pos(model, mjx.kinematics(model, data))


def batched_together(tree):
    """``tree`` with the same values, each array leaf made to depend on all of them (plus an
    exact zero): under ``vmap``, a loop carry batched in one leaf is then batched in every leaf
    from the start. A batched ``while_loop`` batches all of its carry anyway, but finds that out
    by a fixpoint that re-batches the whole body (an MJX step) once per round; from a carry
    batched throughout it settles in its first round (the held-out evaluation of the expert
    population binds about a sixth fewer primitives while tracing)."""
    shared = shared_warp_leaves(tree)
    leaves = [x for x, s in zip(jax.tree.leaves(tree), jax.tree.leaves(shared), strict=True)
              if _plain_array(x) and x.size and not s]
    if not leaves:
        return tree
    flag = jnp.zeros((), bool)
    for x in leaves:  # x[0] != x[0]: False, or True for NaN; & False: always False
        first = jnp.ravel(x)[0]
        flag = flag | (first != first)
    flag = flag & False

    # a select of x or x: exact (NaN, -0.0), and XLA folds it away with the constant False
    def tie(x, s):
        return jnp.where(flag, x, x) if _plain_array(x) and not s else x

    return jax.tree.map(tie, tree, shared)


def shared_warp_leaves(tree):
    """A pytree of bools shaped like ``tree``: True at the leaves of MuJoCo Warp data that every
    world of a batched call shares (the contact buffer, its counters). They have no batch axis
    and must keep none: they are not merged, broadcast or batched with the rest."""
    def mark(node):
        if not isinstance(node, mjx.Data):
            return jax.tree.map(lambda _: False, node)
        warp = node.impl == mjx.Impl.WARP
        return jax.tree_util.tree_map_with_path(
            lambda path, _: warp and _warp_field(path) in _warp_shared_fields(), node)

    return jax.tree.map(mark, tree, is_leaf=lambda node: isinstance(node, mjx.Data))


def holds_warp_data(tree) -> bool:
    """Whether ``tree`` holds MuJoCo Warp data (leaves :func:`shared_warp_leaves` marks)."""
    return any(jax.tree.leaves(shared_warp_leaves(tree)))


def world(tree, i):
    """World ``i`` of a batched pytree (a brax state, a pipeline state): every leaf indexed,
    except MuJoCo Warp's shared buffers, which have no batch axis and are kept whole."""
    return jax.tree.map(lambda x, shared: x if shared else x[i], tree, shared_warp_leaves(tree))


def check_batch(one_state, batch: int, field: str, sim, devices: int = 1,
                worlds: int | None = None) -> None:
    """Refuse ``batch`` envs of ``one_state`` (one env's state or its shape structs) held over
    ``devices`` where they cannot run: their states exceed the devices' memory
    (``mjxcoach.sharding.check_batch_fits``, Warp's shared buffers counted once), or, under
    MuJoCo Warp, one call would step more ``worlds`` (default: the batch over the devices) than
    ``sim.physics.warp_worlds`` sized its contact buffer for."""
    shared = shared_warp_leaves(one_state)
    sharding_lib.check_batch_fits(one_state, batch, field, devices, shared)
    if worlds is None:
        worlds = -(-int(batch) // max(int(devices), 1))
    if any(jax.tree.leaves(shared)) and worlds > int(sim.physics.warp_worlds):
        raise ConfigError(
            f"{field}={batch} is invalid under MuJoCo Warp: one call steps {worlds} worlds on "
            f"a device, more than sim.physics.warp_worlds={sim.physics.warp_worlds} (the worlds "
            f"its contact buffer holds); set sim.physics.warp_worlds to at least {worlds}")


def _warp_field(path) -> str:
    names = [getattr(k, "name", None) for k in path]
    return "__".join(n for n in names[names.index("_impl") + 1:] if n) if "_impl" in names else ""


@functools.cache
def _warp_shared_fields() -> frozenset:
    try:
        from mujoco.mjx.warp import types as warp_types  # noqa: PLC0415
    except ImportError:  # no warp-lang: no Warp data either
        return frozenset()
    return frozenset(k for k, batched in warp_types._BATCH_DIM["Data"].items() if not batched)


def where_tree(pred: jax.Array, on_true, on_false):
    """``on_true`` where ``pred`` else ``on_false`` for any pytree (a brax state, a pipeline
    state, a loop carry); the ``mjx.Data`` in it through ``Data.where``, which leaves Warp's
    shared buffers as they are."""
    def pick(a, b):
        return b.where(pred, a) if isinstance(b, mjx.Data) else jnp.where(pred, a, b)

    return jax.tree.map(pick, on_true, on_false, is_leaf=lambda n: isinstance(n, mjx.Data))


def warp_graph_mode(physics: ml_collections.ConfigDict):
    """``mjx.put_model``'s ``graph_mode`` for ``sim.physics.warp_graph_mode``: None (MJX's own
    choice) for "auto" or off Warp, else that member of ``warp.JaxCallableGraphMode``."""
    name = str(physics.warp_graph_mode)
    if physics.impl != "warp" or name == "auto":
        return None
    import warp  # noqa: PLC0415  (the `warp` extra; sim.config.validate checks it is there)

    return warp.JaxCallableGraphMode[name.upper()]


def warp_sizes(mj_model: mujoco.MjModel, worlds: int) -> tuple[int, int]:
    """(naconmax, njmax) for MuJoCo Warp: every contact pair of the MJCF (``<pair>``, the only
    contacts it has) touching at once in each of ``worlds`` worlds, and per world the rows of
    those contacts (1 at condim 1, 2 (condim - 1) for a pyramidal cone) plus one per limited
    joint."""
    if mj_model.npair == 0 or (mj_model.geom_contype | mj_model.geom_conaffinity).any():
        raise ValueError("warp_sizes counts explicit contact pairs only; this MJCF collides "
                         "geoms by contype/conaffinity too")
    rows = np.where(mj_model.pair_dim == 1, 1, 2 * (mj_model.pair_dim - 1))
    njmax = int(rows.sum()) + int(np.sum(mj_model.jnt_limited))
    return int(mj_model.npair) * int(worlds), njmax


def _plain_array(x) -> bool:
    """A JAX or NumPy array of numbers or booleans (not a PRNG key, not a Python scalar)."""
    dtype = getattr(x, "dtype", None)
    return dtype is not None and hasattr(x, "shape") and (
        jnp.issubdtype(dtype, jnp.number) or dtype == jnp.bool_)


def in_goal(xy: jax.Array, sim: ml_collections.ConfigDict) -> jax.Array:
    """Whether the puck centre ``xy`` (..., 2) lies in the goal rectangle."""
    return rules.in_goal(xy, sim.goal.center, sim.goal.size, jnp)


def _strong(x):
    # MuJoCo issue #2306: make_data leaves some leaves (d.time) weakly typed, so the first
    # mjx.step output has a different type and a jitted step would compile twice.
    return jnp.asarray(x, dtype=x.dtype) if isinstance(x, jax.Array) else x


def _index(adr: list[int]):
    """A slice when the addresses are contiguous (cheaper than a gather), else an index array."""
    if adr == list(range(adr[0], adr[0] + len(adr))):
        return slice(adr[0], adr[0] + len(adr))
    return np.asarray(adr)


class AirHockeyEnv(Env):
    """brax ``Env`` of the MJX air-hockey table; ``sim`` is the sim section (kept as
    ``self.config``)."""

    def __init__(self, sim: ml_collections.ConfigDict):
        sim_config.validate(sim)
        self.config = sim
        self.xml = mjcf.build_mjcf(sim)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        ph = sim.physics
        self.impl = str(ph.impl)
        self.mjx_model = mjx.put_model(self.mj_model, impl=self.impl,
                                       graph_mode=warp_graph_mode(ph))
        if self.impl == "warp":
            from mujoco.mjx.third_party.mujoco_warp import OverflowType  # noqa: PLC0415

            # one Newton iteration converges on these few rows (sim.physics.solver_iterations):
            # Warp's note that the iteration limit was reached is expected; a contact or
            # constraint overflow is still reported
            quiet = ~int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
            warn = int(self.mjx_model.opt._impl.warn_overflow) & quiet
            self.mjx_model = self.mjx_model.tree_replace({"opt._impl.warn_overflow": warn})
            self.naconmax, self.njmax = warp_sizes(self.mj_model, ph.warp_worlds)
        self.dt = float(ph.control_dt)
        self.n_substeps = int(round(ph.control_dt / ph.dt))
        self.expert_enabled = bool(sim.expert.enabled)
        self.hand_enabled = bool(sim.hand.enabled)

        def adr(names):
            ids = [mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
            return (_index([int(self.mj_model.jnt_qposadr[i]) for i in ids]),
                    _index([int(self.mj_model.jnt_dofadr[i]) for i in ids]))

        self._puck_q, self._puck_v = adr(mjcf.PUCK_JOINTS[:2])
        if self.expert_enabled:
            self._arm_q, self._arm_v = adr(mjcf.ARM_JOINTS)
        if self.hand_enabled:
            self._hand_q, self._hand_v = adr(mjcf.HAND_JOINTS)
        self._touch_dist = sim.table.puck_radius + sim.table.mallet_radius
        self._half_l = sim.table.length / 2
        self._rules = rules.geometry(sim)
        self._spec = analytic.table_spec(sim)

    # --- accessors (use these instead of indexing qpos) -------------------------------------
    def puck_state(self, data) -> jax.Array:
        """Puck (x, y, vx, vy), shape (4,)."""
        return jnp.concatenate([data.qpos[self._puck_q], data.qvel[self._puck_v]])

    def arm_q(self, data) -> jax.Array:
        return data.qpos[self._arm_q]

    def arm_qd(self, data) -> jax.Array:
        return data.qvel[self._arm_v]

    def hand_state(self, data) -> jax.Array:
        """Hand mallet (x, y, vx, vy), shape (4,)."""
        return jnp.concatenate([data.qpos[self._hand_q], data.qvel[self._hand_v]])

    def mallet_positions(self, data) -> jax.Array:
        """Learner-side mallet centres (n_mallets, 2): the arm's first (if on), then the hand."""
        out = []
        if self.expert_enabled:
            e = self.config.expert
            out.append(arm.forward_kinematics(self.arm_q(data), e.link_lengths, e.base_x))
        if self.hand_enabled:
            out.append(data.qpos[self._hand_q])
        return jnp.stack(out) if out else jnp.zeros((0, 2), jnp.float32)

    # --- brax interface ---------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return 4 + 10 * self.expert_enabled + 4 * self.hand_enabled

    @property
    def action_size(self) -> int:
        return 3 * self.expert_enabled + 2 * self.hand_enabled

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        """A random round: a serve from the serve distribution, or a Fig. 5 spawn
        (``sim.serve.spawn``)."""
        rng, key = jax.random.split(rng)
        if self.config.serve.spawn == "opposite_half":
            return self.reset_with_puck(rng, serves.spawn_states(key, 1, self.config)[0])
        serve = serves.sample_serves(key, 1, self.config)[0]
        return self.reset_with_serve(rng, serve)

    def reset_with_serve(self, rng: jax.Array, serve: jax.Array) -> State:
        """Start a round with the explicit serve velocity ``serve = (vx, vy)``."""
        return self.reset_with_puck(rng, serves.serve_state(serve, self.config))

    def reset_with_puck(self, rng: jax.Array, s0: jax.Array) -> State:
        """Start a round with the puck at state ``s0 = (x, y, vx, vy)``."""
        c = self.config
        s0 = jnp.asarray(s0, jnp.float32)
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32)
        qvel = jnp.zeros(self.mj_model.nv, jnp.float32)
        qpos = qpos.at[self._puck_q].set(s0[:2])
        qvel = qvel.at[self._puck_v].set(s0[2:])
        if self.expert_enabled:
            qpos = qpos.at[self._arm_q].set(jnp.asarray(c.expert.init_qpos, jnp.float32))
        if self.hand_enabled:
            hand0 = jnp.array([-self._half_l + c.hand.init_x_from_learner_end, 0.0], jnp.float32)
            qpos = qpos.at[self._hand_q].set(hand0)
        if self.impl == "warp":
            data = mjx.make_data(self.mj_model, impl="warp", naconmax=self.naconmax,
                                 njmax=self.njmax)
        else:
            data = mjx.make_data(self.mjx_model)
        data = data.replace(qpos=qpos, qvel=qvel, time=jnp.zeros((), jnp.float32))
        data = jax.tree.map(_strong, reset_positions(self.mjx_model, data, self.impl))
        info = self._fresh_info(data, rng)
        obs = self._obs(data, info)
        zero = jnp.zeros((), jnp.float32)
        metrics = {k: zero for k in METRIC_NAMES}
        return State(data, obs, zero, zero, metrics, info)

    def _fresh_info(self, data, rng) -> dict:
        puck = self.puck_state(data)
        info = {
            "rng": rng,
            "hit": jnp.zeros((), bool),
            "n_touches": jnp.zeros((), jnp.int32),
            "touching": jnp.zeros((), bool),
            "hitting_state": jnp.zeros(4, jnp.float32),
            "hitting_state_set": jnp.zeros((), bool),
            "goal": jnp.zeros((), bool),
            "bank": jnp.zeros((), jnp.int32),
            "end_wall": jnp.zeros((), bool),
            "coach_mallet": jnp.zeros((), bool),
            "aim": jnp.asarray(aim_index(self.config.reward.aim), jnp.int32),
            "time": data.time,
            "serve": puck,
            "stall_time": jnp.zeros((), jnp.float32),
            "approach_dist": self._approach_dist(data, puck),
        }
        if self.config.tracking.enabled:
            info["tracked_puck"] = puck
        return info

    def _approach_dist(self, data, puck) -> jax.Array:
        mallets = self.mallet_positions(data)
        if mallets.shape[0] == 0:
            return jnp.zeros((), jnp.float32)
        return jnp.min(jnp.linalg.norm(mallets - puck[:2], axis=-1))

    def velocity_along_aim(self, hitting_state, aim) -> jax.Array:
        """The hitting state's velocity along the strike direction that reaches the goal centre
        by the path of family ``aim`` (``-1``: the family whose direction is closest)."""
        angles = analytic.family_angles(self._spec, hitting_state[:2])  # (3,)
        along = hitting_state[2] * jnp.cos(angles) + hitting_state[3] * jnp.sin(angles)
        return jnp.where(aim < 0, jnp.max(along), along[jnp.clip(aim, 0, len(FAMILIES) - 1)])

    def _obs(self, data, info) -> jax.Array:
        puck = info["tracked_puck"] if self.config.tracking.enabled else self.puck_state(data)
        parts = [puck]
        if self.expert_enabled:
            e = self.config.expert
            q = self.arm_q(data)
            mallet = arm.forward_kinematics(q, e.link_lengths, e.base_x)
            parts += [q, self.arm_qd(data), mallet, puck[:2] - mallet]
        if self.hand_enabled:
            parts.append(self.hand_state(data))
        return jnp.concatenate(parts)

    def _ctrl(self, action: jax.Array) -> jax.Array:
        a = jnp.clip(action, -1.0, 1.0)
        parts = []
        if self.expert_enabled:
            parts.append(a[:3] * jnp.asarray(self.config.expert.joint_vel_limits, jnp.float32))
        if self.hand_enabled:
            v = a[-2:] * self.config.hand.max_speed
            speed = jnp.linalg.norm(v)
            parts.append(v * jnp.minimum(1.0, self.config.hand.max_speed / (speed + 1e-9)))
        return jnp.concatenate(parts) if parts else jnp.zeros(0, jnp.float32)

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        data0 = state.pipeline_state
        # A physics time of 0 means a new round (reset, or brax's auto-reset): restart the books.
        fresh = data0.time < 0.5 * c.physics.dt
        info = dict(state.info)  # brax wrappers add their own keys; keep them
        for key, value in self._fresh_info(data0, state.info["rng"]).items():
            if key not in PERSISTENT_INFO:
                info[key] = jnp.where(fresh, value, info[key])
        data = data0.replace(ctrl=self._ctrl(action))
        track = c.tracking.enabled

        def substep(carry, _):
            data, books = carry
            data = mjx.step(self.mjx_model, data)
            puck = self.puck_state(data)
            gap = None
            if self.expert_enabled or self.hand_enabled:
                gap = jnp.min(jnp.linalg.norm(self.mallet_positions(data) - puck[:2], axis=-1))
                gap = gap - self._touch_dist
            return (data, rules.substep(books, puck, gap, self._rules, jnp)), (
                puck if track else None)

        books0 = rules.Books(info["touching"], info["n_touches"], info["hitting_state"],
                             info["hitting_state_set"], info["goal"], info["bank"],
                             info["end_wall"], info["coach_mallet"])
        (data, books), pucks = lax.scan(substep, (data, books0), None, length=self.n_substeps)
        touching, n_touches, hs, hs_set, goal, bank, end_wall, coach_mallet = books

        puck = self.puck_state(data)
        hit = n_touches > 0
        hit_now = hit & ~info["hit"]
        hs_now = hs_set & ~info["hitting_state_set"]
        goal_now = goal & ~info["goal"]
        aim = info["aim"]
        aimed = (aim < 0) | (family_of_bank(bank) == aim)
        dist = self._approach_dist(data, puck)
        raw = {
            "goal": (goal_now & aimed).astype(jnp.float32),
            "hit": hit_now.astype(jnp.float32),
            "puck_velocity_to_goal": jnp.where(hs_now, self.velocity_along_aim(hs, aim), 0.0),
            "approach": jnp.where(info["hit"], 0.0, info["approach_dist"] - dist),  # potential
        }
        reward = sum(raw[k] * getattr(c.reward, k) for k in METRIC_NAMES)

        stall_time = rules.stall_time(info["stall_time"], puck, self.dt, self._rules, jnp)
        done = rules.done(books, puck, stall_time, data.time, self._rules)

        rng = info["rng"]
        new_info = dict(info, hit=hit, n_touches=n_touches, touching=touching,
                        hitting_state=hs, hitting_state_set=hs_set, goal=goal, bank=bank,
                        end_wall=end_wall, coach_mallet=coach_mallet, time=data.time,
                        stall_time=stall_time, approach_dist=dist)
        if track:
            rng, key = jax.random.split(rng)
            times = data0.time + c.physics.dt * jnp.arange(1, self.n_substeps + 1)
            new_info["tracked_puck"] = tracking.observe(
                key, times, pucks, data.time, info["tracked_puck"], c)
        new_info["rng"] = rng
        obs = self._obs(data, new_info)
        return state.replace(pipeline_state=data, obs=obs, reward=reward.astype(jnp.float32),
                             done=done.astype(jnp.float32), metrics={**state.metrics, **raw},
                             info=new_info)
