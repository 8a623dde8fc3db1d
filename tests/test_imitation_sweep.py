"""The imitation sweep over simulated cohorts: with the cohort axis sharded over 4 forced CPU
devices (in a subprocess: the device count is fixed when JAX starts) and two cohorts vmapped on
each, every cohort of the sweep is exactly the library's single-cohort evaluation (no vmap over
cohorts, no lax.map, one device) on that cohort's key.

Tiny shapes so the two compilations (the sweep, the oracle) stay short: 3 children, 60 s
sessions, 2 kernel scales (16 features), a 2-state HMM with 3 EM steps.
"""

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from mjxcoach import sharding
from mjxcoach.config import ConfigError, get_config
from mjxcoach.imitation import evaluate, sweep, triad
from mjxcoach.imitation.data import ACTIONS

ROOT = pathlib.Path(__file__).resolve().parents[1]

TINY = {"imitation.cohort.num_children": 3, "imitation.cohort.session_seconds": (60, 60),
        "imitation.evaluate.rhythm_window_s": 60, "imitation.evaluate.rhythm_samples": 2,
        "imitation.direct.num_scales": 2, "imitation.direct.ridges": (1.0,),
        "imitation.direct.max_iter": 20, "imitation.indirect.num_states": 2,
        "imitation.indirect.em_iters": 3, "imitation.indirect.restarts": 2,
        "imitation.evaluate.selection_newton_iters": 3, "imitation.evaluate.batch_size": 0,
        "imitation.sweep.num_cohorts": 8, "imitation.sweep.cohort_batch": 2,
        # the sweep plans with the configured settings; so does the evaluation when fixed
        "imitation.indirect.planning": "fixed"}
NUM = 8  # cohorts: 2 per device
FIELDS = ("table1_direct", "table1_indirect", "table1_truth", "table2_first", "table2_second")

SCRIPT = textwrap.dedent("""
    import pathlib, sys
    import conftest  # noqa: F401 - the suite's persistent compilation cache, here too
    import jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from test_imitation_sweep import NUM, TINY
    from mjxcoach.config import ConfigError, get_config
    from mjxcoach.imitation import stage, sweep
    from mjxcoach.io.rundir import open_run_dir
    out = pathlib.Path(sys.argv[1])
    config = get_config("quick", TINY)
    c = config.imitation
    keys = jax.random.split(jax.random.key(0), NUM)
    four = sweep.make_sweep(c, NUM, cohort_batch=2, devices=4).compile(keys)(keys)  # AOT
    assert len(four.table1_direct.sharding.device_set) == 4  # the cohort axis really is split
    try:
        sweep.make_sweep(c, 6, devices=4)
        raise AssertionError("6 cohorts over 4 devices must be refused")
    except ConfigError as e:
        assert "imitation.sweep.num_cohorts=6" in str(e), e
    # the stage's sweep: the config's 8 cohorts from key 0 on 4 devices, the program of `four`
    lines = stage.sweep_cohorts(c, jax.random.key(0), open_run_dir(out / "run", config), 4)
    (out / "section.md").write_text("\\n".join(lines))
    np.savez(out / "sweeps.npz", **{f: np.asarray(getattr(four, f)) for f in four._fields})
    print("SWEEP_DONE")
""")


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", "")
               + " --xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]))
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "SWEEP_DONE" in proc.stdout
    arrays = dict(np.load(out / "sweeps.npz"))
    return out, {f: arrays[f] for f in FIELDS}


def test_every_cohort_of_the_sharded_sweep_is_the_single_cohort_evaluation(swept):
    """Cohort k (device k // 2, the k % 2-th of its vmapped pair) against ``evaluate.evaluate``
    on the cohort that its key simulates, split as the sweep splits it."""
    _, four = swept
    for f in FIELDS:
        assert four[f].shape == (NUM, len(ACTIONS))
    # eight different cohorts, not one cohort eight times: any two differ by far more than the
    # rounding allowed below
    rows = four["table1_direct"]
    gaps = np.nanmax(np.abs(rows[:, None] - rows[None]), -1)[np.triu_indices(NUM, 1)]
    assert gaps.min() > 1e-2, gaps.min()
    c = get_config("quick", TINY).imitation
    for k, key in enumerate(jax.random.split(jax.random.key(0), NUM)):
        k_sim, k_eval = jax.random.split(key)
        sessions, truth = triad.simulate_cohort(c, k_sim)
        ev = evaluate.evaluate(c, sessions, k_eval)
        # XLA fuses the batched programs differently, and the fits (20 L-BFGS steps, 3 EM
        # steps, stopped before convergence) carry that rounding from step to step: 1e-4 on a
        # correlation, where two cohorts differ by more than 1e-2
        for model in ("direct", "indirect"):
            np.testing.assert_allclose(four[f"table1_{model}"][k],
                                       [ev.table1[a][model] for a in ACTIONS], rtol=0,
                                       atol=1e-4)
        np.testing.assert_allclose(four["table1_truth"][k],
                                   evaluate.table1_correlations(truth.teacher_probs, sessions, 2.0),
                                   rtol=1e-5, atol=1e-5)
        # the same feature groups are chosen in every cohort
        np.testing.assert_array_equal(four["table2_first"][k], [ev.table2[a][0] for a in ACTIONS])
        np.testing.assert_array_equal(four["table2_second"][k],
                                      [ev.table2[a][1] for a in ACTIONS])


def test_stage_writes_the_sweep_and_its_summary(swept):
    out, four = swept
    rows = pd.read_csv(out / "run" / "sweep.csv")
    assert list(rows.cohort) == list(range(NUM))
    for f, prefix in zip(FIELDS, ("direct", "indirect", "truth", "first", "second")):
        np.testing.assert_allclose(rows[[f"{prefix}_{a}" for a in ACTIONS]].to_numpy(), four[f],
                                   rtol=1e-6)
    summary = json.loads((out / "run" / "sweep.json").read_text())
    assert summary["num_cohorts"] == NUM
    np.testing.assert_allclose(summary["table1_direct"]["mean"], four["table1_direct"].mean(0),
                               rtol=1e-5)
    # over the cohorts where the action has a correlation (NaN where a model never varies)
    with np.errstate(invalid="ignore"):
        want = np.nanstd(four["table1_indirect"].astype(np.float64), 0)
    got = np.array([np.nan if v is None else v for v in summary["table1_indirect"]["std"]])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(summary["table1_truth"]["average_mean"],
                               four["table1_truth"].mean(), rtol=1e-5)
    # hand count: the share of cohorts whose first group is the most frequent one
    first = four["table2_first"]
    for a, (mode, share) in enumerate(zip(summary["table2_first_mode"],
                                          summary["table2_first_mode_share"])):
        assert share == pytest.approx(max(np.sum(first[:, a] == g) for g in first[:, a]) / NUM)
        assert np.sum(first[:, a] == mode) / NUM == pytest.approx(share)
    section = (out / "section.md").read_text()
    assert f"Sweep over {NUM} simulated cohorts" in section and " ± " in section
    assert "[sweep.csv](sweep.csv)" in section


def test_sweep_config_values_are_checked():
    with pytest.raises(ConfigError, match=r"imitation\.sweep\.num_cohorts"):
        get_config("quick", {"imitation.sweep.num_cohorts": -1})
    with pytest.raises(ConfigError, match=r"imitation\.sweep\.cohort_batch"):
        get_config("quick", {"imitation.sweep.cohort_batch": -2})


def test_padded_map_traces_once_and_drops_the_padding():
    """7 rows in batches of 3: lax.map traces the body twice (the 1-row remainder is a second
    program to compile); padded to 9 it is traced once, and the 7 results are f's own."""
    traced = []

    def f(x):
        traced.append(x.shape)
        return x * 2.0, x.sum()

    xs = jnp.arange(14.0).reshape(7, 2)
    jax.lax.map(f, xs, batch_size=3)
    assert len(traced) == 2
    traced.clear()
    doubled, sums = jax.jit(lambda xs: sharding.padded_map(f, xs, 3))(xs)
    assert len(traced) == 1
    np.testing.assert_array_equal(doubled, 2.0 * np.asarray(xs))
    np.testing.assert_array_equal(sums, np.asarray(xs).sum(1))


def test_the_sweep_traces_its_cohort_program_once(monkeypatch):
    """3 cohorts in batches of 2 on one device: the cohort program is traced once (tracing
    only, no compile), where lax.map alone would trace the remainder batch again."""
    traced = []
    make = sweep.make_cohort_eval

    def counted(imitation):
        one = make(imitation)

        def wrapped(key):
            traced.append(key.shape)
            return one(key)

        return wrapped

    monkeypatch.setattr(sweep, "make_cohort_eval", counted)
    c = get_config("quick", TINY).imitation
    out = jax.eval_shape(sweep.make_sweep(c, 3, cohort_batch=2, devices=1),
                         jax.random.split(jax.random.key(0), 3))
    assert len(traced) == 1
    assert out.table1_direct.shape == (3, len(ACTIONS))
