"""Teaching-triad simulator (teacher, child, robot) as one pure ``lax.scan`` per child.

Each second ``t``:

1. the robot acts (``Robot.act``; the hand-made baseline says the name every
   ``robot.reminder_period_s`` seconds with a random phase);
2. the ground-truth teacher draws the action she wants the triad to take, ``desired``, from a
   priority cascade of timing rules over the history up to ``t - 1`` (see :func:`teacher_policy`);
   she acts herself (intervenes) only where she wants an action and the robot is not already
   doing it: ``teacher_action = desired if desired not in (none, robot_action) else none``;
3. the joint action (teacher's if she acts, else the robot's) reaches the child, who then
   touches right / wrong / after the right answer, or is far away, during second ``t``.

A prompt (repeat or ask) raises the child's touch probability for a few seconds and, after a right
answer, starts a new item; a hint raises P(right); feedback makes the child learn a little.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections

from mjxcoach.imitation.data import ASK, FEEDBACK, HINT, NONE, NUM_ACTIONS, REPEAT, Sessions


class ChildParams(NamedTuple):
    knowledge: jax.Array  # P(right | touch), no hint
    touch_rate: jax.Array
    prompt_boost: jax.Array
    hint_boost: jax.Array
    wander: jax.Array
    come_back: jax.Array
    after_right: jax.Array
    learn: jax.Array


class TeacherParams(NamedTuple):
    feedback_prob: jax.Array
    hint_after_s: jax.Array
    hint_prob: jax.Array
    hint_gap_s: jax.Array
    double_repeat_prob: jax.Array
    ask_after_wrong_prob: jax.Array
    repeat_prob: jax.Array
    ask_prob: jax.Array


class Robot(NamedTuple):
    """A teaching module as a pair of pure functions over an explicit state (optax-style).

    init(params, key) -> state;  act(params, state, key) -> action (int, ACTIONS order);
    update(params, state, joint_action, observation[4]) -> state, after each second.
    """

    init: Callable[[Any, jax.Array], Any]
    act: Callable[[Any, Any, jax.Array], jax.Array]
    update: Callable[[Any, Any, jax.Array, jax.Array], Any]


class Truth(NamedTuple):
    """What the simulator knows and a coder would not: [N, T] / [N, T, 5] / [N]."""

    desired_action: jax.Array  # the teacher's wanted action each second
    policy_probs: jax.Array  # P(joint action | history): the ground-truth teaching policy
    teacher_probs: jax.Array  # P(the teacher's own action | history, the robot's action)
    knowledge: jax.Array  # each child's initial knowledge


class _Carry(NamedTuple):
    knowledge: jax.Array
    far: jax.Array
    answered: jax.Array
    since_prompt: jax.Array
    since_hint: jax.Array
    since_right: jax.Array
    prev_obs: jax.Array  # [4]
    prev_action: jax.Array  # joint action at t - 1
    robot_state: Any


class _Draws(NamedTuple):
    """One second's randomness: the robot's and the teacher's keys, and the child's uniforms
    (going far or coming back, touching, being right)."""

    k_robot: jax.Array
    k_teacher: jax.Array
    uniforms: jax.Array  # [3]


def _draws(key, num_seconds: int) -> _Draws:
    """Every second's randomness of a session at once ([T] leading axis): the key chain each
    second splits into six (the next second's key and five draws), then the uniforms, which
    depend on no state, drawn outside the seconds' loop."""

    def chain(k, _):
        k, k_robot, k_teacher, k_far, k_touch, k_right = jax.random.split(k, 6)
        return k, (k_robot, k_teacher, jnp.stack([k_far, k_touch, k_right]))

    _, (k_robot, k_teacher, k_child) = jax.lax.scan(chain, key, None, length=num_seconds)
    return _Draws(k_robot, k_teacher, jax.vmap(jax.vmap(jax.random.uniform))(k_child))


def fixed_frequency_robot() -> Robot:
    """RUBI's hand-made module: say the name every ``period`` seconds; params = period (s)."""

    def init(period, key):
        phase = jax.random.randint(key, (), 0, jnp.maximum(jnp.asarray(period, jnp.int32), 1))
        return (jnp.int32(0), phase)

    def act(period, state, key):
        del key
        t, phase = state
        fire = (t + phase) % jnp.asarray(period, jnp.int32) == 0
        return jnp.where(fire, REPEAT, NONE).astype(jnp.int32)

    def update(period, state, action, observation):
        del period, action, observation
        return (state[0] + 1, state[1])

    return Robot(init, act, update)


def teacher_policy(tp: TeacherParams, prev_obs, prev_action, since_right, since_hint):
    """P(desired action) over ACTIONS from the timing rules, tried in order (each fires with
    its probability, else the next rule is tried): feedback the second after a correct touch;
    a hint after ``hint_after_s`` without a correct answer (none in the last ``hint_gap_s``);
    a second repeat right after a repeat; a question after a wrong touch; spontaneous repeat, ask.
    """
    right, wrong = prev_obs[0] > 0, prev_obs[1] > 0
    rules = (
        (right, FEEDBACK, tp.feedback_prob),
        ((since_right >= tp.hint_after_s) & (since_hint >= tp.hint_gap_s), HINT, tp.hint_prob),
        (prev_action == REPEAT, REPEAT, tp.double_repeat_prob),
        (wrong, ASK, tp.ask_after_wrong_prob),
        (True, REPEAT, tp.repeat_prob),
        (True, ASK, tp.ask_prob),
    )
    probs = jnp.zeros(NUM_ACTIONS)
    left = jnp.float32(1.0)
    for cond, action, p in rules:
        fire = jnp.where(cond, p, 0.0) * left
        probs = probs.at[action].add(fire)
        left = left - fire
    return probs.at[NONE].add(left)


def _step(child: ChildParams, tp: TeacherParams, robot: Robot, robot_params, c: _Carry,
          draws: _Draws):
    u_far, u_touch, u_right = draws.uniforms
    robot_action = robot.act(robot_params, c.robot_state, draws.k_robot)
    probs = teacher_policy(tp, c.prev_obs, c.prev_action, c.since_right, c.since_hint)
    desired = jax.random.categorical(draws.k_teacher, jnp.log(probs + 1e-30)).astype(jnp.int32)
    intervene = (desired != NONE) & (desired != robot_action)
    teacher_action = jnp.where(intervene, desired, NONE).astype(jnp.int32)
    action = jnp.where(desired != NONE, desired, robot_action).astype(jnp.int32)
    truth = probs.at[NONE].set(0.0).at[robot_action].add(probs[NONE])
    # she stays idle where she wants none or what the robot is doing already
    own = jnp.where(robot_action != NONE,
                    probs.at[robot_action].set(0.0).at[NONE].add(probs[robot_action]), probs)

    prompt = (action == REPEAT) | (action == ASK)
    since_prompt = jnp.where(prompt, 0.0, c.since_prompt)
    since_hint = jnp.where(action == HINT, 0.0, c.since_hint)
    answered = c.answered & ~prompt
    knowledge = jnp.where(action == FEEDBACK, c.knowledge + child.learn * (1 - c.knowledge),
                          c.knowledge)
    far = jnp.where(c.far, u_far >= child.come_back, u_far < child.wander)
    p_touch = jnp.where(answered, child.after_right,
                        child.touch_rate + child.prompt_boost * jnp.exp(-since_prompt / 3.0))
    touch = ~far & (u_touch < jnp.clip(p_touch, 0.0, 1.0))
    p_right = jnp.clip(knowledge + child.hint_boost * jnp.exp(-since_hint / 5.0), 0.0, 1.0)
    is_right = u_right < p_right
    right = touch & ~answered & is_right
    wrong = touch & ~answered & ~is_right
    after = touch & answered
    obs = jnp.stack([right, wrong, after, far]).astype(jnp.float32)

    carry = _Carry(
        knowledge=knowledge, far=far, answered=answered | right,
        since_prompt=since_prompt + 1, since_hint=since_hint + 1,
        since_right=jnp.where(right, 0.0, c.since_right + 1), prev_obs=obs, prev_action=action,
        robot_state=robot.update(robot_params, c.robot_state, action, obs),
    )
    return carry, (obs, action, teacher_action, robot_action, desired, truth, own)


def simulate_child(key, child: ChildParams, tp: TeacherParams, robot: Robot, robot_params,
                   num_seconds: int):
    """One session of ``num_seconds``: obs [T, 4], action, teacher_action, robot_action,
    desired [T], truth [T, 5] (joint action), own [T, 5] (the teacher's own action)."""
    k_robot, k_run = jax.random.split(key)
    c0 = _Carry(
        knowledge=jnp.asarray(child.knowledge, jnp.float32), far=jnp.bool_(False),
        answered=jnp.bool_(False), since_prompt=jnp.float32(100.0),
        since_hint=jnp.float32(100.0), since_right=jnp.float32(0.0),
        prev_obs=jnp.zeros(4), prev_action=jnp.int32(NONE),
        robot_state=robot.init(robot_params, k_robot),
    )
    step = lambda c, x: _step(child, tp, robot, robot_params, c, x)
    _, out = jax.lax.scan(step, c0, _draws(k_run, num_seconds))
    return out


def child_params(imitation, knowledge) -> ChildParams:
    ch = imitation.child
    f = lambda v: jnp.full(jnp.shape(knowledge), v, jnp.float32)
    return ChildParams(jnp.asarray(knowledge, jnp.float32), f(ch.touch_rate), f(ch.prompt_boost),
                       f(ch.hint_boost), f(ch.wander), f(ch.come_back), f(ch.after_right),
                       f(ch.learn))


def teacher_params(imitation) -> TeacherParams:
    t = imitation.teacher
    return TeacherParams(*(jnp.float32(getattr(t, name)) for name in TeacherParams._fields))


def make_simulate(imitation, robot: Robot, num_children: int | None = None,
                  tight: bool = False):
    """``simulate(key, robot_params, teacher=None) -> (Sessions, Truth)`` for a cohort of
    ``num_children`` (default ``cohort.num_children``), one session each, each of a length drawn
    in ``cohort.session_seconds`` and padded to a multiple of 60 s (``tight``: to the longest
    length allowed, the same sessions with less padding; each second's draws do not depend on
    the padding). ``imitation`` is the imitation section; the teacher's parameters default to
    ``imitation.teacher`` and are traced."""
    from mjxcoach.imitation.data import padded_length

    C = int(num_children or imitation.cohort.num_children)
    lo, hi = (int(x) for x in imitation.cohort.session_seconds)
    T = hi if tight else padded_length(hi)
    k_lo, k_hi = (float(x) for x in imitation.child.knowledge)
    default_teacher = teacher_params(imitation)
    base_child = imitation

    @jax.jit
    def simulate(key, robot_params, teacher: TeacherParams | None = None):
        tp = default_teacher if teacher is None else teacher
        k_know, k_len, k_sim = jax.random.split(key, 3)
        knowledge = jax.random.uniform(k_know, (C,), minval=k_lo, maxval=k_hi)
        lengths = jax.random.randint(k_len, (C,), lo, hi + 1)
        children = child_params(base_child, knowledge)
        sim = jax.vmap(simulate_child, in_axes=(0, 0, None, None, None, None))
        obs, action, t_act, r_act, desired, truth, own = sim(
            jax.random.split(k_sim, C), children, tp, robot, robot_params, T)
        mask = jnp.arange(T)[None, :] < lengths[:, None]
        none = jnp.int32(NONE)
        sessions = Sessions(
            observations=jnp.where(mask[..., None], obs, 0.0),
            action=jnp.where(mask, action, none), teacher_action=jnp.where(mask, t_act, none),
            robot_action=jnp.where(mask, r_act, none), mask=mask,
            child=jnp.arange(C, dtype=jnp.int32))
        return sessions, Truth(jnp.where(mask, desired, none), truth, own, knowledge)

    return simulate


def simulate_cohort(imitation: ml_collections.ConfigDict, key: jax.Array,
                    num_children: int | None = None) -> tuple[Sessions, Truth]:
    """The default cohort: the fixed-frequency robot, the configured teacher -> (Sessions, Truth)
    as numpy arrays."""
    import numpy as np

    sim = _cached_baseline(imitation, num_children)
    sessions, truth = sim(key, jnp.float32(imitation.robot.reminder_period_s))
    to_np = lambda t: type(t)(*map(np.asarray, t))
    return to_np(sessions), to_np(truth)


_BASELINE_CACHE: dict = {}


def _cached_baseline(imitation, num_children):
    spec = (tuple(imitation.cohort.session_seconds),
            num_children or imitation.cohort.num_children,
            repr(sorted(imitation.child.to_dict().items())),
            repr(sorted(imitation.teacher.items())))
    if spec not in _BASELINE_CACHE:
        _BASELINE_CACHE[spec] = make_simulate(imitation, fixed_frequency_robot(), num_children)
    return _BASELINE_CACHE[spec]
