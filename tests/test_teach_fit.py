"""Learner theories fitted to rounds (mjxcoach.teach.fit): the likelihood against closed forms
and Monte Carlo, the particle filter against an exact toy, recovery of planted parameters."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

from mjxcoach.config import get_config
from mjxcoach.skills.library import find_library, synthetic_library
from mjxcoach.teach import data, fit, learners, study

TINY = {"teach.protocol.practice": 2, "teach.protocol.trial": 10,
        "teach.protocol.training": 30, "teach.protocol.evaluation": 10,
        "teach.protocol.participants_per_group": 2, "teach.library.num_synthetic": 6}


@pytest.fixture(scope="module")
def setup():
    config = get_config("quick", TINY)
    library = synthetic_library(config.sim, 6, jax.random.PRNGKey(config.seed + 1), 0.5)
    return config, library


@pytest.mark.parametrize("theory", ["strategy", "motor"])
def test_strike_log_prob_is_the_density_act_samples_from(setup, theory):
    """exp(log_prob) integrates to P(hit) over angle x speed (quadrature), and its mean angle,
    its miss probability and its share of followed strikes match 20,000 draws of act."""
    config, library = setup
    learner = learners.make_learner(config, 52, theory)
    params = jax.tree.map(lambda x: x[3], learner.sample(jax.random.PRNGKey(2), 8))
    state = learner.init(params, jax.random.PRNGKey(0))
    serve = library.s0[1, 2:4]
    shown = learners.Instruction(jnp.bool_(True), library.s_h[1], library.family[1])
    # jitted: run op by op, the two vmapped functions compile each of their primitives alone
    draws = jax.jit(jax.vmap(learner.act, (None, None, None, 0)))(
        state, serve, shown, jax.random.split(jax.random.PRNGKey(1), 20_000))
    angle = jnp.linspace(-learners.ANGLE_CLIP, learners.ANGLE_CLIP, 1201)
    speed = jnp.exp(jnp.linspace(np.log(0.2), np.log(10.0), 801))
    grid = learners.Strike(*jnp.meshgrid(angle, speed, indexing="ij"))
    density = jnp.exp(jax.jit(jax.vmap(jax.vmap(
        lambda a, s: learner.log_prob(state, serve, shown, learners.Strike(a, s)))))(*grid[:2]))
    da, ds = angle[1] - angle[0], jnp.diff(speed)
    by_angle = jnp.sum(0.5 * (density[:, 1:] + density[:, :-1]) * ds, 1)  # over speed
    hit_mass = float(jnp.sum(by_angle) * da)
    clipped = learner.log_prob(state, serve, shown, learners.Strike(jnp.float32(
        learners.ANGLE_CLIP), jnp.float32(1.0)))  # the clip's point mass (times the speed)
    missed = np.asarray(draws.missed)
    miss_lp = learner.log_prob(state, serve, shown,
                               learners.Strike(jnp.float32(0), jnp.float32(1), False, True))
    assert float(jnp.exp(miss_lp)) == pytest.approx(missed.mean(), abs=0.01)
    at_clip = np.abs(np.asarray(draws.angle)[~missed]) >= learners.ANGLE_CLIP - 1e-4
    assert hit_mass == pytest.approx((1 - missed.mean()) * (1 - at_clip.mean()), abs=0.015)
    assert np.isfinite(float(clipped))
    mean_angle = float(jnp.sum(by_angle * angle) * da) / hit_mass
    inside = np.asarray(draws.angle)[~missed][~at_clip]
    assert mean_angle == pytest.approx(inside.mean(), abs=0.01)


class Toy(NamedTuple):
    mu: jax.Array
    sd: jax.Array
    lr: jax.Array


def _toy_learner():
    """A one-number learner with a closed-form likelihood: it strikes at N(mu, sd) and the
    round scores when the angle is positive; mu moves by lr (outcome - 1/2) after each round,
    so the state is set by the outcomes alone and P(success) = Phi(mu / sd) exactly."""

    def init(p, key):
        return p

    def act(s, serve, instruction, key):
        return learners.Strike(s.mu + s.sd * jax.random.normal(key), jnp.float32(1.0))

    def update(s, serve, strike, outcome, instruction):
        return s._replace(mu=s.mu + s.lr * (jnp.asarray(outcome, jnp.float32) - 0.5))

    def log_prob(s, serve, instruction, strike):
        return sps_norm_logpdf(strike.angle, s.mu, s.sd)

    return learners.Learner(init, act, update, None, log_prob)


def sps_norm_logpdf(x, mu, sd):
    return jax.scipy.stats.norm.logpdf(x, mu, sd)


def _toy_rounds(outcomes, strikes=None):
    t = len(outcomes)
    observed = strikes is not None
    strike = np.zeros((t, 2), np.float32)
    if observed:
        strike[:, 0], strike[:, 1] = strikes, 1.0
    return fit.Rounds(jnp.zeros((t, 2)), learners.Instruction(
        jnp.zeros(t, bool), jnp.zeros((t, 4)), jnp.full(t, -1, jnp.int32)),
        jnp.asarray(outcomes, bool), jnp.asarray(strike), jnp.zeros(t, bool),
        jnp.full(t, observed), jnp.ones(t, bool), jnp.zeros(t, bool), jnp.zeros(t, jnp.int32))


def test_particle_filter_meets_the_closed_form_likelihood_of_outcomes():
    """Outcome-only rounds: the filter's summed log-likelihood is within 3 of its own
    Monte-Carlo sd (fit.particle_error) of the closed form sum log[p (1-L) + (1-p) L] with
    p = Phi(mu_t / sd); with the strikes recorded the exact path is the normal log-density."""
    learner = _toy_learner()
    params = Toy(jnp.float32(-0.3), jnp.float32(0.5), jnp.float32(0.2))
    outcomes = np.random.default_rng(0).random(40) < 0.5
    mu, closed = -0.3, 0.0
    for o in outcomes:
        p = sps.norm.cdf(mu / 0.5)
        p_obs = p * (1 - fit.LAPSE) + (1 - p) * fit.LAPSE
        closed += np.log(p_obs if o else 1 - p_obs)
        mu += 0.2 * (float(o) - 0.5)
    rounds = _toy_rounds(outcomes)
    round_fn = lambda serve, velocity: velocity[1] > 0  # the toy's angle sits in sin(angle)
    # the strike's velocity is speed (cos a, sin a); sin a > 0 <=> a > 0 for |a| < pi
    estimate = float(fit.log_likelihood(learner, params, rounds, jax.random.PRNGKey(0),
                                        round_fn, particles=512).sum())
    batch = jax.tree.map(lambda v: v[None], rounds)
    sd = float(fit.particle_error(learner, jax.tree.map(lambda v: v[None], params), batch,
                                  jax.random.PRNGKey(1), round_fn, particles=512, repeats=6)[0])
    assert abs(estimate - closed) <= 3 * sd + 0.05, (estimate, closed, sd)
    strikes = np.random.default_rng(1).normal(size=40).astype(np.float32)
    exact = fit.exact_log_likelihood(learner, params, _toy_rounds(strikes > 0, strikes))
    mu, want = -0.3, []
    for a in strikes:
        want.append(sps.norm.logpdf(a, mu, 0.5))
        mu += 0.2 * (float(a > 0) - 0.5)
    np.testing.assert_allclose(np.asarray(exact), want, rtol=1e-4, atol=1e-4)


def test_population_coordinates_round_trip(setup):
    config, _ = setup
    population = learners.population_from_config(config.teach.learner.strategy)
    z = jax.random.normal(jax.random.PRNGKey(0), (5, len(learners.StrategyParams._fields)))
    back = learners.z_from_params(population, learners.params_from_z(population, z))
    np.testing.assert_allclose(np.asarray(back), np.asarray(z), atol=2e-3)


def test_rounds_csv_gives_the_likelihood_of_the_simulated_logs(setup, tmp_path):
    """Written as rounds.csv (strikes empty where missed) and read back, a study's rounds have
    the same exact log-likelihood as the logs they came from."""
    config, library = setup
    protocol = study.protocol_from_config(config.teach)
    learner = learners.make_learner(config, protocol.num_rounds, "motor")
    logs = jax.jit(study.make_study(config, library, protocol, learner=learner))(
        jax.random.PRNGKey(3))
    path = tmp_path / "rounds.csv"
    data.logs_to_frame(logs).to_csv(path, index=False)
    frame = data.load_strikes(path, data.load_rounds(path))
    ids, from_csv = fit.rounds_from_frame(frame, library)
    from_logs = fit.rounds_from_logs(logs, library)
    params = learner.sample(jax.random.split(jax.random.PRNGKey(3))[0], protocol.num_participants)
    ll = jax.vmap(fit.exact_log_likelihood, (None, 0, 0))  # unplayed rounds: absent vs masked
    np.testing.assert_allclose(np.asarray(ll(learner, params, from_csv)).sum(1),
                               np.asarray(ll(learner, params, from_logs)).sum(1), rtol=1e-4)
    assert np.asarray(from_csv.missed).sum() == np.asarray(logs.missed).sum()


FIT_SETTINGS = [f"{k}={v}" for k, v in {**TINY, "teach.fit.steps": 8, "teach.fit.restarts": 1,
                                          "teach.fit.particles": 8, "teach.fit.directions": 2,
                                          "teach.fit.recovery_per_group": 0,
                                          "teach.power.replications": 4,
                                          "teach.power.per_group": (2, 3)}.items()]


@pytest.mark.slow
def test_study_fit_turns_a_pilot_into_fits_checks_and_power(tmp_path, capsys):
    """`train.py study --data rounds.csv --fit` on a rounds.csv written outside the study
    stage: every output, fitted populations that are valid `teach.learner` sections, and a
    pilot naming a skill the library lacks is a one-line error with exit 2."""
    import json

    from mjxcoach import cli

    config = get_config("quick", TINY)
    library, _ = find_library(config)
    logs = jax.jit(study.make_study(config, library))(jax.random.PRNGKey(9))
    frame = data.logs_to_frame(logs)
    pilot = tmp_path / "rounds.csv"
    frame.to_csv(pilot, index=False)
    args = ["study", "--data", str(pilot), "--fit"] + [a for s in FIT_SETTINGS
                                                         for a in ("--set", s)]
    assert cli.main([*args, "--run-dir", str(tmp_path / "run")]) in (0, None)
    run = tmp_path / "run"
    for name in ("fitted.json", "model_comparison.csv", "predictive.csv", "power.csv",
                 "figures/predictive.png"):  # recovery: test_recovery_of_a_small_cohort
        assert (run / name).exists(), name
    fitted = json.loads((run / "fitted.json").read_text())
    assert set(fitted["theories"]) == {"strategy", "motor"} and fitted["data"] == "strikes"
    overrides = [f"teach.learner.{t}.{k}={tuple(v)}" for t, f in fitted["theories"].items()
                 for k, v in f["population"].items()]
    get_config("quick", overrides)  # the fitted populations are valid config sections
    for f in fitted["theories"].values():
        assert len(f["participants"]) == frame["participant"].nunique()
    comparison = pd_read(run / "model_comparison.csv")
    assert (comparison["held_out_rounds"] > 0).all()
    assert fitted["chosen_theory"] == comparison.loc[comparison["held_out_log_lik"].idxmax(),
                                                     "theory"]
    assert "Preregistration text" in (run / "report.md").read_text()
    # a skill the library does not have: one line, exit 2
    bad = frame.copy()
    row = bad.index[(bad["instruction"] == 1)][0]
    bad.loc[row, "skill"] = "skill99"
    bad.to_csv(tmp_path / "bad.csv", index=False)
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        cli.main(["study", "--data", str(tmp_path / "bad.csv"), "--fit", "--run-dir",
                  str(tmp_path / "bad"), *args[4:]])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "skill99" in err[0], err


def pd_read(path):
    import pandas as pd

    return pd.read_csv(path)


def test_the_learners_doc_is_what_its_generator_writes():
    """docs/learners.md's tables are generated from the committed recovery and sensitivity
    rows (scripts/learners_doc.py), with a source for every field of both theories."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "learners_doc.py"
    spec = importlib.util.spec_from_file_location("learners_doc", path)
    doc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(doc)
    assert doc.render(doc.DOC.read_text()) == doc.DOC.read_text()


@pytest.mark.slow
def test_recovery_of_a_small_cohort_with_strikes(setup, tmp_path):
    """Simulate 32 participants per theory (a short protocol), fit every theory with strikes:
    the strike speed's parameters, observed in every round, are recovered (r >= 0.8), and the
    held-out log-likelihood picks the true theory for at least 70 % of each theory's
    participants (it picks it for about 85 % on this protocol; with 32 participants the share's
    binomial sd, about 0.06, leaves the bar two and a half sd below; with 20 it was one)."""
    config, library = setup
    settings = fit.FitSettings(steps=40, restarts=1)
    rows, models, fits = fit.recovery(config, library, jax.random.PRNGKey(0), 8, True, settings)
    r = rows.set_index(["theory", "parameter"])["r"]
    for theory, name in (("strategy", "preferred_speed"), ("strategy", "speed_noise"),
                         ("motor", "preferred_speed")):
        assert r[(theory, name)] >= 0.8, (theory, name, r[(theory, name)])
    right = models[models["true_theory"] == models["chosen_theory"]]
    assert (right["share"] >= 0.7).all(), right
    # every participant is given one theory; the parameter rows are the true theory's fit
    assert np.allclose(models.groupby("true_theory")["share"].sum(), 1.0)
    for truth, (true_z, fitted) in fits.items():
        assert set(fitted) == set(fit.THEORIES) and true_z.shape == fitted[truth].z.shape
    # the report section and figure `study --fit` writes from these tables
    from mjxcoach.teach import report

    text = "\n".join(report.fit_lines(rows, models, None, None, config.teach))
    assert "strategy, strikes: identifiable" in text and "preferred_speed (r = " in text
    assert fit.recovery_figure(rows, models, tmp_path / "recovery.png").exists()
