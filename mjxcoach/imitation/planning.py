"""Indirect approach, planning half: the reward of eq. 2, the MDP, policy and value iteration.

The MDP's states are the HMM's hidden states, its dynamics the learned per-action transitions
``P[a, s, s'] = transitions[a][s, s']``. The reward of a state comes from the Viterbi path ``V``
of the training sessions and the teacher's own actions ``Omega`` (eq. 2, as printed)::

    R(s) = 1 - #{t: V_t = s and Omega_t = no action} / #{t: V_t = s}

i.e. the rate at which the teacher intervened in state ``s``. The paper's text says the opposite
("low rewards to states in which the teacher was likely to act"); ``kind="no_intervention"``
gives that reading, ``1 - R(s)``. A state the Viterbi path never visits gets the overall rate.
The reward of taking ``a`` in ``s`` is that of the state it leads to,
``R(s, a) = sum_s' P[a, s, s'] R(s')`` (the paper's R: S x A: "performing a particular action and
arriving at a particular state").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjxcoach.imitation.data import NONE


def reward_eq2(path, teacher_action, weight, num_states: int, kind: str = "eq2"):
    """Eq. 2. path, teacher_action, weight: [N, T] (weight 0 on padding / held-out) -> R [K]."""
    visits = jax.nn.one_hot(path, num_states) * weight[..., None]
    idle = visits * (teacher_action == NONE)[..., None]
    n = visits.sum((0, 1))
    overall = 1.0 - idle.sum() / jnp.maximum(visits.sum(), 1e-30)
    r = jnp.where(n > 0, 1.0 - idle.sum((0, 1)) / jnp.maximum(n, 1e-30), overall)
    return r if kind == "eq2" else 1.0 - r


def state_action_reward(transitions, state_reward):
    """[A, K, K] probabilities, [K] -> R(s, a) [K, A]."""
    return jnp.einsum("ask,k->sa", transitions, state_reward)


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
