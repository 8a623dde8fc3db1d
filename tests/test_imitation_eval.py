"""RUBI evaluation: on a simulated cohort with a known teacher the direct model recovers her
policy (Table I, Table II, against her own actions and the merged ones), the indirect model's
deployable policy acts about as often as she does, the rhythm measure tells the direct model from
a coin flip and the fixed-frequency robot, and the stage runs end to end on a coded-sessions CSV.
The options (kernel shape, smoothing width, target, reward reading, pairing) each meet a
hand-computed case here or in test_imitation_models / test_imitation_data.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from linkcheck import broken_links

from mjxcoach import config as config_lib
from mjxcoach.imitation import data, evaluate, features, triad

# the indirect model's cross-validated planning grid, smaller than the preset's (4 x 4 x 2 x 5
# settings, 4 EM restarts) so the 37 nested fits run in the suite's budget; every test here
# asserts relations that hold for any grid
GRID = {"cv_priors": (0.0, 10.0), "cv_costs": (0.0, 0.05), "cv_gammas": (0.9,),
        "cv_temperatures": (0.0, 0.01)}


@pytest.fixture(scope="module")
def staged(tmp_path_factory):
    """`train.py imitation --data coded.csv` on a simulated cohort (seed 11) whose teacher we
    know; the evaluation runs once, inside the stage."""
    from mjxcoach.imitation import stage
    from mjxcoach.io.rundir import open_run_dir
    from mjxcoach.pipeline import StageOptions

    config = config_lib.get_config("quick", [
        "imitation.loop.iterations=1", "imitation.loop.models=('direct',)",
        "imitation.direct.ridges=(1.0,)", "imitation.evaluate.rhythm_samples=8",
        "imitation.indirect.restarts=2", *(f"imitation.indirect.{k}={v}" for k, v in GRID.items())])
    sessions, truth = triad.simulate_cohort(config.imitation, jax.random.key(11))
    tmp = tmp_path_factory.mktemp("imitation")
    csv = data.write_sessions(tmp / "coded.csv", sessions)
    run = open_run_dir(tmp / "run", config)
    section = stage.run(config, run, StageOptions(data=str(csv)))
    oracle = evaluate.table1_correlations(truth.teacher_probs, sessions, 2.0)
    return run, section, oracle


def test_stage_writes_the_public_files(staged):
    run, section, _ = staged
    t1 = pd.read_csv(run.path / "table1.csv")
    t2 = pd.read_csv(run.path / "table2.csv")
    assert list(t1.columns) == ["action", "direct", "indirect", "plain_mdp", "direct_merged",
                                "indirect_merged", "plain_mdp_merged", "paper_direct",
                                "paper_indirect"]
    assert list(t1.action) == [*data.ACTIONS, "average"]
    assert t1.paper_direct.iloc[-1] == 0.2912  # the paper's Table I, side by side
    assert list(t2.columns) == ["action", "first", "second", "first_merged", "second_merged",
                                "paper_first", "paper_second"]
    assert broken_links(section, run.path) == []
    rhythm = json.loads((run.path / "rhythm.json").read_text())
    assert {"direct", "indirect", "baseline", "coin_flip", "coin_flip_demeaned"} <= set(rhythm)
    grid = pd.read_csv(run.path / "indirect_grid.csv")
    assert set(grid.reward) == {"no_intervention", "as_printed"}
    assert "The simulated teacher" not in section  # coded data: no ground truth to state
    for fig in ("fig4_kernels", "fig5_relationships", "spectra", "loop"):
        assert (run.figures / f"{fig}.png").exists()
        assert f"figures/{fig}.png" in section
    loop = pd.read_csv(run.path / "loop.csv")
    assert list(loop.iteration) == [0, 1]
    assert "Table I" in section and "coded sessions" in section
    assert (run.path / "models" / "direct").exists()
    # the stage's record names the fits that "auto" chose on this device
    lines = (run.path / "metrics.jsonl").read_text().splitlines()
    record = next(r for r in map(json.loads, lines) if "direct_solver" in r)
    cpu = jax.default_backend() == "cpu"
    assert (record["direct_solver"], record["indirect_scan"]) == (
        ("lbfgs", "sequential") if cpu else ("newton", "sequential"))


def test_direct_model_recovers_the_teacher(staged):
    run, _, oracle = staged
    t1 = pd.read_csv(run.path / "table1.csv").set_index("action")
    direct, indirect = t1.direct[list(data.ACTIONS)].to_numpy(), t1.indirect.to_numpy()[:5]
    fb, rep = data.FEEDBACK, data.REPEAT
    # feedback after correct touches, and hints after long without one, are learned nearly as
    # well as knowing her rules predicts them
    for a in (fb, data.HINT):
        assert direct[a] > 0.3 and direct[a] > 0.8 * oracle[a]
    # over all five actions, more than half of it
    assert direct.mean() > 0.5 * np.nanmean(oracle)
    # fitted to her own actions, her repeats (the name again right after it was said) are
    # learned too
    assert direct[rep] > 0.8 * oracle[rep], (direct, oracle)
    # an action the indirect policy never takes has no correlation (NaN), as the average skips
    assert direct.mean() > np.nanmean(indirect) + 0.1
    assert t1.indirect["average"] == pytest.approx(np.nanmean(indirect), abs=1e-6)
    assert t1.direct["average"] == pytest.approx(direct.mean(), abs=1e-6)


def test_direct_model_is_fitted_to_the_target_it_is_scored_on(staged):
    """With an unpenalised intercept, the deployable model's mean P(action) over the seconds it
    was fitted on equals that action's rate in its training labels (the intercept's gradient is
    zero at the optimum): the teacher's own rates (the default target), not the merged ones,
    whose repeats add the robot's clock."""
    from mjxcoach.imitation import logistic
    from mjxcoach.io.checkpoints import load_pytree

    run, _, _ = staged
    s = data.load_sessions(run.path.parent / "coded.csv")[0]
    model = logistic.LogisticParams(**load_pytree(run.path / "models" / "direct"))
    feats = features.session_features(data.Sessions(*map(jnp.asarray, s)), 16, "box")
    mask = np.asarray(s.mask)
    mean_p = np.asarray(logistic.predict_proba(model, feats))[mask].mean(0)
    own = np.bincount(np.asarray(s.teacher_action)[mask], minlength=5) / mask.sum()
    merged = np.bincount(np.asarray(s.action)[mask], minlength=5) / mask.sum()
    np.testing.assert_allclose(mean_p, own, atol=2e-3)
    assert merged[data.REPEAT] > own[data.REPEAT] + 0.05  # the two labels differ here


def test_indirect_report_states_the_acting_rate_and_degenerate_policies(staged):
    """The deployable policy's acting share is a measured result, not a tuned one: the report
    states it beside the teacher's rate and the plain MDP's, says when it lies outside 0.5-2x,
    and names degenerate policies; the fold table is the CSV."""
    from mjxcoach.imitation import planning_cv

    run, section, _ = staged
    diag = json.loads((run.path / "indirect.json").read_text())
    ratio = diag["acting_share"] / diag["demonstrations_rate"]
    assert "The indirect model (deployable" in section
    assert f"a ratio of {ratio:.2f}" in section
    assert ("(outside 0.5-2x)" in section) == (not 0.5 <= ratio <= 2.0)
    assert diag["verdict"] == planning_cv.policy_verdict(np.asarray(diag["policy_probs"]))
    # the acting share is the deployed (Boltzmann) policy's expected one: its per-state acting
    # probability, 1 - P(none | s), under the mean belief
    assert diag["state_acting"] == pytest.approx(
        [1.0 - p[data.NONE] for p in diag["policy_probs"]])
    assert f"{diag['plain_acting_share']:.1%}" in section and diag["plain_verdict"] in section
    folds = pd.read_csv(run.path / "indirect_folds.csv")
    assert list(folds.child) == list(range(8))
    degenerate = int(folds.verdict.str.startswith("degenerate").sum())
    assert f"{degenerate} fold policies are degenerate" in section
    cv = pd.read_csv(run.path / "indirect_cv.csv")
    assert cv.plain_mdp.sum() == 1 and len(cv) == np.prod([len(v) for v in GRID.values()]) + 1
    assert cv[cv.plain_mdp].temperature.item() == 0.0  # the paper's MDP stays deterministic
    chosen = diag["setting"]
    # the deployable setting is the LOCO score's best (the first of the ties)
    best = cv[~cv.plain_mdp].loco_loglik.max()
    first = cv[~cv.plain_mdp & (cv.loco_loglik >= best - planning_cv.TIE)].iloc[0]
    assert tuple(first[list(planning_cv.SETTING)]) == tuple(chosen[f]
                                                            for f in planning_cv.SETTING)


def test_policy_verdicts_by_hand():
    from mjxcoach.imitation import planning_cv

    N, F = data.NONE, data.FEEDBACK
    assert planning_cv.policy_verdict([N, N, N]) == "degenerate: never acts"
    assert planning_cv.policy_verdict([F, data.HINT, F]) == "degenerate: acts in every state"
    assert planning_cv.policy_verdict([N, F, N]) == "degenerate: acts in one state only"
    assert planning_cv.policy_verdict([F, N, F, N]) == "acts in 2 of 4 states"
    # a Boltzmann policy [K, A]: a state acts if P(action) >= ACTS; its one-hot reads as above
    eye = np.eye(5)
    assert planning_cv.policy_verdict(eye[[N, F, N]]) == "degenerate: acts in one state only"
    soft = lambda *acting: np.stack([(1 - p) * eye[N] + p * eye[F] for p in acting])
    assert planning_cv.policy_verdict(soft(0.0, 1e-4, 0.0)) == "degenerate: never acts"
    assert planning_cv.policy_verdict(soft(1.0, 0.9999, 1.0)) == "degenerate: acts in every state"
    assert planning_cv.policy_verdict(soft(0.0, 0.3, 1e-4)) == "degenerate: acts in one state only"
    assert planning_cv.policy_verdict(soft(0.2, 0.2004, 0.2)) == (
        "degenerate: acts at one rate in every state (0.20, a coin flip)")
    assert planning_cv.policy_verdict(soft(0.05, 0.4, 0.0)) == (
        "acts in 2 of 3 states, with probability 0.050 to 0.400")


def test_table2_selects_the_contingencies(staged):
    run, _, _ = staged
    t2 = pd.read_csv(run.path / "table2.csv").set_index("action")
    # ground truth: feedback the second after a correct touch; repeats follow repeats
    assert t2.first["feedback"] == "child gave correct answer"
    assert t2.first["repeat"] == "teacher or robot said object name"
    assert (t2["first"] != t2["second"]).all()
    assert set(t2["first"]) <= set(features.GROUP_LABELS)
    # Fig. 5 draws each of its actions against the channel Table II selected first for it
    rel = json.loads((run.path / "relationships.json").read_text())
    assert set(rel) == {"repeat", "feedback", "hint"}
    for action, curve in rel.items():
        assert curve["channel"] == t2.first[action]
        assert sum(curve["count"]) > 0 and all(0 <= p <= 1 for p in curve["model"])


def test_fig5_salient_channel_falls_back_to_the_papers():
    first = np.array([6, 1, -1, 2, -1])  # hint (2) never coded: no group selected
    assert evaluate.salient_channels(first) == {
        data.REPEAT: 6, data.FEEDBACK: 2, data.HINT: evaluate.PAPER_SALIENT[data.HINT]}


def test_rhythm_tells_the_direct_model_from_a_coin_flip_and_the_baseline(staged):
    run, _, _ = staged
    rhythm = json.loads((run.path / "rhythm.json").read_text())
    lead = {k: rhythm[f"{k}_demeaned"] for k in ("direct", "coin_flip", "baseline")}
    assert lead["direct"] > lead["coin_flip"] and lead["direct"] > lead["baseline"], lead
    assert 0.0 <= rhythm["baseline"] <= 1.0
    # with the 0-frequency term kept, the coin flip alone scores near the top (why it is second)
    assert rhythm["coin_flip"] > 0.9


def test_coin_flip_spectrum_closed_form():
    # independent Bernoulli(p) seconds: E|X_k|^2 = n p (1 - p) for k > 0, + (n p)^2 at k = 0
    p, n = 0.2, 120
    rng = np.random.default_rng(0)
    x = rng.random((400, 2 * n)) < p
    sampled = evaluate.power_spectrum(x, np.ones_like(x), n)
    np.testing.assert_allclose(sampled[1:].mean(), n * p * (1 - p), rtol=0.03)
    assert sampled[0] == pytest.approx(n * p * (1 - p) + (n * p) ** 2, rel=0.03)
    exact = evaluate.coin_flip_spectrum(p, n)
    np.testing.assert_allclose(exact[1:], n * p * (1 - p))
    assert exact[0] == pytest.approx(n * p * (1 - p) + (n * p) ** 2)
    demeaned = evaluate.power_spectrum(x, np.ones_like(x), n, demean=True)
    assert evaluate.coin_flip_spectrum(p, n, demean=True)[0] == 0.0 == pytest.approx(
        demeaned[0], abs=1e-9)
    # removing the mean changes only the 0-frequency term
    np.testing.assert_allclose(demeaned[1:].mean(), n * p * (1 - p), rtol=0.04)


def test_target_and_smoothing_width_by_hand():
    # one session: the robot says the name at 0, the teacher gives feedback at 3; a model
    # predicting repeat exactly where the robot acted correlates 1 with the merged repeats
    # and has no correlation with her own (she never repeats)
    T = 8
    robot = np.full((1, T), data.NONE).astype(np.int32)
    robot[0, 0] = data.REPEAT
    teacher = np.full((1, T), data.NONE).astype(np.int32)
    teacher[0, 3] = data.FEEDBACK
    s = data.Sessions(np.zeros((1, T, 4), np.float32), data.joint_action(teacher, robot),
                      teacher, robot, np.ones((1, T), bool), np.zeros(1, np.int32))
    assert list(np.asarray(evaluate.target_action(s, "teacher"))[0]) == list(teacher[0])
    probs = np.asarray(jax.nn.one_hot(jnp.asarray(s.action), 5))
    sigma = 1e-3  # no smoothing: the 0/1 series themselves
    merged = evaluate.table1_correlations(probs, s, sigma, "merged")
    own = evaluate.table1_correlations(probs, s, sigma, "teacher")
    assert merged[data.REPEAT] == pytest.approx(1.0, abs=1e-5)
    assert np.isnan(own[data.REPEAT])  # she never repeats: no correlation
    assert own[data.FEEDBACK] == pytest.approx(1.0, abs=1e-5)
    # "width 2 seconds" as a full width at half maximum: the kernel is at half its peak 1 s out
    sig = evaluate.smoothing_sigma(2.0, "fwhm")
    assert sig == pytest.approx(2.0 / 2.3548, rel=1e-4)
    assert evaluate.smoothing_sigma(2.0, "sigma") == 2.0
    spike = jnp.zeros((1, 21)).at[0, 10].set(1.0)
    sm = np.asarray(evaluate.gaussian_smooth(spike, jnp.ones((1, 21), bool), sig))[0]
    assert sm[11] / sm[10] == pytest.approx(0.5, rel=1e-4)
    with pytest.raises(ValueError, match="must be one of teacher, merged"):
        evaluate.target_action(s, "robot")


def test_spectrum_and_smoothing_by_hand():
    # a pulse every 10 s over a 120 s window: power only at multiples of 120/10 = 12 bins
    x = np.zeros((1, 240), bool)
    x[0, ::10] = True
    spec = evaluate.power_spectrum(x, np.ones((1, 240), bool), 120)
    assert set(np.flatnonzero(spec > 1e-9)) == set(range(0, 61, 12))
    assert spec[0] == pytest.approx(12.0**2)
    assert evaluate.cosine(spec, spec) == pytest.approx(1.0)
    # Gaussian smoothing keeps the mass of an interior spike; weighted corr = Pearson
    spike = jnp.zeros((1, 50)).at[0, 25].set(1.0)
    sm = evaluate.gaussian_smooth(spike, jnp.ones((1, 50), bool), 2.0)
    assert float(sm.sum()) == pytest.approx(1.0, abs=1e-5) and int(sm.argmax()) == 25
    rng = np.random.default_rng(0)
    a, b = rng.random(30), rng.random(30)
    r = float(evaluate.weighted_corr(jnp.asarray(a), jnp.asarray(b), jnp.ones(30)))
    assert r == pytest.approx(np.corrcoef(a, b)[0, 1], abs=1e-5)


def test_constant_series_have_no_correlation_and_no_rhythm():
    """A model that never changes its prediction, or an action never coded, gets NaN (shown as
    n/a), not a correlation of 0 that would enter the average or win a tie in Table II; a
    series with no full window, or none left after removing the mean, has no rhythm."""
    from mjxcoach.imitation import sweep

    rng = np.random.default_rng(1)
    b, w = jnp.asarray(rng.random(40)), jnp.ones(40)
    assert np.isnan(float(evaluate.weighted_corr(jnp.full(40, 0.3), b, w)))
    assert np.isnan(float(evaluate.weighted_corr(b, jnp.zeros(40), w)))
    assert np.isfinite(float(evaluate.weighted_corr(b, b**2, w)))
    short = evaluate.power_spectrum(np.ones((1, 60), bool), np.ones((1, 60), bool), 120)
    assert np.isnan(evaluate.cosine(short, short))
    flat = evaluate.power_spectrum(np.ones((1, 240), bool), np.ones((1, 240), bool), 120, True)
    assert np.isnan(evaluate.cosine(flat, flat))
    # the sweep summary: NaN entries leave the averages, a -1 (no group) leaves the modes
    t1 = np.array([[0.2, np.nan, 0.4, 0.1, 0.3], [0.4, np.nan, 0.2, 0.3, 0.1]])
    first = np.array([[1, 2, 3, -1, 0], [1, 2, 4, -1, 0]])
    out = sweep.summarize(sweep.SweepMetrics(t1, t1, t1, first, first))
    assert out["table1_direct"]["mean"][1] is None
    assert out["table1_direct"]["mean"][0] == pytest.approx(0.3)
    assert out["table1_direct"]["average_mean"] == pytest.approx(0.25)
    assert out["table2_first_mode"][3] == -1 and out["table2_first_mode_share"][3] == 0.0
    assert out["table2_first_mode"][0] == 1 and out["table2_first_mode_share"][0] == 1.0


def test_timing_profile_and_skill_by_hand():
    """Onsets are the seconds a channel comes on; the profile at lag l is the mean of the series
    l seconds after them; a model with the demonstrations' own profile has skill 1, the coin
    flip's flat profile 0, and one that acts at the wrong lag less than 0."""
    T = 12
    obs = np.zeros((1, T, 4), np.float32)
    obs[0, [2, 3, 7], 0] = 1  # child right at 2-3 (one onset, at 2) and at 7
    mask = np.ones((1, T), bool)
    onsets = evaluate.event_onsets(obs, mask)
    assert list(np.flatnonzero(onsets[0, :, 0])) == [2, 7]
    acts = np.zeros((1, T))
    acts[0, [4, 9]] = 1  # she acts 2 s after each onset
    prof, counts = evaluate.lag_profile(acts, onsets, mask, max_lag=3)
    np.testing.assert_allclose(prof[0], [0.0, 1.0, 0.0])
    assert list(counts[0]) == [2, 2, 2] and np.isnan(prof[1]).all()  # channel 1 never on
    rate = acts.mean()
    assert evaluate.timing_skill(prof, prof, counts, rate) == pytest.approx(1.0)
    assert evaluate.timing_skill(np.full_like(prof, rate), prof, counts, rate) == pytest.approx(0)
    late = np.roll(prof, 1, axis=1)
    assert evaluate.timing_skill(late, prof, counts, rate) < 0


def test_rhythm_verdict_follows_its_numbers(staged):
    run, section, _ = staged
    rhythm = json.loads((run.path / "rhythm.json").read_text())
    skill = rhythm["timing"]["skill"]
    assert skill["coin_flip"] == pytest.approx(0.0)
    for name, v in rhythm["verdict"].items():
        assert v["timing"] == (skill[name] > 0)
        assert v["spectrum_demeaned"] == (rhythm[f"{name}_demeaned"]
                                          > rhythm["coin_flip_demeaned"])
        assert v["spectrum"] == (rhythm[name] > rhythm["coin_flip"])
    assert "On the timing after the child's events:" in section
    # the direct model, fitted to her own actions, acts at her moments after the child's events
    assert rhythm["verdict"]["direct"]["timing"], skill


def test_fresh_cohort_lines_count_and_explain_the_off_rate_cohorts():
    """report.fresh_lines on two hand-made fresh_cohorts.csv rows: one deployable policy at
    1.5x the teacher's rate, one at 0.1x; the count of cohorts within 0.5-2x is 1, and only the
    second gets the reason, with its nearest-rate setting's score and the difference."""
    from mjxcoach.imitation import planning_cv, report

    c = config_lib.get_config("quick").imitation
    row = lambda i, acting, near_acting, near_ll: dict(
        cohort=i, target_rate=0.2, indirect_acting=acting, plain_acting=1.0,
        indirect_acting_states=int(acting > 0.1),
        indirect_verdict="acts in 2 of 4 states", plain_verdict="degenerate: acts in every state",
        **dict(zip(planning_cv.SETTING, (10.0, 0.05, 0.9, 0.01))), loco_loglik=-0.70,
        marginal_loglik=-0.75,
        **{f"nearest_{f}": v for f, v in zip(planning_cv.SETTING, (0.0, 0.0, 0.5, 0.03))},
        nearest_acting=near_acting, nearest_loglik=near_ll, fold_acting_min=0.0,
        fold_acting_max=0.5, **{f"table1_{m}_{a.lower()}": 0.1 for a in (*data.ACTIONS, "Average")
                                 for m in ("direct", "indirect", "plain_mdp", "truth")})
    fresh = pd.DataFrame([row(0, 0.3, 0.3, -0.70), row(1, 0.02, 0.19, -0.725)])
    text = "\n".join(report.fresh_lines(fresh, c))
    assert "acts within 0.5-2x of the teacher's rate in 1 of 2 cohorts" in text
    assert "Cohort 0," not in text
    assert "Cohort 1, its deployable policy at 0.10x the teacher's rate; why: the setting" in text
    assert ("(prior 0, cost 0, discount 0.5, temperature 0.03, acting in 19.0% of the seconds) "
            "scores -0.7250 nats per second in the leave-one-child-out, 0.0250 below") in text
    assert "acting as often as she does" in text
    # its deterministic policy acts in no state (the row says 0): only its temperature acts
    assert text.count('Its best action is "none" in every hidden state') == 1
