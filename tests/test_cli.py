"""train.py: errors are one line with exit code 2; run directories are never overwritten."""

import json
import pathlib
import subprocess
import sys

import pytest

from mjxcoach import config as config_lib
from mjxcoach.io.rundir import RunDirError, config_changes, fresh_run_path, open_run_dir

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _train(*args):
    return subprocess.run([sys.executable, "train.py", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["bogus"], "sim, expert, skills, study, imitation, all"),
        (["sim", "--preset", "fast"], "quick, paper, full"),
        (["sim", "--set", "sim.nope=1"], "unknown config key 'sim.nope'"),
        (["sim", "--set", "sim.table.length=-2"], "sim.table.length"),
    ],
)
def test_bad_cli_input_is_one_line_exit_2(args, needle):
    out = _train(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], out.stderr


def test_unreadable_study_data_is_one_line_exit_2(tmp_path):
    (tmp_path / "empty.csv").write_text("")
    out = _train("study", "--data", str(tmp_path / "empty.csv"), "--run-dir",
                 str(tmp_path / "run"))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{tmp_path / 'empty.csv'}: empty file" in lines[0], out.stderr


def test_help_lists_every_stage():
    out = _train("--help")
    assert out.returncode == 0
    for stage in ("sim", "expert", "skills", "study", "imitation", "all"):
        assert f"  {stage} " in out.stdout


def test_run_dir_never_silently_overwritten(tmp_path):
    config = config_lib.get_config("quick")
    run = open_run_dir(tmp_path / "r", config)
    (run.path / "keep.txt").write_text("finished work")
    with pytest.raises(RunDirError, match="--resume"):
        open_run_dir(tmp_path / "r", config)
    # resuming with the same config is fine and keeps the files
    assert (open_run_dir(tmp_path / "r", config, resume=True).path / "keep.txt").exists()
    # resuming with another config is refused
    other = config_lib.get_config("quick", ["seed=1"])
    with pytest.raises(RunDirError, match="differs from this run's config in seed;"):
        open_run_dir(tmp_path / "r", other, resume=True)
    # a run saved by an older version (without a key added since) resumes; a removed or
    # changed key does not
    saved = json.loads((run.path / "config.json").read_text())
    del saved["rl"]["shipped"]
    (run.path / "config.json").write_text(json.dumps(saved))
    open_run_dir(tmp_path / "r", config, resume=True)
    assert json.loads((run.path / "config.json").read_text())["rl"]["shipped"] == "auto"
    assert config_changes({"a": {"b": 1, "c": 2}}, {"a": {"b": 1}}) == ["a.c"]
    # ... unless the code retired the key unread: a run saved with teach.replications resumes
    saved = json.loads((run.path / "config.json").read_text())
    saved["teach"]["replications"] = 1
    (run.path / "config.json").write_text(json.dumps(saved))
    open_run_dir(tmp_path / "r", config, resume=True)
    assert "replications" not in json.loads((run.path / "config.json").read_text())["teach"]
    assert config_changes({"a": {"b": 1}}, {"a": {"b": 2, "c": 3}}) == ["a.b"]
    assert fresh_run_path(tmp_path / "r") == tmp_path / "r-1"
