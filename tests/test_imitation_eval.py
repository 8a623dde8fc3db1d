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

from mjxcoach import config as config_lib
from mjxcoach.imitation import data, evaluate, features, triad


@pytest.fixture(scope="module")
def evaluated():
    config = config_lib.get_config("quick", [
        "imitation.loop.iterations=1", "imitation.loop.models=('direct',)",
        "imitation.direct.ridges=(1.0,)", "imitation.evaluate.rhythm_samples=8"])
    c = config.imitation
    sessions, truth = triad.simulate_cohort(c, jax.random.key(11))
    ev = evaluate.evaluate(c, sessions, jax.random.key(1))
    oracle = evaluate.table1_correlations(truth.policy_probs, sessions, 2.0)
    return config, sessions, ev, oracle


def test_direct_model_recovers_the_teacher(evaluated):
    _, _, ev, oracle = evaluated
    direct = np.array([ev.table1[a]["direct"] for a in data.ACTIONS])
    indirect = np.array([ev.table1[a]["indirect"] for a in data.ACTIONS])
    fb, rep = data.FEEDBACK, data.REPEAT
    # feedback after correct touches is learned nearly as well as the true policy predicts
    assert direct[fb] > 0.3 and direct[fb] > 0.8 * oracle[fb]
    assert direct[rep] > 0.25 and direct.mean() > 0.25
    assert direct.mean() > indirect.mean() + 0.1
    # LOCO probabilities are distributions over the 5 actions
    np.testing.assert_allclose(ev.direct_probs.sum(-1), 1.0, atol=1e-4)
    np.testing.assert_allclose(ev.indirect_probs.sum(-1), 1.0, atol=1e-4)


def test_table2_selects_the_contingencies(evaluated):
    _, _, ev, _ = evaluated
    labels = features.GROUP_LABELS
    # ground truth: feedback the second after a correct touch; repeats follow repeats
    assert labels[ev.table2["feedback"][0]] == "child gave correct answer"
    assert labels[ev.table2["repeat"][0]] == "teacher or robot said object name"
    for first, second in ev.table2.values():
        assert first != second
    # the chosen group is the best of its round
    s = ev.selection_scores
    for i, a in enumerate(data.ACTIONS):
        assert ev.table2[a][0] == int(np.nanargmax(s[i, 0]))


def test_rhythm_beats_the_fixed_frequency_baseline(evaluated):
    _, _, ev, _ = evaluated
    assert ev.rhythm["direct"] > ev.rhythm["baseline"]
    assert 0.0 <= ev.rhythm["baseline"] <= 1.0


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


def test_stage_on_coded_sessions_csv(evaluated, tmp_path):
    """`train.py imitation --data sessions.csv`: the files of the public surface."""
    from mjxcoach.imitation import stage
    from mjxcoach.io.rundir import open_run_dir
    from mjxcoach.pipeline import StageOptions

    config, sessions, ev, _ = evaluated
    csv = data.write_sessions(tmp_path / "coded.csv", sessions)
    run = open_run_dir(tmp_path / "run", config)
    section = stage.run(config, run, StageOptions(data=str(csv)))
    t1 = pd.read_csv(run.path / "table1.csv")
    t2 = pd.read_csv(run.path / "table2.csv")
    assert list(t1.columns) == ["action", "direct", "indirect"]
    assert list(t2.columns) == ["action", "first", "second"]
    # same sessions -> same Table I as the library call
    np.testing.assert_allclose(t1.direct[:5], [ev.table1[a]["direct"] for a in data.ACTIONS],
                               atol=1e-4)
    rhythm = json.loads((run.path / "rhythm.json").read_text())
    assert {"direct", "indirect", "baseline"} <= set(rhythm)
    for fig in ("fig4_kernels", "fig5_relationships", "spectra", "loop"):
        assert (run.figures / f"{fig}.png").exists()
        assert f"figures/{fig}.png" in section
    loop = pd.read_csv(run.path / "loop.csv")
    assert list(loop.iteration) == [0, 1]
    assert "Table I" in section and "coded sessions" in section
