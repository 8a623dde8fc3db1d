"""`train.py sim`: writes sim.json, the table picture, the rollout GIF and a report section."""

import json

from linkcheck import broken_report_links

from mjxcoach import pipeline
from mjxcoach.config import get_config


def test_sim_stage_writes_its_files(tmp_path):
    # 4 serves, 0.5 s: one compiled chunk; the rounds do not finish, so nothing scores yet
    config = get_config("quick", ["sim.num_envs=4", "sim.physics.max_time_s=0.5"])
    section = pipeline.run_stage("sim", config, tmp_path / "run", pipeline.StageOptions())
    run = tmp_path / "run"
    result = json.loads((run / "sim.json").read_text())
    assert result["n_serves"] == 4 and result["striker"] == "arm"
    assert {"success_rate", "hit_rate", "mean_time_to_goal_s", "physics_steps_per_s"} <= set(result)
    # serves take >= 0.6 / 0.85 = 0.7 s to reach the hitting line: no hit, no goal within 0.5 s
    assert result["success_rate"] == 0.0 and result["hit_rate"] == 0.0
    assert (run / "figures" / "table.png").stat().st_size > 1000
    assert (run / "figures" / "rollout.gif").stat().st_size > 1000
    assert "figures/table.png" in section and "report.md" not in section
    assert (run / "report.md").read_text().startswith("# sim")
    assert broken_report_links(run) == {}
