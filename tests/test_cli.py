"""train.py: errors are one line with exit code 2; run directories are never overwritten."""

import json
import os
import pathlib
import stat
import subprocess
import sys

import jax
import numpy as np
import pandas as pd
import pytest

from mjxcoach import config as config_lib
from mjxcoach import pipeline
from mjxcoach.io.rundir import RunDirError, config_changes, fresh_run_path, open_run_dir, read_jsonl

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _train(*args):
    """``python train.py ARGS`` as a user runs it (a new process: its exit code and stderr)."""
    return subprocess.run([sys.executable, "train.py", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


class _Out:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


@pytest.fixture
def cli_main(capsys):
    """``train.py ARGS`` in this process (the same ``cli.main``, without a new interpreter's
    imports): its exit code, stdout and stderr."""
    from mjxcoach import cli

    def run(*args):
        capsys.readouterr()
        try:
            code = cli.main(list(args))
        except SystemExit as e:
            code = e.code
        out = capsys.readouterr()
        return _Out(code, out.out, out.err)

    return run


@pytest.mark.parametrize(
    "args, needle",
    [
        (["bogus"], "sim, expert, skills, study, imitation, all"),
        (["sim", "--preset", "fast"], "quick, paper, full"),
        (["sim", "--preset", ""], "preset='' is invalid: must be one of quick, paper, full"),
        (["coach", "--preset", ""], "preset='' is invalid: must be one of quick, paper, full"),
        (["sim", "--set", "sim.nope=1"], "unknown config key 'sim.nope'"),
        (["sim", "--set", "sim.table.length=-2"], "sim.table.length"),
        (["sim", "--config", "c.json", "--preset", "paper"], "--config c.json carries its own "
         "preset; drop --preset paper"),
        (["sim", "--config", "no/such/config.json"], "--config no/such/config.json: cannot be "
         "read"),
        (["skills", "--data", "rounds.csv"],
         "--data (a study rounds CSV or imitation coded-sessions CSV) is read only by the study "
         "and imitation stages, not by skills"),
        (["sim", "--from-checkpoint"], "--from-checkpoint (start from the shipped "
         "mjxcoach/checkpoints/) is read only by the expert and skills stages (and all), not by "
         "sim"),
        (["imitation", "--questionnaires", "answers.csv"],
         "--questionnaires (a study questionnaires CSV) is read only by the study stage, not by "
         "imitation"),
    ],
)
def test_bad_cli_input_is_one_line_exit_2(args, needle, cli_main):
    out = _train(*args) if args == ["bogus"] else cli_main(*args)  # one as a user runs it
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], out.stderr


def test_bad_paths_are_one_line_exit_2_and_leave_no_folder(tmp_path, capsys):
    from mjxcoach import cli

    (tmp_path / "file").write_text("x")
    cases = [(["imitation", "--data", str(tmp_path)], f"--data {tmp_path} is a directory"),
             (["study", "--data", str(tmp_path / "none.csv")], "cannot be read (no such file)"),
             (["sim", "--run-dir", str(tmp_path / "file")], f"{tmp_path / 'file'} is a file"),
             (["sim", "--run-dir", str(tmp_path / "file" / "run")], "is a file, not a directory"),
             (["sim", "--devices", "0", "--run-dir", str(tmp_path / "r0")], "--devices 0: must "
              "be >= 1")]
    for args, needle in cases:  # in this process: the checks run before any work
        with pytest.raises(SystemExit) as exit_:
            cli.main(args)
        lines = capsys.readouterr().err.strip().splitlines()
        assert exit_.value.code == 2 and len(lines) == 1 and needle in lines[0], (args, lines)
    assert not (tmp_path / "r0").exists()


def test_the_library_log_lines_show_on_the_command_line(tmp_path, cli_main, monkeypatch):
    """What a stage logs (INFO and up, through ``logging``) shows as the command line's lines:
    information on stdout, warnings on stderr, the message alone."""
    import logging

    def stage(name, config, path, options):
        logging.getLogger("mjxcoach.pipeline").info("[%s] a line of the stage", name)
        logging.getLogger("mjxcoach.teach.stage").warning("--data x: a warning")
        logging.getLogger("mjxcoach.rl").debug("not shown")

    monkeypatch.setattr(pipeline, "run_stage", stage)
    out = cli_main("sim", "--run-dir", str(tmp_path / "run"))
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0] == "[sim] a line of the stage"
    assert out.stderr.splitlines() == ["--data x: a warning"]
    assert "not shown" not in out.stdout + out.stderr


def test_the_interrupt_message_resumes_the_run_as_it_ran():
    from mjxcoach import cli

    argv = ["expert", "--preset", "paper", "--set", "seed=3", "--run-dir=runs/x", "--resume"]
    assert cli._resume_command(argv, "runs/x") == ("python train.py expert --preset paper --set "
                                                   "seed=3 --resume --run-dir runs/x")
    assert cli._resume_command(["--run-dir", "a b", "sim"], "a b") == (
        "python train.py sim --resume --run-dir 'a b'")


def test_unreadable_study_data_is_one_line_exit_2(tmp_path, cli_main):
    (tmp_path / "empty.csv").write_text("")
    out = cli_main("study", "--data", str(tmp_path / "empty.csv"), "--run-dir",
                 str(tmp_path / "run"))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{tmp_path / 'empty.csv'}: empty file" in lines[0], out.stderr
    # the run directory it created holds no result, so it is gone and the retry can use it
    assert not (tmp_path / "run").exists()


def test_imitation_strict_data_makes_a_conflict_an_error(tmp_path, cli_main):
    from mjxcoach.imitation import data

    rows = [{"child_id": c, "session_id": 1, "t": t, **{ch: 0 for ch in data.CHANNELS}}
            for c in ("a", "b") for t in range(3)]
    rows[1].update(teacher_ask=1, teacher_hint=1)  # child a, second 1: two teacher actions
    path = tmp_path / "coded.csv"
    pd.DataFrame(rows, columns=list(data.COLUMNS)).to_csv(path, index=False)
    out = cli_main("imitation", "--data", str(path), "--set", "imitation.data.strict=true",
                 "--run-dir", str(tmp_path / "run"))
    assert out.returncode == 2, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("train.py: error: --data:") and "line 3" in last, last
    assert "teacher_ask, teacher_hint" in last, last


def test_resume_refuses_other_data_files(tmp_path):
    """A run made from one data file resumes only with the same file (same bytes): --resume
    with another --data (or none) would mix two analyses in one folder."""
    config = config_lib.get_config("quick")
    first, second = tmp_path / "a.csv", tmp_path / "b.csv"
    first.write_text("x\n1\n")
    second.write_text("x\n2\n")
    opts = pipeline.StageOptions(data=str(first))
    run, fresh = pipeline._open(tmp_path / "r", config, opts, "study")
    assert fresh and json.loads((run.path / "inputs.json").read_text())["data"]["path"] == str(
        first.resolve())
    (run.path / "rounds.csv").write_text("finished work")
    resume = dict(resume=True)
    same = pipeline.StageOptions(data=str(first), **resume)
    pipeline._open(tmp_path / "r", config, same, "study")
    for other in (pipeline.StageOptions(data=str(second), **resume),
                  pipeline.StageOptions(**resume)):
        with pytest.raises(RunDirError, match=f"it was run with --data {first.resolve()}"):
            pipeline._open(tmp_path / "r", config, other, "study")
    first.write_text("x\n3\n")  # the same path with other contents
    with pytest.raises(RunDirError, match="changed file"):
        pipeline._open(tmp_path / "r", config, pipeline.StageOptions(data=str(first), **resume),
                       "study")
    assert (run.path / "rounds.csv").read_text() == "finished work"
    # a run made without data files refuses a resume that brings one
    plain, _ = pipeline._open(tmp_path / "p", config, pipeline.StageOptions(), "study")
    (plain.path / "rounds.csv").write_text("finished work")
    with pytest.raises(RunDirError, match="it was run with no data files"):
        pipeline._open(tmp_path / "p", config, pipeline.StageOptions(data=str(second), **resume),
                       "study")


def test_help_lists_every_stage():
    out = _train("--help")
    assert out.returncode == 0
    for stage in ("sim", "expert", "skills", "study", "imitation", "all"):
        assert f"  {stage} " in out.stdout


@pytest.mark.parametrize("args", [["--help"], ["study", "--help"], ["coach", "--help"]])
def test_help_imports_no_jax_and_warns_nothing(args):
    """--help is answered before JAX, MJX, brax or matplotlib is imported (their import takes
    seconds and MJX's prints warnings): a new interpreter's modules after ``cli.main``."""
    heavy = ("jax", "jaxlib", "brax", "mujoco", "matplotlib", "flax", "optax", "orbax")
    code = ("import sys\nfrom mjxcoach import cli\ntry:\n    cli.main(sys.argv[1:])\n"
            "except SystemExit as e:\n    assert not e.code, e.code\n"
            f"print(sorted({{m.split('.')[0] for m in sys.modules}} & {set(heavy)!r}))")
    out = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, env={**os.environ, "PYTHONWARNINGS": "default"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-300:]
    assert "usage:" in out.stdout and out.stderr == "", out.stderr


def test_a_library_line_shows_once_and_other_warnings_still_show():
    """The command line's console logging in a new interpreter: a library's own logging.info()
    on the root logger (which, with no root handler, installs logging's default one) leaves
    each mjxcoach line printed once, as the message alone; another library's warning still
    reaches stderr, and its info lines stay quiet, as without the console."""
    code = ("import logging\nfrom mjxcoach import cli\ncli._console_logging()\n"
            "logging.info('a library at the root')\n"
            "logging.getLogger('mjxcoach.stage').info('[stage] once')\n"
            "logging.getLogger('jax').info('jax info')\n"
            "logging.getLogger('jax').warning('jax warning')\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "[stage] once\n" and out.stderr == "jax warning\n", (out.stdout,
                                                                              out.stderr)


def test_stage_help_lists_its_options_and_config_keys(cli_main):
    out = cli_main("study", "--preset", "paper", "--help")
    assert out.returncode == 0, out.stderr
    config = config_lib.get_config("paper")
    keys = config_lib.all_keys(config.teach, "teach.") + config_lib.all_keys(config.sim, "sim.")
    for key in keys:
        *path, leaf = key.split(".")
        node = config
        for part in path:
            node = node[part]
        # the paper preset's value, and what the key means (from the config's field docs)
        line = next(x for x in out.stdout.splitlines() if x.startswith(f"  {key} = "))
        value, doc = line[len(f"  {key} = "):].split("  # ", 1)
        assert value == repr(node[leaf]) and len(doc.split()) >= 1, line
    assert "rl.ppo" not in out.stdout and "imitation." not in out.stdout  # sections it reads
    assert "--data FILE" in out.stdout and "--questionnaires FILE" in out.stdout
    assert "--from-checkpoint" not in out.stdout
    expert = cli_main("expert", "--help").stdout
    assert "--from-checkpoint" in expert and "--data" not in expert
    assert f"rl.ppo.num_envs = {config_lib.get_config('quick').rl.ppo.num_envs!r}" in expert


def test_run_dir_json_is_strict_with_nan_as_null(tmp_path):
    run = open_run_dir(tmp_path / "r", config_lib.get_config("quick"))
    data = {"a": np.float32(np.nan), "b": [1.5, float("inf")], "c": np.array([0.25, np.nan]),
            "d": {"e": (np.int64(3), "x")}}
    text = run.write_json("x.json", data).read_text()

    def refuse(token):
        raise ValueError(token)

    assert json.loads(text, parse_constant=refuse) == {
        "a": None, "b": [1.5, None], "c": [0.25, None], "d": {"e": [3, "x"]}}
    run.log(step=1, loss=float("nan"), grad=np.float32(np.inf), values=np.array([1.0, np.nan]))
    line = run.metrics_path.read_text().splitlines()[-1]
    assert json.loads(line, parse_constant=refuse) == {
        "step": 1, "loss": None, "grad": None, "values": [1.0, None]}


def test_outputs_are_readable_by_others_as_the_umask_says(tmp_path):
    old = os.umask(0o022)
    try:
        run = open_run_dir(tmp_path / "r", config_lib.get_config("quick"))
        run.write_json("x.json", {"a": 1})
        run.log(step=1)
        for name in ("config.json", "x.json", "metrics.jsonl"):
            assert stat.S_IMODE((run.path / name).stat().st_mode) == 0o644, name
    finally:
        os.umask(old)


def test_tensorboard_scalars_beside_the_metrics(tmp_path):
    import struct

    from tensorboardX.proto import event_pb2

    config = config_lib.get_config("quick", ["io.tensorboard=true"])
    run = open_run_dir(tmp_path / "r", config)
    run.log(env_steps=100, loss=0.5, ok=True, name="x", seed=2)
    run.log(env_steps=200, loss=float("nan"), episode_return=1.25)
    (events,) = (run.path / "tensorboard").glob("events.out.tfevents.*")

    def open_files():
        return {os.path.realpath(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")}

    assert str(events.resolve()) in open_files()
    run.close()  # closed at the end of the run: every event on disk, the file closed
    assert str(events.resolve()) not in open_files()
    data, scalars = events.read_bytes(), []
    while data:  # TFRecord: length (8 bytes), its crc (4), the event, its crc (4)
        (n,) = struct.unpack("<Q", data[:8])
        event = event_pb2.Event.FromString(data[12:12 + n])
        scalars += [(v.tag, event.step, round(v.simple_value, 4)) for v in event.summary.value]
        data = data[12 + n + 4:]
    # numeric fields only (not booleans, strings, the step or the member), NaN left out
    assert scalars == [("loss/member_2", 100, 0.5), ("episode_return", 200, 1.25)]
    assert len(read_jsonl(run.metrics_path)) == 2
    # the pipeline closes each stage's writer when the stage ends
    stage_run = []

    def stage(config_, run_, options):
        run_.log(step=1, loss=0.25)
        stage_run.append(run_)
        return "section"

    class Stage:
        run = staticmethod(stage)

    old_module = pipeline._module
    pipeline._module = lambda name: Stage
    try:
        pipeline.run_stage("sim", config, tmp_path / "s", pipeline.StageOptions())
    finally:
        pipeline._module = old_module
    (events,) = (tmp_path / "s" / "tensorboard").glob("events.out.tfevents.*")
    assert events.stat().st_size > 0 and str(events.resolve()) not in open_files()
    # off by default, and it never stops a run from resuming
    assert not open_run_dir(tmp_path / "q", config_lib.get_config("quick")).tensorboard
    open_run_dir(tmp_path / "r", config_lib.get_config("quick"), resume=True)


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
    # a key added since, whose preset value is not its default (the old behaviour), is a
    # change: a paper run saved before rl.ppo.reset_every resumes only with its default
    paper = config_lib.get_config("paper")
    old_run = open_run_dir(tmp_path / "paper", paper)
    saved = json.loads((old_run.path / "config.json").read_text())
    del saved["rl"]["ppo"]["reset_every"]
    (old_run.path / "config.json").write_text(json.dumps(saved))
    with pytest.raises(RunDirError, match=r"in rl\.ppo\.reset_every \(added since the run "
                       r"began; to resume as it ran: --set rl\.ppo\.reset_every=1\)"):
        open_run_dir(tmp_path / "paper", paper, resume=True)
    open_run_dir(tmp_path / "paper", config_lib.get_config("paper", ["rl.ppo.reset_every=1"]),
                 resume=True)
    assert config_changes({}, {"a": 2}, defaults={"a": 1}) == ["a"]
    assert config_changes({}, {"a": 1}, defaults={"a": 1}) == []
    assert fresh_run_path(tmp_path / "r") == tmp_path / "r-1"


def test_data_for_all_is_refused_before_any_stage_runs(tmp_path, cli_main):
    # study reads --data as rounds, imitation as coded sessions: one of them would fail, and
    # only after sim, expert and skills had run
    out = cli_main("all", "--data", "rounds.csv", "--run-dir", str(tmp_path / "run"))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "not by all" in lines[0], out.stderr
    assert "train.py study --data FILE" in lines[0] and "train.py imitation --data FILE" in lines[0]
    assert not (tmp_path / "run").exists()
    # the library refuses the same (notebooks call pipeline directly), and accepts the stages
    # that read each option
    with pytest.raises(config_lib.InputError, match="--questionnaires"):
        pipeline.run_all(config_lib.get_config("quick"), tmp_path / "lib",
                         pipeline.StageOptions(questionnaires="answers.csv"))
    assert not (tmp_path / "lib").exists()
    for stage in ("study", "imitation"):
        pipeline.check_options(stage, pipeline.StageOptions(data="x.csv"))
    pipeline.check_options("study", pipeline.StageOptions(questionnaires="q.csv"))


def test_all_logs_one_top_level_metrics_line_per_stage(tmp_path, monkeypatch):
    import types

    from mjxcoach.io.rundir import read_jsonl

    seen = {}

    def ok_run(config, run, options):
        seen[run.path.name] = dict(options.inputs)
        run.log(step=1)
        if run.path.name == "one":  # a program of its own: traced, lowered and compiled here
            jax.jit(lambda x: x * 3 + 1)(np.float32(2))  # "<lambda>"
        return "fine"

    def bad_run(config, run, options):
        raise config_lib.InputError("bad file")

    for name, fn in (("fake_ok", ok_run), ("fake_bad", bad_run)):
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(run=fn))
    monkeypatch.setattr(pipeline, "STAGES", {"one": ("fake_ok", ""), "two": ("fake_ok", ""),
                                             "three": ("fake_bad", "")})
    monkeypatch.setattr(pipeline, "ALL_ORDER", ("one", "two", "three"))
    config = config_lib.get_config("quick")
    top = tmp_path / "run"
    with pytest.raises(config_lib.InputError, match="bad file"):
        pipeline.run_all(config, top, pipeline.StageOptions())
    records = read_jsonl(top / "metrics.jsonl")
    assert [(r["stage"], r["status"]) for r in records] == [
        ("one", "done"), ("two", "done"), ("three", "failed")]
    assert [r["run_dir"] for r in records] == [str(top / "one"), str(top / "two"),
                                               str(top / "three")]
    assert all(isinstance(r["elapsed_s"], float) and r["elapsed_s"] >= 0 for r in records)
    # the compile seconds are the stage's own: one compiled a program, two none
    assert 0 < records[0]["compile_s"] <= records[0]["elapsed_s"] + 1e-3
    assert records[1]["compile_s"] == 0 and records[1]["compile_top"] == []
    assert [name for name, _ in records[0]["compile_top"]] == ["<lambda>"]
    assert records[2]["error"] == "InputError: bad file"
    # each stage keeps its own metrics; the second got the first's folder as its input
    assert read_jsonl(top / "one" / "metrics.jsonl") == [{"step": 1}]
    assert seen == {"one": {}, "two": {"one": top / "one"}}
    # --resume keeps the finished stages (not run again, their sections in the report) and
    # runs the one that failed
    seen.clear()
    monkeypatch.setitem(pipeline.STAGES, "three", ("fake_ok", ""))
    pipeline.run_all(config, top, pipeline.StageOptions(resume=True))
    assert list(seen) == ["three"] and seen["three"] == {"one": top / "one", "two": top / "two"}
    assert [(r["stage"], r["status"]) for r in read_jsonl(top / "metrics.jsonl")[3:]] == [
        ("one", "kept"), ("two", "kept"), ("three", "done")]
    assert (top / "report.md").read_text().count("fine") == 3


def test_all_runs_a_stage_that_reads_no_other_beside_the_chain(tmp_path, monkeypatch):
    """A BESIDE stage runs in its thread while the chain runs (it sees an event the chain's
    last stage sets, which it would wait for in vain if it ran in order), counts its own
    compiling, gets no input and is no one's; a failure beside the chain lets the chain finish,
    then is raised, and --resume runs only it. --in-sequence runs it in order (the default on
    the CPU)."""
    import threading
    import types

    from mjxcoach.io.rundir import read_jsonl

    seen, reached = {}, threading.Event()

    def side(config, run, options):
        seen["side"] = dict(options.inputs)
        seen["side_saw_the_chain"] = reached.wait(timeout=0.5 if options.in_sequence else 60)

        def side_program(x):
            return x * 5 - 2

        jax.jit(side_program)(np.float32(1))
        if seen.get("fail"):
            raise RuntimeError("side broke")
        return "side done"

    def chain(config, run, options):
        seen[run.path.name] = dict(options.inputs)
        if run.path.name == "two":  # compiled while the side stage runs, then let it go on

            def chain_program(x):
                return x * 7 + 3

            jax.jit(chain_program)(np.float32(1))
            reached.set()
        return f"{run.path.name} done"

    for name, fn in (("fake_side", side), ("fake_chain", chain)):
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(run=fn))
    monkeypatch.setattr(pipeline, "STAGES", {"one": ("fake_chain", ""), "side": ("fake_side", ""),
                                             "two": ("fake_chain", "")})
    monkeypatch.setattr(pipeline, "ALL_ORDER", ("one", "side", "two"))
    monkeypatch.setattr(pipeline, "BESIDE", ("side",))
    config = config_lib.get_config("quick")
    top = tmp_path / "run"
    beside = pipeline.StageOptions(in_sequence=False)  # the default off the CPU
    assert pipeline.in_sequence(pipeline.StageOptions()) == (jax.default_backend() == "cpu")
    warp = config_lib.get_config("quick", ["sim.physics.impl=warp"])
    assert pipeline.in_sequence(pipeline.StageOptions(), warp)  # Warp's graphs: in order
    assert not pipeline.in_sequence(beside, warp)  # unless asked
    pipeline.run_all(config, top, beside)
    assert seen["side_saw_the_chain"]
    assert seen["side"] == {} and seen["two"] == {"one": top / "one"}
    records = {r["stage"]: r for r in read_jsonl(top / "metrics.jsonl")}
    assert {k: r["status"] for k, r in records.items()} == dict.fromkeys(("one", "side", "two"),
                                                                         "done")
    # each counts its own program, though the chain's compiled while the side stage ran
    assert [n for n, _ in records["side"]["compile_top"]] == ["side_program"]
    assert [n for n, _ in records["two"]["compile_top"]] == ["chain_program"]
    assert records["one"]["compile_top"] == []
    assert records["side"]["beside"] and not any("beside" in records[k] for k in ("one", "two"))
    report = (top / "report.md").read_text()
    assert report.index("one done") < report.index("side done") < report.index("two done")

    # a failure beside the chain: the chain finishes, then the error comes; --resume runs it
    seen.clear()
    reached.clear()
    seen["fail"] = True
    top2 = tmp_path / "run2"
    with pytest.raises(RuntimeError, match="side broke"):
        pipeline.run_all(config, top2, beside)
    statuses = {r["stage"]: r["status"] for r in read_jsonl(top2 / "metrics.jsonl")}
    assert statuses == {"one": "done", "side": "failed", "two": "done"}
    assert not (top2 / "report.md").exists()
    seen.clear()
    reached.set()  # the chain's stages are kept, not run
    pipeline.run_all(config, top2, pipeline.StageOptions(resume=True, in_sequence=False))
    assert list(seen) == ["side", "side_saw_the_chain"]
    assert (top2 / "report.md").read_text().count("done") == 3

    # in sequence: in order, given the folders before it like any other
    seen.clear()
    reached.clear()
    top3 = tmp_path / "run3"
    pipeline.run_all(config, top3, pipeline.StageOptions(in_sequence=True))
    assert not seen["side_saw_the_chain"] and seen["side"] == {"one": top3 / "one"}
    assert [r["stage"] for r in read_jsonl(top3 / "metrics.jsonl")] == ["one", "side", "two"]
    for flag, value in (("--in-sequence", True), ("--beside", False)):
        with pytest.raises(config_lib.InputError, match=flag):
            pipeline.check_options("imitation", pipeline.StageOptions(in_sequence=value))


def test_every_link_of_the_combined_report_resolves(tmp_path, monkeypatch):
    import types

    from linkcheck import LINK, broken_report_links

    def stage_run(config, run, options):  # a stage writing a figure, a table and a folder
        (run.figures / "a.png").write_bytes(b"png")
        (run.path / "table.csv").write_text("x\n1\n")
        run.sub("experts")
        return ("## Result\n\n![a](figures/a.png) [table.csv](table.csv) [experts/](experts/) "
                "[paper](https://example.org/p.pdf) [up](#result) [abs](/etc/hostname)")

    monkeypatch.setitem(sys.modules, "fake_stage", types.SimpleNamespace(run=stage_run))
    monkeypatch.setattr(pipeline, "STAGES", {"one": ("fake_stage", ""), "two": ("fake_stage", "")})
    monkeypatch.setattr(pipeline, "ALL_ORDER", ("one", "two"))
    top = tmp_path / "run"
    pipeline.run_all(config_lib.get_config("quick"), top, pipeline.StageOptions())
    assert broken_report_links(top) == {}  # the top report and both stage reports
    links = LINK.findall((top / "report.md").read_text())
    assert {"one/figures/a.png", "two/table.csv", "two/experts/", "https://example.org/p.pdf",
            "#result", "/etc/hostname", "config.json", "one/"} <= set(links)
    # the check itself finds a broken link
    (top / "one" / "table.csv").unlink()
    assert broken_report_links(top) == {str(top / "report.md"): ["one/table.csv"],
                                        str(top / "one" / "report.md"): ["table.csv"]}
