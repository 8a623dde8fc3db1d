"""The imitation sweep over simulated cohorts: sharding the cohort axis over 4 forced CPU devices
changes nothing (in a subprocess: the device count is fixed when JAX starts), and one cohort of the
sweep is exactly the library's single-cohort evaluation (no vmap over cohorts, no lax.map, one
device) on that cohort's key.

Tiny shapes so the three compilations (4 devices, 1 device, the oracle) stay short: 3 children,
60 s sessions, 2 kernel scales (16 features), a 2-state HMM with 3 EM steps.
"""

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pandas as pd
import pytest

from mjxcoach.config import ConfigError, get_config
from mjxcoach.imitation import evaluate, triad
from mjxcoach.imitation.data import ACTIONS

ROOT = pathlib.Path(__file__).resolve().parents[1]

TINY = {"imitation.cohort.num_children": 3, "imitation.cohort.session_seconds": (60, 60),
        "imitation.evaluate.rhythm_window_s": 60, "imitation.evaluate.rhythm_samples": 2,
        "imitation.direct.num_scales": 2, "imitation.direct.ridges": (1.0,),
        "imitation.direct.max_iter": 20, "imitation.indirect.num_states": 2,
        "imitation.indirect.em_iters": 3, "imitation.indirect.restarts": 2,
        "imitation.evaluate.selection_newton_iters": 3, "imitation.evaluate.batch_size": 0,
        "imitation.sweep.num_cohorts": 4, "imitation.sweep.cohort_batch": 1}
FIELDS = ("table1_direct", "table1_indirect", "table1_truth", "table2_first", "table2_second")

SCRIPT = textwrap.dedent("""
    import pathlib, sys
    import conftest  # noqa: F401 - the suite's persistent compilation cache, here too
    import jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from test_imitation_sweep import TINY
    from mjxcoach.config import ConfigError, get_config
    from mjxcoach.imitation import stage, sweep
    from mjxcoach.io.rundir import open_run_dir
    out = pathlib.Path(sys.argv[1])
    config = get_config("quick", TINY)
    c = config.imitation
    keys = jax.random.split(jax.random.key(0), 4)
    four = sweep.make_sweep(c, 4, cohort_batch=1, devices=4)(keys)
    assert len(four.table1_direct.sharding.device_set) == 4  # the cohort axis really is split
    one = sweep.make_sweep(c, 4, cohort_batch=2, devices=1)(keys)  # and batched differently
    try:
        sweep.make_sweep(c, 6, devices=4)
        raise AssertionError("6 cohorts over 4 devices must be refused")
    except ConfigError as e:
        assert "imitation.sweep.num_cohorts=6" in str(e), e
    # the stage's sweep: 4 cohorts from key 0 on 4 devices, the same program as `four`
    lines = stage.sweep_cohorts(c, jax.random.key(0), open_run_dir(out / "run", config), 4)
    (out / "section.md").write_text("\\n".join(lines))
    np.savez(out / "sweeps.npz", **{f"{name}_{f}": np.asarray(getattr(m, f))
                                    for name, m in (("four", four), ("one", one))
                                    for f in m._fields})
    print("SWEEP_DONE")
""")


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]))
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "SWEEP_DONE" in proc.stdout
    arrays = dict(np.load(out / "sweeps.npz"))
    return out, {name: {f: arrays[f"{name}_{f}"] for f in FIELDS} for name in ("four", "one")}


def test_sharded_over_4_devices_equals_one_device(swept):
    _, r = swept
    for f in FIELDS:
        four, one = r["four"][f], r["one"][f]
        assert four.shape == (4, len(ACTIONS))
        if f.startswith("table1"):  # XLA may fuse the batched programs differently: rounding
            np.testing.assert_allclose(four, one, rtol=1e-5, atol=1e-5)
        else:  # the same feature groups are chosen in every cohort
            np.testing.assert_array_equal(four, one)
    # four different cohorts, not one cohort four times
    assert len({tuple(np.round(row, 4)) for row in r["one"]["table1_direct"]}) == 4


def test_one_cohort_equals_the_single_cohort_evaluation(swept):
    """Cohort 3 (the second lax.map batch on one device, the last device on four) against
    ``evaluate.evaluate`` on the cohort that its key simulates, split as the sweep splits it."""
    _, r = swept
    c = get_config("quick", TINY).imitation
    k_sim, k_eval = jax.random.split(jax.random.split(jax.random.key(0), 4)[3])
    sessions, truth = triad.simulate_cohort(c, k_sim)
    ev = evaluate.evaluate(c, sessions, k_eval)
    one = {f: v[3] for f, v in r["one"].items()}
    for model in ("direct", "indirect"):
        np.testing.assert_allclose(one[f"table1_{model}"],
                                   [ev.table1[a][model] for a in ACTIONS], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(one["table1_truth"],
                               evaluate.table1_correlations(truth.policy_probs, sessions, 2.0),
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(one["table2_first"], [ev.table2[a][0] for a in ACTIONS])
    np.testing.assert_array_equal(one["table2_second"], [ev.table2[a][1] for a in ACTIONS])


def test_stage_writes_the_sweep_and_its_summary(swept):
    out, r = swept
    four = r["four"]
    rows = pd.read_csv(out / "run" / "sweep.csv")
    assert list(rows.cohort) == [0, 1, 2, 3]
    for f, prefix in zip(FIELDS, ("direct", "indirect", "truth", "first", "second")):
        np.testing.assert_allclose(rows[[f"{prefix}_{a}" for a in ACTIONS]].to_numpy(), four[f],
                                   rtol=1e-6)
    summary = json.loads((out / "run" / "sweep.json").read_text())
    assert summary["num_cohorts"] == 4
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
        assert share == pytest.approx(max(np.sum(first[:, a] == g) for g in first[:, a]) / 4)
        assert np.sum(first[:, a] == mode) / 4 == pytest.approx(share)
    section = (out / "section.md").read_text()
    assert "Sweep over 4 simulated cohorts" in section and " ± " in section
    assert "[sweep.csv](sweep.csv)" in section


def test_sweep_config_values_are_checked():
    with pytest.raises(ConfigError, match=r"imitation\.sweep\.num_cohorts"):
        get_config("quick", {"imitation.sweep.num_cohorts": -1})
    with pytest.raises(ConfigError, match=r"imitation\.sweep\.cohort_batch"):
        get_config("quick", {"imitation.sweep.cohort_batch": -2})
