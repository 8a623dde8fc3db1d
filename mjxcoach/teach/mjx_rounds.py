"""The physics round model: the learner's hand mallet in ``AirHockeyEnv`` strikes the puck (MJX).

``make_round_fn(sim)(serve, strike_velocity) -> bool`` plays one round in MJX: the env is
reset with the serve, the scripted striker (``mjxcoach.sim.scripted.hand_strike_action``) drives
the hand mallet so that the struck puck leaves with ``strike_velocity`` (the learner's strike),
and the round succeeds when the env reports the puck in the goal after the hit, before the
episode ends (time limit ``sim.physics.max_time_s``, a miss, a stall or a second touch). The
arm is switched off and the hand on. It is pure JAX and vmaps like the analytic model, so
``make_study(..., round_fn=make_round_fn(config.sim))`` runs a whole study on physics.

The analytic model uses the same hitting line as the striker (``analytic.table_spec``), and
:func:`agreement` measures how often the two give the same outcome.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.sim import analytic, scripted


def learner_sim_config(sim_config):
    """The sim section with the hand on and the arm off (a copy)."""
    c = sim_config.copy_and_resolve_references()
    with c.unlocked():
        c.hand.enabled = True
        c.expert.enabled = False
    return c


def make_round_fn(sim, corrections: int = 1):
    """``round_fn(serve (2,), strike_velocity (2,)) -> bool`` on MJX; ``sim`` is the sim section.

    The scripted striker does not give the puck exactly the commanded velocity (the contact is
    soft and its timing approximate). With ``corrections`` > 0 the round is first played up to
    just after the hit, the command is corrected by the velocity error seen there
    (``command += strike - achieved``), and so on; then the round is played for real with the
    last command. Each correction costs a rollout of ``probe`` steps (up to the latest hit).
    """
    from mjxcoach.sim.env import AirHockeyEnv, scan_until  # MJX is heavy: only when asked

    learner_sim = learner_sim_config(sim)
    env = AirHockeyEnv(learner_sim)
    params = scripted.default_striker(learner_sim)
    num_steps = int(round(learner_sim.physics.max_time_s / learner_sim.physics.control_dt))
    spec = analytic.table_spec(sim)
    slowest = jnp.array([-min(learner_sim.serve.speed_x),
                         max(abs(v) for v in learner_sim.serve.vy)])
    latest_hit = float(analytic.serve_to_hit(spec, slowest).time)
    probe = min(num_steps, int(latest_hit / learner_sim.physics.control_dt) + 15)

    def play(serve, command, length):
        state = env.reset_with_serve(jax.random.PRNGKey(0), jnp.asarray(serve, jnp.float32))

        def step(carry, _):
            state, done, success = carry
            action = scripted.hand_strike_action(env, state, command, params)
            new = env.step(state, action)
            success = success | (new.info["goal"] & ~done)
            return (new, done | (new.done > 0), success), None

        (state, _, success), _ = scan_until(
            step, (state, jnp.zeros((), bool), jnp.zeros((), bool)), length,
            lambda carry: carry[1], outputs=False)
        return state, success

    def round_fn(serve, strike_velocity):
        strike_velocity = jnp.asarray(strike_velocity, jnp.float32)
        command = strike_velocity
        for _ in range(corrections):
            state, _ = play(serve, command, probe)
            achieved = state.info["hitting_state"][2:]
            ok = state.info["hitting_state_set"]
            command = jnp.where(ok, command + (strike_velocity - achieved), command)
        _, success = play(serve, command, num_steps)
        return success

    return round_fn


def sample_rounds(key, sim, n: int, angle_sd: float = 0.15):
    """``n`` random (serve, strike velocity) pairs like a learner's on the table of the sim
    section ``sim``: aimed near the goal (direct or banked) with angular noise ``angle_sd``,
    speeds 0.8-2 m/s."""
    spec = analytic.table_spec(sim)
    k_serve, k_kind, k_noise, k_speed = jax.random.split(key, 4)
    lo, hi = sim.serve.speed_x
    vlo, vhi = sim.serve.vy
    u = jax.random.uniform(k_serve, (n, 2))
    serve = jnp.stack([-(lo + (hi - lo) * u[:, 0]), vlo + (vhi - vlo) * u[:, 1]], -1)
    hit = jax.vmap(analytic.serve_to_hit, (None, 0))(spec, serve)
    kind = jax.random.randint(k_kind, (n,), 0, 3)
    ideal = analytic.family_angles(spec, hit.position)
    angle = jnp.take_along_axis(ideal, kind[:, None], 1)[:, 0]
    angle = angle + angle_sd * jax.random.normal(k_noise, (n,))
    speed = 0.8 + 1.2 * jax.random.uniform(k_speed, (n,))
    return serve, speed[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)


def learner_rounds(key, config, library, model: str | None = None, n: int = 256,
                   from_study: bool = True):
    """``n`` (serve, strike velocity) pairs played by the learner theory ``model`` (default
    ``teach.learner.model``), missed interceptions left out (no strike reaches the puck).

    ``from_study``: rounds drawn from one simulated study (analytic rounds; every stage and
    group, as the learner changes over the session); else novices' first strikes (fresh
    participants, random serves, a random skill of ``library`` shown half the time), which
    need no study to be compiled.
    """
    from mjxcoach.teach import curricula, learners, study  # noqa: PLC0415

    learner = learners.make_learner(
        config, study.protocol_from_config(config.teach).num_rounds, model)
    k_study, k_pick, k_people = jax.random.split(key, 3)
    if from_study:
        logs = jax.jit(study.make_study(config, library, learner=learner))(k_study)
        strike = np.asarray(logs.strike).reshape(-1, 2)
        serve = np.asarray(logs.serve).reshape(-1, 2)
        # a missed interception is logged as a failed round with its strike: drop those the
        # round model scores (they are misses), and every round not played
        spec = analytic.table_spec(config.sim, config.teach.rounds.max_bounces)
        velocity = strike[:, 1:] * np.stack([np.cos(strike[:, 0]), np.sin(strike[:, 0])], -1)
        scored = np.asarray(jax.jit(jax.vmap(lambda s, v: analytic.round_outcome(spec, s, v)))(
            serve, velocity))
        keep = np.asarray(logs.played).ravel() & (scored == np.asarray(logs.outcome).ravel())
        index = jax.random.choice(k_pick, np.flatnonzero(keep), (n,), replace=False)
        return jnp.asarray(serve[index]), jnp.asarray(velocity[index])
    serves = curricula.serve_range(config.sim)
    k_params, k_serve, k_skill, k_shown, k_act = jax.random.split(k_people, 5)
    params = learner.sample(k_params, 2 * n)
    states = jax.vmap(learner.init)(params, jax.random.split(k_people, 2 * n))
    serve = jax.vmap(curricula.random_serve, (0, None))(jax.random.split(k_serve, 2 * n), serves)
    skill = jax.random.randint(k_skill, (2 * n,), 0, library.num_skills)
    instruction = learners.Instruction(jax.random.bernoulli(k_shown, 0.5, (2 * n,)),
                                       library.s_h[skill], library.family[skill])
    strike = jax.jit(jax.vmap(learner.act))(states, serve, instruction,
                                            jax.random.split(k_act, 2 * n))
    hit = np.flatnonzero(~np.asarray(strike.missed, bool))[:n]
    return serve[hit], strike.velocity[hit]


def agreement(config, serve, strike, mjx_round_fn=None):
    """(fraction of equal outcomes, analytic outcomes, MJX outcomes) over a batch of rounds."""
    spec = analytic.table_spec(config.sim, config.teach.rounds.max_bounces)
    mjx_round_fn = make_round_fn(config.sim) if mjx_round_fn is None else mjx_round_fn
    analytic_out = jax.jit(jax.vmap(lambda s, v: analytic.round_outcome(spec, s, v)))(serve, strike)
    physics = jax.jit(jax.vmap(mjx_round_fn))(serve, strike)
    return jnp.mean((analytic_out == physics).astype(jnp.float32)), analytic_out, physics
