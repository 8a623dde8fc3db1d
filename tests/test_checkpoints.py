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


def test_quick_on_cpu_starts_from_a_shipped_expert_only_when_one_ships(tmp_path, capsys):
    from mjxcoach import config as config_lib
    from mjxcoach.pipeline import StageOptions
    from mjxcoach.rl.stage import use_shipped

    assert jax.default_backend() == "cpu"
    quick, paper = config_lib.get_config("quick"), config_lib.get_config("paper")
    never = config_lib.get_config("quick", ["rl.shipped=never"])
    always = config_lib.get_config("paper", ["rl.shipped=always"])
    plain = StageOptions()
    missing = tmp_path / "none"
    assert not use_shipped(quick, plain, missing)  # nothing ships: train
    (tmp_path / "config.json").write_text("{}")
    assert use_shipped(quick, plain, tmp_path)
    assert "using the shipped" in capsys.readouterr().out  # says so in one line
    assert not use_shipped(never, plain, tmp_path)
    assert not use_shipped(paper, plain, tmp_path)  # larger presets train
    assert use_shipped(paper, StageOptions(from_checkpoint=True), tmp_path)
    assert use_shipped(always, plain, missing)  # then load_shipped says nothing ships


def test_expert_for_another_observation_layout_is_refused_by_name(tmp_path):
    from mjxcoach import config as config_lib
    from mjxcoach.rl import networks
    from mjxcoach.rl.stage import build_env, load_shipped

    config = config_lib.get_config("quick")
    env = build_env(config)
    network = networks.make_network(config.rl, env.action_size)
    old_size = env.observation_size - 4  # an expert trained before the env grew
    params = network.init(jax.random.PRNGKey(0), np.zeros(old_size, np.float32))
    expert = networks.Expert(params, networks.stats_init(old_size))
    networks.save_expert(tmp_path, expert, config)
    with pytest.raises(networks.ExpertError, match=f"observes {old_size} values.*observes "
                       f"{env.observation_size}"):
        load_shipped(config, tmp_path)
    with pytest.raises(networks.ExpertError, match="no shipped expert"):
        load_shipped(config, tmp_path / "none")
