"""Closing the loop (the paper's hope, section III): record -> retrain -> redeploy.

Iteration 0 records a cohort with the robot's fixed-frequency reminder. Each later iteration
fits the model (direct or indirect) on the recorded sessions (all so far with ``aggregate``, else
the latest), deploys it as the robot's teaching module in the triad simulator and records a new
cohort. The simulated teacher intervenes where she wants an action the robot is not taking
(:mod:`mjxcoach.imitation.triad`). Reported per iteration: the intervention rate (fraction of
seconds where the teacher acts herself), the robot's action rate, how often the robot's action is
the one the teacher wanted, and the rhythm similarity (cosine of the action/no-action power
spectra, 2-minute windows) between the robot's own actions and the teacher's wanted actions.

Deployed policies: the direct robot keeps the last 16 s of the 8 channels and *samples* its action
from the logistic model's probabilities (the argmax would nearly always be "no action"), fitted to
the labels of ``evaluate.target`` (default the teacher's own actions: the robot does what she
did); the indirect robot filters the HMM state online and draws its action from its Boltzmann
policy under that belief, ``sum_s b(s) softmax(Q(s, .) / T)`` (at temperature 0 the
policy-iteration action of a state drawn from its belief;
:mod:`~mjxcoach.imitation.planning`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from jax.scipy.special import logsumexp

from mjxcoach.imitation import evaluate as evaluate_lib
from mjxcoach.imitation import features as features_lib
from mjxcoach.imitation import iohmm, logistic, planning, triad
from mjxcoach.imitation.data import NONE, NUM_ACTIONS, Sessions


def direct_robot(num_scales: int = 16, kernel: str = "box") -> triad.Robot:
    """params = LogisticParams over the 128 history features (``kernel``: their shape)."""

    def init(params, key):
        del params, key
        return jnp.zeros((num_scales, features_lib.NUM_CHANNELS))

    def act(params, buffer, key):
        f = features_lib.features_from_buffer(buffer, num_scales, kernel)
        return jax.random.categorical(key, logistic.logits(params, f)).astype(jnp.int32)

    def update(params, buffer, action, observation):
        del params
        x = jnp.concatenate([observation, jax.nn.one_hot(action, NUM_ACTIONS)[:4]])
        return features_lib.push(buffer, x)

    return triad.Robot(init, act, update)


class IndirectRobotParams(NamedTuple):
    hmm: iohmm.HMMParams
    policy: jax.Array  # [K, A] action probabilities per hidden state (the deployed policy)


def indirect_robot(kind: str = "bernoulli") -> triad.Robot:
    """state = (log belief over the hidden state of the last second, started?)."""

    def init(params, key):
        del key
        return (params.hmm.log_initial, jnp.bool_(False))

    def act(params, state, key):
        p = jnp.exp(state[0]) @ params.policy  # [A]: sum_s b(s) pi(a | s)
        return jax.random.categorical(key, jnp.log(jnp.maximum(p, 1e-30))).astype(jnp.int32)

    def update(params, state, action, observation):
        belief, started = state
        ll = iohmm.emission_log_likelihoods(params.hmm.emission, observation[None], kind)[0]
        pred = logsumexp(belief[:, None] + params.hmm.log_transitions[action], axis=0)
        new = jnp.where(started, pred, params.hmm.log_initial) + ll
        return (new - logsumexp(new), jnp.bool_(True))

    return triad.Robot(init, act, update)


@functools.cache
def _fit_direct_fn(solver: logistic.Solver):
    @jax.jit
    def fit(feats, action, weight, ridge):
        N, T, D = feats.shape
        params, _ = solver.fit(feats.reshape(N * T, D), action.reshape(-1), weight.reshape(-1),
                               ridge, NUM_ACTIONS)
        return params

    return fit


@functools.cache
def _fit_indirect_fn(spec: evaluate_lib.IndirectSpec):
    @jax.jit
    def fit(key, obs, action, teacher_action, mask, weight, plan):
        params, _, _, probs = evaluate_lib.fit_indirect(key, obs, action, teacher_action, mask,
                                                        weight, plan, spec)
        return IndirectRobotParams(params, probs)

    return fit


@functools.cache
def _simulator(config_key, model: str):
    imitation = _CONFIGS[config_key]
    robot = (direct_robot(int(imitation.direct.num_scales), imitation.direct.kernel)
             if model == "direct" else indirect_robot(imitation.indirect.emission))
    return triad.make_simulate(imitation, robot)


_CONFIGS: dict = {}


def iteration_metrics(sessions: Sessions, desired, window: int) -> dict:
    mask = np.asarray(sessions.mask)
    t_act, r_act = np.asarray(sessions.teacher_action), np.asarray(sessions.robot_action)
    desired = np.asarray(desired)
    robot_spec = evaluate_lib.power_spectrum((r_act != NONE) & mask, mask, window)
    want_spec = evaluate_lib.power_spectrum((desired != NONE) & mask, mask, window)
    robot_dm = evaluate_lib.power_spectrum((r_act != NONE) & mask, mask, window, demean=True)
    want_dm = evaluate_lib.power_spectrum((desired != NONE) & mask, mask, window, demean=True)
    return dict(
        intervention_rate=float((t_act != NONE)[mask].mean()),
        robot_action_rate=float((r_act != NONE)[mask].mean()),
        wanted_action_rate=float((desired != NONE)[mask].mean()),
        robot_matches_wanted=float((r_act == desired)[mask].mean()),
        rhythm_cosine=evaluate_lib.cosine(robot_spec, want_spec),
        rhythm_cosine_demeaned=evaluate_lib.cosine(robot_dm, want_dm),
    )


def close_the_loop(imitation: ml_collections.ConfigDict, key: jax.Array, model: str,
                   baseline: tuple[Sessions, triad.Truth] | None = None,
                   progress: bool | None = None,
                   plan: planning.Planning | None = None) -> list[dict]:
    """Run ``loop.iterations`` record-retrain-redeploy rounds for ``model`` (direct|indirect).
    ``baseline``: the iteration-0 (Sessions, Truth) recorded with the fixed-frequency robot
    (simulated if None). ``plan``: the indirect model's planning settings (default the
    configured ``transition_prior``, ``action_cost``, ``gamma``, ``temperature``; the stage
    passes the ones its cross-validation chose on the baseline). Returns one metrics dict per
    iteration, the baseline first."""
    d, ind, lp = imitation.direct, imitation.indirect, imitation.loop
    S = int(d.num_scales)
    iters = int(lp.iterations)
    key_cfg = imitation.to_json()
    _CONFIGS[key_cfg] = imitation
    if baseline is None:
        key, k0 = jax.random.split(key)
        baseline = triad.simulate_cohort(imitation, k0)
    sessions, truth = baseline
    C, T = np.asarray(sessions.mask).shape
    window = int(imitation.evaluate.rhythm_window_s)
    # a fixed-size store of every cohort recorded (zero weight until filled): one compile
    store = [Sessions(*map(np.asarray, sessions))]
    rows = [dict(iteration=0, model=model, robot="fixed_frequency",
                 **iteration_metrics(sessions, truth.desired_action, window))]
    sim = _simulator(key_cfg, model)
    for it in range(1, iters + 1):
        key, k_fit, k_sim = jax.random.split(key, 3)
        recorded = store if lp.aggregate else store[-1:]
        pad = iters - len(recorded)
        blank = Sessions(*(np.zeros_like(x) for x in store[0]))
        full = Sessions(*(np.concatenate(xs, 0) for xs in zip(*(recorded + [blank] * pad))))
        filled = np.repeat(np.arange(iters) < len(recorded), C)
        weight = full.mask & filled[:, None]
        if model == "direct":
            feats = features_lib.session_features(Sessions(*map(jnp.asarray, full)), S,
                                                  d.kernel)
            params = _fit_direct_fn(logistic.Solver.from_config(d))(
                feats, jnp.asarray(evaluate_lib.target_action(full, imitation.evaluate.target)),
                jnp.asarray(weight, jnp.float32),
                jnp.float32(d.ridge))
        else:
            params = _fit_indirect_fn(evaluate_lib.IndirectSpec.from_config(ind))(
                k_fit, jnp.asarray(full.observations), jnp.asarray(full.action),
                jnp.asarray(full.teacher_action), jnp.asarray(full.mask),
                jnp.asarray(filled, jnp.float32),
                planning.Planning.from_config(ind) if plan is None else plan)
        new, new_truth = sim(k_sim, params)
        new = Sessions(*map(np.asarray, new))
        store.append(new)
        rows.append(dict(iteration=it, model=model, robot=model,
                         **iteration_metrics(new, np.asarray(new_truth.desired_action), window)))
        if progress is not None:
            progress.update(1)
    return rows
