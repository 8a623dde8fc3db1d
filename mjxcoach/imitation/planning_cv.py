"""The deployable indirect policy: its planning settings chosen by nested cross-validation on
held-out children, with the paper's plain MDP beside it.

**Settings** (``imitation.indirect.planning``). ``cv`` (default): every (transition prior, action
cost, discount, temperature) of ``indirect.cv_priors`` x ``cv_costs`` x ``cv_gammas`` x
``cv_temperatures`` (:mod:`~mjxcoach.imitation.planning` says what each does), ordered from the
most cautious (the lowest temperature first, 0 the deterministic policy; then the largest cost,
then the largest prior, then the discounts as given); scores within :data:`TIE` nats per second
of the best tie, and a tie goes to the first: where no setting's policy predicts the teacher
better than another (e.g. all at the marginal), the data gives no reason to act more.
``fixed``: the one setting ``indirect.transition_prior``, ``action_cost``, ``gamma``,
``temperature``. The paper's plain MDP (prior 0, cost 0, discount ``indirect.gamma``,
deterministic) is always planned beside it on the same HMMs and reported, never chosen.

**The score: the deployed policy, mixed.** A deployed robot draws its action from its Boltzmann
policy under its belief ``b_t(s) = p(z_{t-1} = s | history before t)``:
``pi_t(a) = sum_s b_t(s) pi(a | s)``, ``pi(a | s) = softmax(Q(s, .) / T)[a]`` (at T = 0 the
deterministic policy's one-hot). As a model of the teacher's own action ``Omega_t`` in that
second it is mixed with her action frequencies::

    P(Omega_t = a) = (1 - eps) sum_s b_t(s) pi(a | s) + eps q(a)

``q``: the training children's teacher-action frequencies (add-one smoothed); ``eps``: the value
of :data:`EPSILONS` with the highest likelihood on the training children, per setting. ``eps =
1`` is ``q`` alone, the marginal model, which every policy can fall back to: a policy that
predicts none of her actions scores the marginal, one that acts where she does not scores below
it. The mixing is the score's only: the robot plays ``pi_t``, and the acting share reported is
its expected share of seconds with an action, the mean over real seconds of
``sum_s b_t(s) (1 - pi(none | s))``. A setting's score is the log-likelihood of held-out
children's teacher actions under the mixed policy fitted without them (per second, over real
seconds).

**Nested leave-one-child-out.** One EM fit per training set: every child out (C fits), none out
(1), every pair out (C (C - 1) / 2; none when there is only one setting); each setting re-plans
the same fit's HMM.

* The deployable policy (fitted on every child) takes the setting with the best LOCO score: the
  sum over children c of c's log-likelihood under the fit without c.
* Its held-out evaluation (Table I, acting share per fold): for child c the setting is chosen by
  the same LOCO among the other children (fits without c and c'), the fit without c is planned
  with it and scored on c. No held-out number of the procedure saw its child in the choice.
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.imitation import iohmm, planning
from mjxcoach.imitation.data import ACTIONS, NONE, NUM_ACTIONS

PLANNINGS = ("cv", "fixed")
TIE = 1e-5  # nats per held-out second: scores closer than this tie
EPSILONS = (0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)
ACTS = 1e-3  # a state of a Boltzmann policy acts if it takes an action at least this often


SETTING = ("transition_prior", "action_cost", "gamma", "temperature")  # a setting's fields


def settings(ind) -> list[tuple[float, float, float, float]]:
    """The (transition prior, action cost, discount, temperature) candidates of ``ind`` (the
    ``imitation.indirect`` section), the paper's plain MDP appended last (never chosen)."""
    if ind.planning not in PLANNINGS:
        raise ValueError(f"indirect.planning {ind.planning!r}: must be one of "
                         f"{', '.join(PLANNINGS)}")
    if ind.planning == "fixed":
        grid = [tuple(float(ind[f]) for f in SETTING)]
    else:
        grid = [(float(prior), float(cost), float(gamma), float(temp))
                for temp, cost, prior, gamma in itertools.product(
                    sorted(ind.cv_temperatures), sorted(ind.cv_costs, reverse=True),
                    sorted(ind.cv_priors, reverse=True), ind.cv_gammas)]
    return grid + [(0.0, 0.0, float(ind.gamma), 0.0)]


def as_planning(setting) -> planning.Planning:
    """One setting (:data:`SETTING` order) as the planner takes it."""
    return planning.Planning(**{f: jnp.float32(v) for f, v in zip(SETTING, setting)})


def training_sets(num_children: int, pairs: bool) -> list[tuple[int, ...]]:
    """The children each fit leaves out: (0,), ..., (C-1,), () (the deployable fit), then every
    pair (c, c') with c < c' if ``pairs``."""
    out = [(c,) for c in range(num_children)] + [()]
    return out + (list(itertools.combinations(range(num_children), 2)) if pairs else [])


def soft_loglik(beliefs, policies, teacher_action, mask, weight, epsilons=EPSILONS):
    """The soft policy of the module docstring for each of G policies.

    beliefs [N, T, K] (``iohmm.prior_beliefs``), policies [G, K] (deterministic) or
    [G, K, A] (action probabilities per state), teacher_action [N, T],
    mask [N, T], weight [N] (the training sessions) -> (per-session log-likelihood [G, N] at each
    policy's eps, eps [G], the marginal's per-session log-likelihood [N])."""
    m = mask.astype(jnp.float32)
    onehot = jax.nn.one_hot(teacher_action, NUM_ACTIONS)
    counts = (onehot * (m * weight[:, None])[..., None]).sum((0, 1))
    q = (counts + 1.0) / (counts.sum() + NUM_ACTIONS)
    probs = jax.nn.one_hot(policies, NUM_ACTIONS) if policies.ndim == 2 else policies
    hit = jnp.einsum("ntk,gka,nta->gnt", beliefs, probs, onehot)
    qt = q[teacher_action]
    e = jnp.asarray(epsilons, jnp.float32)[:, None, None, None]
    per = (jnp.log((1.0 - e) * hit[None] + e * qt) * m).sum(-1)  # [E, G, N]
    best = jnp.argmax((per * weight).sum(-1), 0)
    G = policies.shape[0]
    return (per[best, jnp.arange(G)], jnp.asarray(epsilons, jnp.float32)[best],
            (jnp.log(qt) * m).sum(-1))


class Fits(NamedTuple):
    """One row per training set (:func:`training_sets`)."""

    hmm: iohmm.HMMParams  # leaves with a leading [F] axis
    policies: jax.Array  # [F, G, K] deterministic
    soft: jax.Array  # [F, G, K, A] the deployed (Boltzmann) policies' action probabilities
    beliefs: jax.Array  # [F, N, T, K]
    rewards: jax.Array  # [F, K]
    loglik: jax.Array  # [F, G, N] per-session log-likelihood of the teacher's actions
    eps: jax.Array  # [F, G]
    marginal: jax.Array  # [F, N]


@functools.cache
def _fits_fn(spec, batch_size: int):
    """``spec``: evaluate.IndirectSpec. All fits in one jitted call, ``lax.map`` over training
    sets in vmapped batches of ``batch_size`` (0 = one vmap)."""
    K, kind = spec.num_states, spec.emission

    @jax.jit
    def run(keys, obs, action, teacher_action, mask, weights, plans: planning.Planning):
        def one(args):
            key, w = args
            params, _, _ = iohmm.fit_em(key, obs, action, mask, w, K, NUM_ACTIONS,
                                        spec.em_iters, spec.restarts, kind,
                                        parallel=spec.parallel)
            path = iohmm.viterbi_paths(params, obs, action, mask, kind)
            r = planning.reward_eq2(path, teacher_action, mask * w[:, None], K, spec.reward,
                                    spec.pairing)
            counts = iohmm.expected_counts(params, obs, action, mask, w, kind, spec.parallel)
            beliefs = iohmm.prior_beliefs(params, obs, action, mask, kind, spec.parallel)
            policies, soft = jax.vmap(
                lambda p: planning.plan_soft(params.transitions, counts, r, p))(plans)
            ll, eps, marg = soft_loglik(beliefs, soft, teacher_action, mask, w)
            return Fits(params, policies, soft, beliefs, r, ll, eps, marg)

        if batch_size <= 0:
            return jax.vmap(one)((keys, weights))
        return jax.lax.map(one, (keys, weights), batch_size=batch_size)

    return run


class IndirectCV(NamedTuple):
    settings: list  # [(prior, cost, gamma, temperature)] (SETTING), the plain MDP last
    chosen: int  # the deployable policy's setting (index into settings)
    fold_chosen: np.ndarray  # [C] the setting chosen without child c
    loco_score: np.ndarray  # [G + 1] LOCO log-likelihood per second of each setting
    loco_marginal: float  # the same for the marginal model
    probs: np.ndarray  # [N, T, A] held-out action probabilities of the deployable procedure
    plain_probs: np.ndarray  # [N, T, A] LOCO action probabilities of the plain MDP
    fold_policies: np.ndarray  # [C, K] the procedure's (deterministic) policy without child c
    fold_policy_probs: np.ndarray  # [C, K, A] the same as deployed (its temperature)
    fold_plain_policies: np.ndarray  # [C, K]
    fold_rewards: np.ndarray  # [C, K]
    hmm: iohmm.HMMParams  # fitted on every child
    policy: np.ndarray  # [K] the deployable policy (deterministic)
    policy_probs: np.ndarray  # [K, A] the deployable policy as deployed (its temperature)
    plain_policy: np.ndarray  # [K] the plain MDP on the same HMM
    folds: list  # per child: dict of the held-out numbers (:func:`nested_cv`)
    full_policies: np.ndarray  # [G + 1, K] every setting planned on the HMM fitted on every child
    full_policy_probs: np.ndarray  # [G + 1, K, A] the same as deployed
    full_acting: np.ndarray  # [G + 1] their expected acting shares (every session)

    def chosen_planning(self) -> planning.Planning:
        """The deployable policy's setting as the planner takes it."""
        return as_planning(self.settings[self.chosen])


def _first_best(score, num_seconds) -> int:
    """The first setting whose score is the best within ``TIE`` nats per second: the most
    cautious of those that tie (:func:`settings`' order)."""
    score = np.asarray(score, np.float64)
    return int(np.flatnonzero(score >= score.max() - TIE * max(float(num_seconds), 1.0))[0])


def acting_probability(policy) -> np.ndarray:
    """[K]: the probability a robot in each state takes an action, for a deterministic policy
    [K] (0 or 1) or action probabilities [K, A]."""
    policy = np.asarray(policy)
    return (policy != NONE).astype(np.float64) if policy.ndim == 1 else 1.0 - policy[:, NONE]


def _acting(beliefs, policy, mask) -> float:
    """Expected share of seconds a robot playing ``policy`` ([K] or [K, A]) on its belief
    ([n, T, K]) takes an action, over the real seconds ([n, T]); NaN without one."""
    acts = acting_probability(policy)
    m = np.asarray(mask)
    return float((np.asarray(beliefs)[m] @ acts).mean()) if m.any() else float("nan")


def nested_cv(key, sessions, spec, ind, batch_size: int = 4) -> IndirectCV:
    """The nested LOCO of the module docstring on ``sessions`` (numpy or jax Sessions);
    ``spec``: evaluate.IndirectSpec, ``ind``: the ``imitation.indirect`` section. ``key``: the
    fits leaving out (0,) .. (C-1,) and () take ``split(key, C + 1)`` (as the plain LOCO does);
    the pair fits ``split(fold_in(key, 1), #pairs)``."""
    cands = settings(ind)
    G = len(cands) - 1  # the choosable ones
    child = np.asarray(sessions.child)
    C = int(child.max()) + 1
    sets = training_sets(C, pairs=G > 1)
    weights = np.stack([~np.isin(child, s) for s in sets]).astype(np.float32)
    keys = jax.random.split(key, C + 1)
    if len(sets) > C + 1:
        keys = jnp.concatenate([keys, jax.random.split(jax.random.fold_in(key, 1),
                                                       len(sets) - C - 1)])
    plans = planning.Planning(**{f: jnp.asarray([s[i] for s in cands], jnp.float32)
                                 for i, f in enumerate(SETTING)})
    fits = _fits_fn(spec, int(batch_size))(
        keys, jnp.asarray(sessions.observations), jnp.asarray(sessions.action),
        jnp.asarray(sessions.teacher_action), jnp.asarray(sessions.mask),
        jnp.asarray(weights), plans)
    fits = jax.tree.map(np.asarray, fits)
    index = {s: i for i, s in enumerate(sets)}
    mask = np.asarray(sessions.mask)
    seconds = mask.sum(-1)  # [N]
    of = lambda c: child == c

    def choose(excluded: tuple) -> int:
        """The setting with the best LOCO score over the children not in ``excluded``."""
        rest = [c for c in range(C) if c not in excluded]
        if G == 1 or not rest:
            return 0
        score = sum(fits.loglik[index[tuple(sorted((*excluded, c)))], :G][:, of(c)].sum(-1)
                    for c in rest)
        return _first_best(score, seconds[np.isin(child, rest)].sum())

    score = np.stack([fits.loglik[index[(c,)]][:, of(c)].sum(-1) for c in range(C)]).sum(0)
    chosen = _first_best(score[:G], seconds.sum())
    marginal = sum(fits.marginal[index[(c,)]][of(c)].sum() for c in range(C))
    A = NUM_ACTIONS
    probs = np.zeros(mask.shape + (A,), np.float32)
    plain = np.zeros_like(probs)
    fold_chosen, fold_pol, fold_soft, fold_plain, fold_rew, folds = [], [], [], [], [], []
    for c in range(C):
        f, sel = index[(c,)], of(c)
        g = choose((c,))
        pol, soft, pl = fits.policies[f, g], fits.soft[f, g], fits.policies[f, G]
        b = fits.beliefs[f][sel]
        probs[sel] = b @ soft
        plain[sel] = b @ np.eye(A, dtype=np.float32)[pl]
        n = max(int(seconds[sel].sum()), 1)
        teacher = np.asarray(sessions.teacher_action)[sel]
        folds.append(dict(
            child=c, setting=cands[g], eps=float(fits.eps[f, g]),
            policy=[ACTIONS[a] for a in pol], plain_policy=[ACTIONS[a] for a in pl],
            loglik=float(fits.loglik[f, g][sel].sum() / n),
            plain_loglik=float(fits.loglik[f, G][sel].sum() / n),
            marginal_loglik=float(fits.marginal[f][sel].sum() / n),
            acting_share=_acting(b, soft, mask[sel]),
            plain_acting_share=_acting(b, pl, mask[sel]),
            teacher_rate=float((teacher != NONE)[mask[sel]].mean()) if n else float("nan")))
        fold_chosen.append(g)
        fold_pol.append(pol)
        fold_soft.append(soft)
        fold_plain.append(pl)
        fold_rew.append(fits.rewards[f])
    full = index[()]
    total = max(int(seconds.sum()), 1)
    return IndirectCV(
        cands, chosen, np.asarray(fold_chosen), score / total, float(marginal / total), probs,
        plain, np.stack(fold_pol), np.stack(fold_soft), np.stack(fold_plain), np.stack(fold_rew),
        jax.tree.map(lambda x: x[full], fits.hmm), fits.policies[full, chosen],
        fits.soft[full, chosen], fits.policies[full, G], folds, fits.policies[full],
        fits.soft[full],
        np.asarray([_acting(fits.beliefs[full], p, mask) for p in fits.soft[full]]))


def nearest_rate(cv: IndirectCV, rate: float) -> int:
    """The choosable setting whose policy, on the HMM fitted on every child, acts nearest the
    teacher's ``rate`` (the smallest |log(acting share / rate)|, the first of ties): what the
    choice passed over where the deployable policy acts off her rate."""
    share = np.maximum(np.asarray(cv.full_acting[:len(cv.settings) - 1], np.float64), 1e-12)
    return int(np.argmin(np.abs(np.log(share / max(float(rate), 1e-12)))))


def policy_verdict(policy) -> str:
    """In words, what a policy does across its states, deterministic [K] or action
    probabilities [K, A] (a state acts if it takes an action with probability >= :data:`ACTS`):
    ``never acts``, ``acts in every state`` (in every second: probability 1 - ACTS or more
    everywhere), ``acts in one state only``, ``acts at one rate in every state`` (a Boltzmann
    policy whose acting probability is the same, within ACTS, in every state: a coin flip);
    all four degenerate: it acts never, always, with one state's timing or with none. Else
    ``acts in n of K states``, with the range of the acting states' probability where it is not
    0 or 1."""
    p = acting_probability(policy)
    K, acting = len(p), p >= ACTS
    if not acting.any():
        return "degenerate: never acts"
    if np.all(p >= 1.0 - ACTS):
        return "degenerate: acts in every state"
    if acting.sum() == 1:
        return "degenerate: acts in one state only"
    if p.max() - p.min() < ACTS:
        return f"degenerate: acts at one rate in every state ({p.mean():.2f}, a coin flip)"
    hard = np.all((p < ACTS) | (p >= 1.0 - ACTS))
    return f"acts in {int(acting.sum())} of {K} states" + (
        "" if hard else f", with probability {p[acting].min():.3f} to {p[acting].max():.3f}")


def is_degenerate(policy) -> bool:
    return policy_verdict(policy).startswith("degenerate")
