"""Shared test setup: CPU JAX, float32, and JAX's persistent compilation cache.

The cache (``.jax_cache/`` at the repo root, ignored by git) makes a second run of the suite skip
most XLA compilations; the suite must still pass within its time budget on a cold cache.
Compiled functions that several tests need live in session-scoped fixtures.
"""

import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The suite's time goes to XLA compiling (MJX steps, EM loops), not to running: LLVM at -O0
# compiles about a third faster and runs the small test shapes about half as fast, a net gain;
# XLA's CPU elemental emitter in place of its MLIR fusion emitters compiles the large programs
# (a study's scan, PPO's training epoch) about a third faster again. Subprocesses and notebook
# kernels inherit both; MJXCOACH_TEST_XLA_OPT=1 compiles as usual.
if os.environ.get("MJXCOACH_TEST_XLA_OPT") != "1":
    os.environ["XLA_FLAGS"] = " ".join(
        [os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0",
         "--xla_cpu_use_fusion_emitters=false"]).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

# MJXCOACH_JAX_CACHE=/tmp/empty-dir times the suite on a cold cache.
_CACHE = os.environ.get(
    "MJXCOACH_JAX_CACHE", pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"
)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


# Test files go to worker processes whole (`--dist loadgroup`, one group per file), so a file's
# module-scoped fixtures are built once. These files compile the same MJX programs (the shipped
# experts evaluated and rolled out on the same serves at the same sizes): one worker runs them
# one after another, so each program is compiled once and then read from the persistent cache.
SHARED_PROGRAMS = {"test_checkpoints.py", "test_skills_stage.py"}
# a notebook runs beside the tests that compile its programs at its sizes (the others alone)
NOTEBOOK_GROUPS = {"02_expert.ipynb": "shipped_experts", "03_skills.ipynb": "shipped_experts",
                   "05_imitation.ipynb": "test_imitation_eval.py"}


# The groups that take longest, longest first: they are sent to the workers first (with
# `--no-loadscope-reorder`, pyproject.toml), so the short groups fill in around them and the
# suite does not end with one worker running a long group alone. xdist's own order (the most
# tests first) sent the notebooks, one test each, last. A group not listed goes after these,
# in collection order; the order only shapes the schedule, never what runs.
LONGEST_FIRST = ("shipped_experts", "test_imitation_eval.py", "test_teach_fit.py",
                 "test_teach_mjx_rounds.py", "test_sim_env.py", "test_teach_study.py",
                 "test_coach_browser.py", "test_rl_ppo.py", "test_sharding.py",
                 "test_imitation_sweep.py", "test_imitation_planted.py",
                 "notebook 01_sim.ipynb", "test_readme_api.py", "test_rl_expert.py",
                 "notebook 04_teaching_study.ipynb", "test_coach_server.py",
                 "test_skills_vqvae.py", "test_imitation_models.py", "test_teach_calibration.py",
                 "test_teach_power.py", "test_api.py")


def pytest_collection_modifyitems(config, items):
    groups = {}
    for item in items:
        name = item.path.name
        group = "shipped_experts" if name in SHARED_PROGRAMS else name
        if name == "test_notebooks.py":
            notebook = item.name.split("[", 1)[-1].rstrip("]")
            group = NOTEBOOK_GROUPS.get(notebook, f"notebook {notebook}")
        item.add_marker(pytest.mark.xdist_group(group))
        groups[item.nodeid] = group
    rank = {g: i for i, g in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(groups[item.nodeid], len(rank)))  # stable
