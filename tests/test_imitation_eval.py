"""RUBI evaluation: on a simulated cohort with a known teacher the direct model recovers her
policy (Table I, Table II), the rhythm measure, and the stage end to end on a coded-sessions CSV.

Measured on the quick cohort (seed 11): direct LOCO correlations ~0.4 for repeat, feedback and no
action, close to the ground-truth policy's own ceiling; the indirect model stays near 0 (as in
the paper's Table I).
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


@pytest.fixture(scope="module")
def staged(tmp_path_factory):
    """`train.py imitation --data coded.csv` on a simulated cohort (seed 11) whose teacher we
    know; the evaluation runs once, inside the stage."""
    from mjxcoach.imitation import stage
    from mjxcoach.io.rundir import open_run_dir
    from mjxcoach.pipeline import StageOptions

    config = config_lib.get_config("quick", [
        "imitation.loop.iterations=1", "imitation.loop.models=('direct',)",
        "imitation.direct.ridges=(1.0,)", "imitation.evaluate.rhythm_samples=8"])
    sessions, truth = triad.simulate_cohort(config.imitation, jax.random.key(11))
    tmp = tmp_path_factory.mktemp("imitation")
    csv = data.write_sessions(tmp / "coded.csv", sessions)
    run = open_run_dir(tmp / "run", config)
    section = stage.run(config, run, StageOptions(data=str(csv)))
    oracle = evaluate.table1_correlations(truth.policy_probs, sessions, 2.0)
    return run, section, oracle


def test_stage_writes_the_public_files(staged):
    run, section, _ = staged
    t1 = pd.read_csv(run.path / "table1.csv")
    t2 = pd.read_csv(run.path / "table2.csv")
    assert list(t1.columns) == ["action", "direct", "indirect"]
    assert list(t1.action) == [*data.ACTIONS, "average"]
    assert list(t2.columns) == ["action", "first", "second"]
    assert broken_links(section, run.path) == []
    rhythm = json.loads((run.path / "rhythm.json").read_text())
    assert {"direct", "indirect", "baseline"} <= set(rhythm)
    for fig in ("fig4_kernels", "fig5_relationships", "spectra", "loop"):
        assert (run.figures / f"{fig}.png").exists()
        assert f"figures/{fig}.png" in section
    loop = pd.read_csv(run.path / "loop.csv")
    assert list(loop.iteration) == [0, 1]
    assert "Table I" in section and "coded sessions" in section
    assert (run.path / "models" / "direct").exists()


def test_direct_model_recovers_the_teacher(staged):
    run, _, oracle = staged
    t1 = pd.read_csv(run.path / "table1.csv").set_index("action")
    direct, indirect = t1.direct[list(data.ACTIONS)].to_numpy(), t1.indirect.to_numpy()[:5]
    fb, rep = data.FEEDBACK, data.REPEAT
    # feedback after correct touches is learned nearly as well as the true policy predicts
    assert direct[fb] > 0.3 and direct[fb] > 0.8 * oracle[fb]
    assert direct[rep] > 0.25 and direct.mean() > 0.25
    # an action the indirect policy never takes has no correlation (NaN), as the average skips
    assert direct.mean() > np.nanmean(indirect) + 0.1
    assert t1.indirect["average"] == pytest.approx(np.nanmean(indirect), abs=1e-6)
    assert t1.direct["average"] == pytest.approx(direct.mean(), abs=1e-6)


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


def test_rhythm_beats_the_fixed_frequency_baseline(staged):
    run, _, _ = staged
    rhythm = json.loads((run.path / "rhythm.json").read_text())
    assert rhythm["direct"] > rhythm["baseline"]
    assert 0.0 <= rhythm["baseline"] <= 1.0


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
