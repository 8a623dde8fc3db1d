"""`train.py skills` end to end on tiny sizes, and its errors for a mismatched expert."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcoach import config as config_lib
from mjxcoach import pipeline
from mjxcoach.rl import networks
from mjxcoach.skills import discover, library
from mjxcoach.skills import stage as skills_stage

TINY = ["skills.collect.n_serves=24", "skills.vqvae.num_codes=16", "skills.vqvae.num_steps=200",
        "skills.vqvae.steps_per_chunk=100", "skills.library.num_skills=4",
        "skills.library.merge_threshold=0.05"]


def test_skills_stage_writes_a_library(tmp_path):
    config = config_lib.get_config("quick", TINY)
    pipeline.run_stage("skills", config, tmp_path / "run", pipeline.StageOptions())
    run = tmp_path / "run"
    for name in ("skills.json", "repels.npz", "regions.json", "report.md", "metrics.jsonl",
                 "figures/skills_sheet.png", "figures/skills/skill_03.png"):
        assert (run / name).exists(), name
    lib = library.load_json(run / "skills.json")
    assert lib.num_skills == 4
    repels = np.load(run / "repels.npz")
    ok = repels["success"]
    # every skill is close to some successful repel of the data set it was learned from
    data = np.concatenate([repels["s0"], repels["s_h"]], 1)[ok]
    skills = np.concatenate([lib.s0, lib.s_h], 1)
    assert np.linalg.norm(skills[:, None] - data[None], axis=-1).min(1).max() < 0.5
    assert int(np.sum(lib.support)) <= int(ok.sum())
    regions = json.loads((run / "regions.json").read_text())
    assert sum(r["n"] for r in regions) == 24


def test_mismatched_expert_checkpoint_says_what_to_change(tmp_path):
    trained = config_lib.get_config("quick", ["sim.table=ahc"])
    network = networks.make_network(trained.rl, 3)
    obs = jnp.zeros((10,))
    expert = networks.Expert(network.init(jax.random.PRNGKey(0), obs), networks.stats_init(10))
    networks.save_expert(tmp_path / "expert", expert, trained)
    ours = config_lib.get_config("quick")
    with pytest.raises(discover.SkillDiscoveryError, match=r"sim\.table\.length=1\.948.*1\.6"):
        skills_stage.load_expert_policy(tmp_path / "expert", ours)
    missing = config_lib.get_config("quick", [f"skills.expert_checkpoint={tmp_path / 'none'}"])
    with pytest.raises(networks.ExpertError, match="skills.expert_checkpoint"):
        skills_stage._expert_policy(missing, pipeline.StageOptions())


def test_run_that_loaded_the_shipped_expert_falls_through_to_it(tmp_path):
    # `all` on the quick preset on a CPU: the expert stage wrote eval.json and config.json but no
    # expert/ folder (it loaded checkpoints/expert/); the skills stage must not read the run dir
    run = tmp_path / "expert"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (run / "eval.json").write_text(json.dumps({"success_rate": 1.0}))
    config = config_lib.get_config("quick")
    source, *_ = skills_stage._expert_policy(config, pipeline.StageOptions(inputs={"expert": run}))
    if (skills_stage.SHIPPED_EXPERT / "sizes.json").exists():
        assert str(skills_stage.SHIPPED_EXPERT) in source
    else:
        assert "scripted" in source
