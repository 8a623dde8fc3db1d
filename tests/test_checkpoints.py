"""The shipped artifacts in checkpoints/ load with the current code and still hold their recorded
evaluation (each test skips while its artifact has not shipped yet)."""

import json
import pathlib

import jax
import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXPERT = ROOT / "checkpoints" / "expert"
SKILLS = ROOT / "checkpoints" / "skills" / "skills.json"
N_SERVES = 16  # a CPU-sized sample of the held-out serves


@pytest.mark.skipif(not (EXPERT / "config.json").exists(), reason="no shipped expert yet")
def test_shipped_expert_still_scores_on_held_out_serves():
    from mjxcoach.rl import evaluate, networks
    from mjxcoach.rl.stage import build_env

    expert, config, network = networks.load_expert(EXPERT)
    recorded = json.loads((EXPERT / "eval.json").read_text())
    env = build_env(config)
    serves = evaluate.held_out_serves(config, N_SERVES)
    result = jax.jit(evaluate.make_evaluate(config, env, networks.expert_policy(network, expert)))(
        serves, jax.random.PRNGKey(config.rl.eval.seed + 1))
    main, _ = evaluate.summary(result, float(config.rl.constraints.tolerance))
    # binomial slack for 16 serves around the recorded rate (3 sd, at least one serve)
    p = recorded["success_rate"]
    slack = max(3 * np.sqrt(p * (1 - p) / N_SERVES), 1 / N_SERVES)
    assert main["success_rate"] >= p - slack, (main, recorded)
    assert main["max_violation"] <= max(recorded["max_violation"], 0.0) + \
        float(config.rl.constraints.tolerance)


@pytest.mark.skipif(not SKILLS.exists(), reason="no shipped skill library yet")
def test_shipped_skill_library_loads_back_identically(tmp_path):
    from mjxcoach.skills import library

    lib = library.load_json(SKILLS)
    assert lib.num_skills == 15
    library.save_json(lib, tmp_path / "again.json")
    assert json.loads((tmp_path / "again.json").read_text()) == json.loads(SKILLS.read_text())
