"""Indirect approach, planning half: the reward of eq. 2, the MDP, policy and value iteration.

The MDP's states are the HMM's hidden states, its dynamics the learned per-action transitions
``P[a, s, s'] = transitions[a][s, s']``. The reward of a state comes from the Viterbi path ``V``
of the training sessions and the teacher's own actions ``Omega``. Eq. 2 as printed is::

    R(s) = 1 - #{t: V_t = s and Omega_t = no action} / #{t: V_t = s}

the rate at which the teacher intervened in state ``s``: high reward where she acted. The paper's
text says the opposite three times: "we defined R by assigning low rewards to states in which the
teacher was likely to act and high rewards to states in which the teacher did nothing", "the
robot was encouraged to learn a policy that would minimize the need for teacher intervention",
and "the teacher's actions are assumed to be an error signal" (section V-B). Two readings
(``indirect.reward``):

* ``no_intervention`` (default): the text's, ``R(s) = #{V_t = s, Omega_t = none} / #{V_t = s}``;
* ``as_printed``: the formula as printed, ``1 -`` that.

The text is the default because it states the intent in three places and eq. 2 once; with the
printed sign a policy that makes the teacher step in everywhere would be the best one.

Which state a second's action is paired with (``indirect.pairing``): ``same_second`` (default)
pairs ``V_t`` with ``Omega_t`` as eq. 2 writes both with index ``t`` ("we then pair each state along
this path with the corresponding action from the coded data"); in this HMM the action of second
``t`` moves ``z_{t-1}`` to ``z_t``, so that is the state the triad is in once she acted.
``before`` pairs ``V_{t-1}`` with ``Omega_t``: the state in which she decided to act.
A state the Viterbi path never visits gets the overall rate.

The reward of taking ``a`` in ``s`` is that of the state it leads to,
``R(s, a) = sum_s' P[a, s, s'] R(s')`` (the paper's R: S x A: "performing a particular action and
arriving at a particular state").

**The transitions the planner trusts** (``indirect.transition_prior``, alpha). EM estimates the
row ``P[a, s, :]`` from the expected number of seconds the triad took action ``a`` in state ``s``;
a row the data never visits keeps its random EM start, and one seen a few times is mostly noise.
Policy iteration picks, in every state, the action whose row looks best, so it exploits exactly
those rows: without a prior it can end up giving feedback (an action only ever seen right after a
correct answer) in every state. Before planning each row of an action other than "no
action" is shrunk toward the no-action row of the same state with alpha pseudo-seconds::

    P~[a, s, :] = (n[a, s, :] + alpha P[none, s, :]) / (n[a, s] + alpha)

i.e. an action does what doing nothing does until the data shows otherwise (the paper's
assumption that the robot's actions act like the teacher's covers only what she was seen doing).
alpha = 0 plans with the EM estimates as they are.

**Acting costs something** (``indirect.action_cost``, c): ``R(s, a) - c`` for every action but "no
action". Without it, an action whose (shrunk) row leads to a better state by any amount, however
small, beats doing nothing, and the policy acts in states where the data shows no reason to: the
differences between the actions' rows there are of the size of the noise of the estimates. The
default, 0.05 (five teacher-idle seconds in a hundred), is about two binomial standard errors of
a state's reward measured over 200 seconds (``sqrt(0.85 * 0.15 / 200) = 0.025``), so the robot
acts where acting is worth more than the data can blur (used as set with ``indirect.planning =
fixed``; by default :mod:`~mjxcoach.imitation.planning_cv` chooses alpha, c and the discount by
cross-validation). c = 0 is the paper's MDP. Policy iteration
starts from the all-"no action" policy and keeps its action on ties, so a state where acting
changes nothing stays idle.

**The deployed policy is a Boltzmann policy** (``indirect.temperature``, T): in state ``s`` the
robot takes ``a`` with probability ``softmax(Q(s, .) / T)[a]``, ``Q`` the optimal action values of
the planned MDP; a robot that does not know the state draws its action from ``sum_s b_t(s)
softmax(Q(s, .) / T)``, ``b_t`` its belief. T is in reward units, as the action cost: an action
whose value is T below the best one is taken e^-1 times as often. T = 0 is the deterministic
limit, the policy iteration's policy itself (its ties kept on "no action", where a softmax would
split them). A deterministic policy acts in a state at the probability 0 or 1, so on an HMM whose
acting states are rare or absent it acts in almost no second or almost every one; the Boltzmann
policy acts in every state with a probability that falls with what acting costs there.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjxcoach.imitation.data import NONE

REWARDS = ("no_intervention", "as_printed")
PAIRINGS = ("same_second", "before")


def reward_eq2(path, teacher_action, weight, num_states: int, kind: str = "no_intervention",
               pairing: str = "same_second"):
    """Eq. 2 in the reading ``kind`` (:data:`REWARDS`), each teacher action paired with the state
    of the same second or the one before (:data:`PAIRINGS`). path, teacher_action, weight:
    [N, T] (weight 0 on padding / held-out) -> R [K]."""
    if kind not in REWARDS or pairing not in PAIRINGS:
        raise ValueError(f"reward {kind!r} / pairing {pairing!r}: must be one of "
                         f"{', '.join(REWARDS)} / {', '.join(PAIRINGS)}")
    if pairing == "before":
        path, teacher_action = path[:, :-1], teacher_action[:, 1:]
        weight = weight[:, 1:] * weight[:, :-1]
    visits = jax.nn.one_hot(path, num_states) * weight[..., None]
    idle = visits * (teacher_action == NONE)[..., None]
    n = visits.sum((0, 1))
    overall = 1.0 - idle.sum() / jnp.maximum(visits.sum(), 1e-30)
    r = jnp.where(n > 0, 1.0 - idle.sum((0, 1)) / jnp.maximum(n, 1e-30), overall)
    return r if kind == "as_printed" else 1.0 - r


def shrink_transitions(transitions, counts, prior):
    """Each action's rows pulled toward the no-action rows (module docstring): transitions
    [A, K, K] probabilities, counts [A, K, K] expected seconds (``iohmm.expected_counts``),
    prior = alpha pseudo-seconds -> [A, K, K]. The no-action rows are kept; a row with neither
    counts nor prior keeps its estimate."""
    n = counts.sum(-1, keepdims=True)
    shrunk = (counts + prior * transitions[NONE][None]) / jnp.maximum(n + prior, 1e-30)
    out = jnp.where(n + prior > 0, shrunk, transitions)
    return out.at[NONE].set(transitions[NONE])


class Planning(NamedTuple):
    """The traced planning settings (``imitation.indirect``): discount, transition prior
    (pseudo-seconds), action cost (reward units per second of acting), temperature of the
    deployed Boltzmann policy (reward units; 0 = deterministic)."""

    gamma: jax.Array
    transition_prior: jax.Array
    action_cost: jax.Array
    temperature: jax.Array

    @classmethod
    def from_config(cls, ind) -> Planning:
        return cls(*(jnp.float32(getattr(ind, f)) for f in cls._fields))


def state_action_reward(transitions, state_reward, action_cost=0.0):
    """[A, K, K] probabilities, [K] -> R(s, a) [K, A], less ``action_cost`` for every action
    but no action."""
    acting = jnp.arange(transitions.shape[0]) != NONE
    return jnp.einsum("ask,k->sa", transitions, state_reward) - action_cost * acting


def plan_values(transitions, counts, state_reward, planning: Planning):
    """Shrink the transitions (:func:`shrink_transitions`), charge the action cost, policy
    iteration -> (policy [K], optimal action values Q [K, A])."""
    P = shrink_transitions(transitions, counts, planning.transition_prior)
    rsa = state_action_reward(P, state_reward, planning.action_cost)
    policy, v, _ = policy_iteration(P, rsa, planning.gamma)
    return policy, q_values(P, rsa, v, planning.gamma)


def plan(transitions, counts, state_reward, planning: Planning):
    """The deterministic policy [K] of :func:`plan_values` (the temperature is not used)."""
    return plan_values(transitions, counts, state_reward, planning)[0]


def boltzmann(q, policy, temperature):
    """The deployed policy's action probabilities [K, A]: ``softmax(q / temperature)`` per state
    (q [K, A]); at temperature 0 the one-hot of ``policy`` [K] (the deterministic limit)."""
    soft = jax.nn.softmax(q / jnp.where(temperature > 0, temperature, 1.0), axis=-1)
    return jnp.where(temperature > 0, soft, jax.nn.one_hot(policy, q.shape[-1]))


def plan_soft(transitions, counts, state_reward, planning: Planning):
    """:func:`plan_values`, then the Boltzmann policy at ``planning.temperature`` ->
    (deterministic policy [K], deployed action probabilities [K, A])."""
    policy, q = plan_values(transitions, counts, state_reward, planning)
    return policy, boltzmann(q, policy, planning.temperature)


def policy_evaluation(transitions, reward_sa, policy, gamma):
    """Exact V^pi = (I - gamma P_pi)^-1 r_pi. policy [K] int -> V [K]."""
    K = reward_sa.shape[0]
    s = jnp.arange(K)
    p_pi = transitions[policy, s]  # [K, K]
    r_pi = reward_sa[s, policy]
    return jnp.linalg.solve(jnp.eye(K) - gamma * p_pi, r_pi)


def q_values(transitions, reward_sa, value, gamma):
    return reward_sa + gamma * jnp.einsum("ask,k->sa", transitions, value)


def policy_iteration(transitions, reward_sa, gamma, max_iter: int = 100):
    """Howard's policy iteration from the all-`no action` policy -> (policy [K], V [K], iters).
    Improvement keeps the current action on ties, so it stops."""
    K, A = reward_sa.shape

    def body(carry):
        policy, _, it, _ = carry
        v = policy_evaluation(transitions, reward_sa, policy, gamma)
        q = q_values(transitions, reward_sa, v, gamma)
        best = jnp.argmax(q, -1)
        keep = q[jnp.arange(K), policy] >= q[jnp.arange(K), best] - 1e-6
        new = jnp.where(keep, policy, best).astype(jnp.int32)
        return new, v, it + 1, jnp.any(new != policy)

    p0 = jnp.full((K,), A - 1, jnp.int32)
    policy, _, iters, _ = jax.lax.while_loop(
        lambda c: c[3] & (c[2] < max_iter), body, (p0, jnp.zeros(K), 0, True))
    return policy, policy_evaluation(transitions, reward_sa, policy, gamma), iters


def value_iteration(transitions, reward_sa, gamma, tol: float = 1e-6, max_iter: int = 10_000):
    """Bellman optimality iteration to |V - V'|_inf < tol -> (greedy policy [K], V [K])."""
    K = reward_sa.shape[0]

    def body(carry):
        v, _, it = carry
        v_new = jnp.max(q_values(transitions, reward_sa, v, gamma), -1)
        return v_new, jnp.max(jnp.abs(v_new - v)), it + 1

    v, _, _ = jax.lax.while_loop(lambda c: (c[1] >= tol) & (c[2] < max_iter), body,
                                 (jnp.zeros(K), jnp.inf, 0))
    return jnp.argmax(q_values(transitions, reward_sa, v, gamma), -1).astype(jnp.int32), v
