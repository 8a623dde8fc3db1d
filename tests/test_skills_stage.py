"""`train.py skills` end to end on tiny sizes, and its errors for a mismatched expert."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from linkcheck import broken_report_links

from mjxcoach import artifacts, pipeline
from mjxcoach import config as config_lib
from mjxcoach.rl import networks, population
from mjxcoach.sim import analytic
from mjxcoach.skills import collect, library
from mjxcoach.skills import stage as skills_stage

TINY = ["skills.collect.n_serves=12", "skills.vqvae.num_codes=16", "skills.vqvae.num_steps=200",
        "skills.vqvae.steps_per_chunk=100", "skills.library.num_skills=4",
        "skills.library.merge_threshold=0.05"]


def test_skills_stage_writes_a_library(tmp_path):
    config = config_lib.get_config("quick", TINY)
    pipeline.run_stage("skills", config, tmp_path / "run", pipeline.StageOptions())
    run = tmp_path / "run"
    for name in ("skills.json", "repels.npz", "regions.json", "report.md", "metrics.jsonl",
                 "figures/skills_sheet.png", "figures/skills/skill_03.png"):
        assert (run / name).exists(), name
    assert broken_report_links(run) == {}
    lib = library.load_json(run / "skills.json")
    assert lib.num_skills == 4
    repels = np.load(run / "repels.npz")
    ok = repels["success"]
    # every skill's path takes its family into the goal; the repels' families are recorded
    spec = analytic.table_spec(config.sim)
    np.testing.assert_array_equal(library.path_families(spec, lib.s_h), lib.family)
    assert ((repels["family"] >= 0) == ok).all()
    # every skill is close to some successful repel of the data set it was learned from
    data = np.concatenate([repels["s0"], repels["s_h"]], 1)[ok]
    skills = np.concatenate([lib.s0, lib.s_h], 1)
    assert np.linalg.norm(skills[:, None] - data[None], axis=-1).min(1).max() < 0.5
    assert int(np.sum(lib.support)) <= int(ok.sum())
    regions = json.loads((run / "regions.json").read_text())
    players = len(np.unique(repels["expert"]))  # every expert of the shipped population
    assert sum(r["n"] for r in regions) == 12 * players == len(ok)


def test_mismatched_expert_checkpoint_says_what_to_change(tmp_path):
    trained = config_lib.get_config("quick", ["sim.table=ahc"])
    network = networks.make_network(trained.rl, 3)
    obs = jnp.zeros((10,))
    expert = networks.Expert(network.init(jax.random.PRNGKey(0), obs), networks.stats_init(10))
    networks.save_expert(tmp_path / "expert", expert, trained)
    ours = config_lib.get_config("quick")
    with pytest.raises(artifacts.ArtifactError, match=r"sim\.table\.length=1\.948.*1\.6"):
        population.load_experts(tmp_path / "expert", ours)
    missing = config_lib.get_config("quick", [f"skills.expert_checkpoint={tmp_path / 'none'}"])
    with pytest.raises(artifacts.ArtifactError, match="skills.expert_checkpoint"):
        collect.find_experts(missing)


def test_run_that_loaded_the_shipped_expert_falls_through_to_it(tmp_path):
    # `all` on the quick preset on a CPU: the expert stage wrote eval.json and config.json but no
    # experts/ folder (it loaded mjxcoach/checkpoints/experts/); the skills stage must not read
    # the run dir
    run = tmp_path / "expert"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (run / "eval.json").write_text(json.dumps({"success_rate": 1.0}))
    config = config_lib.get_config("quick")
    origin, members = collect.find_experts(config, run)
    shipped = artifacts.shipped(artifacts.EXPERTS_DIR)
    if (shipped / "population.json").exists():
        assert origin.kind == "shipped" and origin.path == shipped and members
        assert origin.families == tuple(m.family for m in members)
    else:
        assert members is None and origin.kind == "none"


def test_weak_run_experts_are_passed_over_and_said(tmp_path, caplog):
    run = tmp_path / "expert"
    run.mkdir()
    (run / "eval.json").write_text(json.dumps({"success_rate": 0.25}))
    config = config_lib.get_config("quick")
    caplog.set_level("WARNING", logger="mjxcoach")
    origin, _ = collect.find_experts(config, run)
    least = config.skills.min_expert_success
    assert origin.passed_over == (str(run), "skills.min_expert_success", least, 0.25)
    assert origin.kind in ("shipped", "none") and origin.path != run
    (message,) = [r.getMessage() for r in caplog.records]
    assert message.startswith("[skills] this run's experts repel 25% of held-out serves")


@pytest.mark.skipif(not (skills_stage.SHIPPED / "skills.json").exists(),
                    reason="no shipped skill library yet")
def test_from_checkpoint_copies_the_shipped_library_and_trains_nothing(tmp_path):
    from mjxcoach.io.rundir import read_jsonl

    config = config_lib.get_config("quick", TINY)  # TINY's 4 skills: the copy must keep 15
    run = tmp_path / "skills"
    pipeline.run_stage("skills", config, run, pipeline.StageOptions(from_checkpoint=True))
    shipped = skills_stage.SHIPPED
    assert json.loads((run / "skills.json").read_text()) == json.loads(
        (shipped / "skills.json").read_text())
    assert json.loads((run / "regions.json").read_text()) == json.loads(
        (shipped / "regions.json").read_text())
    assert (run / "figures/skills_sheet.png").read_bytes() == \
        (shipped / "skills_sheet.png").read_bytes()
    # nothing was rolled out or trained: no repels, no VQ-VAE checkpoint or metrics lines
    assert not (run / "repels.npz").exists()
    records = read_jsonl(run / "metrics.jsonl")
    assert [r.get("source") for r in records] == ["shipped"], records
    assert "mjxcoach/checkpoints/skills/" in (run / "report.md").read_text()
    # the study stage of an `all` run reads this run's copy, not the shipped file directly
    lib, origin = library.find_library(config, run)
    assert origin.kind == "run" and origin.path == run / "skills.json" and lib.num_skills == 15


def test_from_checkpoint_without_a_matching_shipped_library_is_refused_by_name(tmp_path):
    from mjxcoach.io.rundir import open_run_dir

    config = config_lib.get_config("quick")
    run = open_run_dir(tmp_path / "run", config)
    with pytest.raises(artifacts.ArtifactError, match=r"no shipped skill library at .*none"
                       r".*missing skills\.json, regions\.json, skills_sheet\.png"):
        skills_stage.load_shipped(config, run, tmp_path / "none")
    if (skills_stage.SHIPPED / "config.json").exists():  # discovered on the paper's table
        ahc = config_lib.get_config("quick", ["sim.table=ahc"])
        with pytest.raises(artifacts.ArtifactError,
                           match=r"sim\.table\.length=1\.6 but this run has sim\.table\.length"
                           r"=1\.948"):
            skills_stage.load_shipped(ahc, run)
    assert not (run.path / "skills.json").exists()  # nothing copied when refused
