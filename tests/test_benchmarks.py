"""The benchmark suite's runner and report: BENCHMARKS.md is the report of the committed rows,
every kept row reads as a report line, and a run appends one complete record."""

import importlib.util
import json
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _module(name, as_name):
    """``benchmarks/<name>.py`` as module ``as_name`` (the runner and the report import
    ``suite`` by that name, so it is loaded as ``suite``: one module for all three)."""
    if as_name in sys.modules:
        return sys.modules[as_name]
    spec = importlib.util.spec_from_file_location(as_name, ROOT / "benchmarks" / f"{name}.py")
    module = sys.modules[as_name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


suite = _module("suite", "suite")
run, report = _module("run", "benchmarks_run"), _module("report", "benchmarks_report")


def test_benchmarks_md_and_the_readme_table_are_the_report_of_the_committed_rows():
    records = report.read()
    assert (ROOT / "BENCHMARKS.md").read_text() == report.render(records), (
        "BENCHMARKS.md differs from `python benchmarks/report.py` output")
    readme = (ROOT / "README.md").read_text()
    assert readme == report.with_short_table(readme, records), (
        "README.md's benchmark table differs from `python benchmarks/report.py` output")


def test_every_kept_record_reads_as_a_line_and_is_complete():
    records = report.read()
    assert records
    for r in records:
        assert r["benchmark"] in suite.BY_NAME and r["suite"] in suite.CLASSES
        for key in ("device", "commit", "dirty", "date", "command", "status", "rows"):
            assert key in r, (r["benchmark"], key)
        if r["status"] == "ok":
            line = suite.BY_NAME[r["benchmark"]].line(r["rows"], r["suite"])
            assert line.ours and line.met in (True, False, None)


def test_a_line_judges_its_target_from_the_rows():
    rows = [{"batch": 4096, "physics_steps_per_s": 49e6, "env_steps_per_s": 4.9e6,
             "compile_s": 5.0, "cpu_threads": 16, "cpu_mujoco_physics_steps_per_s": 1e6,
             "ratio_vs_cpu_mujoco": 49.0}]
    assert suite.sim_line(rows, "gpu").met is False  # 49 M < 50 M
    rows[0].update(physics_steps_per_s=51e6, ratio_vs_cpu_mujoco=14.9)
    assert suite.sim_line(rows, "gpu").met is False  # 14.9x < 15x
    rows[0].update(ratio_vs_cpu_mujoco=15.5)
    assert suite.sim_line(rows, "gpu").met is True
    assert suite.sim_line(rows, "cpu").met is None  # a time is not judged on a CPU
    assert "51" not in suite.sim_line(rows, "cpu").ours  # nor shown
    # two implementations: the best one judged and named, each beside its own roofline
    warp = dict(rows[0], impl="warp", physics_steps_per_s=60e6, roofline_fraction=0.25)
    line = suite.sim_line([dict(rows[0], impl="jax", roofline_fraction=0.1), warp], "gpu")
    assert line.met is True and "(warp) at batch 4,096" in line.ours
    assert "jax 51 M/s, 10% of its roofline; warp 60 M/s, 25% of its roofline" in line.ours


def test_the_sweep_line_judges_30_s_and_counts_em_steps_per_vmapped_loop():
    import numpy as np

    row = {"side": "jax sweep x1000", "seconds": 31.0, "compile_s": 20.0, "cohorts_per_s": 32.3,
           "em_iters_mean": 41.5, "em_iters_max": 60, "em_cap": 60, "em_loop_steps_mean": 58.0}
    assert suite.imitation_sweep_line([row], "gpu").met is False  # 31 s > 30 s
    line = suite.imitation_sweep_line([dict(row, seconds=29.0)], "gpu")
    assert line.met is True and "max 60 of 60, 58.0 per vmapped loop" in line.ours
    assert suite.imitation_sweep_line([row], "cpu").met is None
    old = {k: v for k, v in row.items() if not k.startswith("em_")}  # a row from before
    assert "EM" not in suite.imitation_sweep_line([old], "gpu").ours
    speed = _module("imitation_speed", "benchmarks_imitation_speed")
    # 3 cohorts x 3 folds x 2 restarts; cohort batches of 2, fold batches of 2: loops over
    # cohorts {0, 1} x folds {0, 1}, {0, 1} x {2}, {2} x {0, 1}, {2} x {2}, each its slowest
    steps = np.array([[[5, 9], [3, 3], [7, 1]],
                      [[2, 2], [4, 8], [6, 6]],
                      [[1, 1], [1, 2], [10, 3]]])
    assert speed.loop_steps(steps, 2, 2) == (9 + 7 + 2 + 10) / 4
    assert speed.loop_steps(steps, 0, 0) == 10


def test_kernel_summary_is_what_the_device_streams_ran(tmp_path):
    from jax.profiler import ProfileData

    sim = _module("sim_throughput", "benchmarks_sim_throughput")
    us = 1_000_000  # picoseconds
    # stream 1: kernel a over [0, 2] us and again over [5, 6]; stream 2: b over [1, 2.5]; the
    # device's derived line and the host's plane are not kernels
    text = f"""
    planes {{ id: 1 name: "/device:GPU:0"
      lines {{ id: 1 name: "Stream #1(Compute)" timestamp_ns: 1000
        events {{ metadata_id: 1 offset_ps: 0 duration_ps: {2 * us} }}
        events {{ metadata_id: 1 offset_ps: {5 * us} duration_ps: {us} }} }}
      lines {{ id: 2 name: "Stream #2(Compute)" timestamp_ns: 1000
        events {{ metadata_id: 2 offset_ps: {us} duration_ps: {3 * us // 2} }} }}
      lines {{ id: 3 name: "XLA Ops" timestamp_ns: 1000
        events {{ metadata_id: 1 offset_ps: 0 duration_ps: {9 * us} }} }}
      event_metadata {{ key: 1 value {{ id: 1 name: "a" }} }}
      event_metadata {{ key: 2 value {{ id: 2 name: "b" }} }} }}
    planes {{ id: 2 name: "/host:CPU"
      lines {{ id: 1 name: "python3" timestamp_ns: 0
        events {{ metadata_id: 1 offset_ps: 0 duration_ps: {50 * us} }} }}
      event_metadata {{ key: 1 value {{ id: 1 name: "host" }} }} }}
    """
    assert sim.kernel_summary(tmp_path, 2) is None  # no trace
    (tmp_path / "run.xplane.pb").write_bytes(ProfileData.text_proto_to_serialized_xspace(text))
    k = sim.kernel_summary(tmp_path, physics_steps=2)
    assert k["kernels_per_physics_step"] == 1.5  # 3 kernels in 2 steps
    assert k["device_busy_fraction"] == pytest.approx(3.5 / 6)  # [0, 2.5] and [5, 6] of [0, 6]
    assert k["kernel_us_per_physics_step"] == pytest.approx(4.5 / 2)
    assert [t["name"] for t in k["top"]] == ["a", "b"]
    a, b = k["top"]
    assert a["share"] == pytest.approx(3 / 4.5) and b["share"] == pytest.approx(1.5 / 4.5)
    assert a["calls_per_physics_step"] == 1 and a["us_per_call"] == pytest.approx(1.5)


def test_the_kernel_profile_is_per_world_step_and_shown_under_profiles():
    def row(impl, batch, kernel_us, rate):
        return {"impl": impl, "batch": batch, "physics_steps_per_s": rate,
                "env_steps_per_s": rate / 10, "compile_s": 1.0, "cpu_threads": 16,
                "cpu_mujoco_physics_steps_per_s": 4e6, "ratio_vs_cpu_mujoco": rate / 4e6,
                "roofline_fraction": 0.2, "bytes_per_physics_step": 24e3,
                "kernels": {"kernels_per_physics_step": 30.0, "device_busy_fraction": 0.9,
                            "kernel_us_per_physics_step": kernel_us,
                            "top": [{"name": "fusion_1", "share": 0.5}]}}
    # 4,096 worlds in 100 us a step: 24.4 ns a world-step; 65,536 in 3,276.8 us: 50 ns
    rows = [row("jax", 65536, 3276.8, 30e6), row("jax", 4096, 100.0, 20e6),
            dict(row("warp", 4096, 50.0, 40e6), kernels=None)]
    table = suite.sim_profile(rows, "gpu")
    assert len(table) == 4  # header, rule, the two profiled rows in batch order
    assert "| jax | 4,096 | 20 M | 20% | 24kB | 30 | 90% | 24.4 | `fusion_1` 50% |" == table[2]
    assert table[3].startswith("| jax | 65,536 | 30 M |") and "| 50 |" in table[3]
    assert suite.sim_profile(rows, "cpu") == [] and suite.sim_profile(rows[2:], "gpu") == []
    record = {"benchmark": "sim_throughput", "suite": "gpu", "device": "card", "commit": "c",
              "dirty": False, "date": "2026-01-01", "command": "x", "status": "ok",
              "rows": rows}
    text = report.render([record])  # 40 M < 50 M: not met, so the bound names the profile
    limits = suite.BY_NAME["sim_throughput"].limits
    assert f"(card): {limits} (its kernel profile is under Profiles)." in text
    profiles = text.split("## Profiles", 1)[1]
    assert table[2] in profiles and table[3] in profiles
    assert "## Profiles" not in report.render([dict(record, rows=rows[2:])])
    # rows that differ in a solver setting are told apart by it
    ls = [dict(row("warp", 4096, 50.0, 40e6), ls_iterations=n) for n in (3, 1)]
    cells = [line.split(" | ")[0] for line in suite.sim_profile(ls, "gpu")[2:]]
    assert cells == ["| warp (ls_iterations 1)", "| warp (ls_iterations 3)"]


def test_latest_finished_run_wins_and_a_later_failure_is_listed():
    base = {"benchmark": "loaders", "suite": "cpu", "device": "cpu, 2 threads", "commit": "a",
            "dirty": False, "command": "x", "rows": []}
    done, unfinished = report.latest([
        {**base, "date": "2026-01-02", "status": "ok", "commit": "new"},
        {**base, "date": "2026-01-01", "status": "ok", "commit": "old"},
        {**base, "date": "2026-01-03", "status": "timeout (5 s)"}])
    key = ("loaders", "cpu, 2 threads")
    assert done[key]["commit"] == "new" and unfinished[key]["status"] == "timeout (5 s)"


def test_select_names_what_is_allowed():
    with pytest.raises(SystemExit, match="allowed: sim_throughput"):
        run.select("cpu", "nope")
    with pytest.raises(SystemExit, match="not declared for --suite cpu"):
        run.select("cpu", "study_mjx")
    assert [b.name for b in run.select("multi", None)] == ["scaling"]


def _tiny_loaders(limit_s):
    return suite.Benchmark("loaders", "t", "benchmarks/loader_scaling.py",
                           {"cpu": ("--sizes", "0.02", "--kinds", "sessions")},
                           {"cpu": limit_s}, "", suite.loaders_line)


def test_a_run_appends_one_record_with_its_rows(tmp_path):
    fields = run.run_one(_tiny_loaders(120), "cpu", ROOT)
    assert fields["status"] == "ok", fields
    (row,) = fields["rows"]
    assert row["kind"] == "sessions" and row["loader"]["seconds"] > 0
    commit, dirty = run.git_state(ROOT, None)
    head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=ROOT,
                          capture_output=True, text=True).stdout.strip()
    assert commit == head and dirty in (True, False)
    record = {"benchmark": "loaders", **fields}
    path = run.append(tmp_path, record)
    run.append(tmp_path, record)
    lines = path.read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[1]) == json.loads(json.dumps(record))
    assert suite.loaders_line(fields["rows"], "cpu").ours.startswith("sessions")


def test_a_run_past_its_limit_is_kept_as_a_timeout_with_the_rows_it_wrote():
    # the script writes one finished row to --out, then runs past its limit
    code = ("import json, pathlib, sys, time; out = sys.argv[sys.argv.index('--out') + 1]; "
            "pathlib.Path(out).write_text(json.dumps({'rows': [{'batch': 7}]})); time.sleep(60)")
    sleeper = suite.Benchmark("sleep", "t", "-c", {"cpu": (code,)}, {"cpu": 5}, "",
                              suite.loaders_line)
    fields = run.run_one(sleeper, "cpu", ROOT)
    assert fields["status"] == "timeout (5 s)" and fields["rows"] == [{"batch": 7}]
    silent = suite.Benchmark("sleep", "t", "-c", {"cpu": ("import time; time.sleep(60)",)},
                             {"cpu": 1}, "", suite.loaders_line)
    fields = run.run_one(silent, "cpu", ROOT)
    assert fields["status"] == "timeout (1 s)" and fields["rows"] == []


def test_a_tree_that_is_not_a_checkout_keeps_the_given_commit(tmp_path):
    assert run.git_state(tmp_path, "abc123") == ("abc123", None)
    assert run.git_state(tmp_path, None) == (None, None)
    # a given commit also wins over a .git that is not the tree's own state (a copy of one)
    assert run.git_state(ROOT, "abc123") == ("abc123", None)


def test_a_ref_runs_in_its_own_worktree():
    head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=ROOT,
                          capture_output=True, text=True).stdout.strip()
    with run.checkout("HEAD") as tree:
        assert tree != ROOT and (tree / "benchmarks" / "suite.py").exists()
        assert run.git_state(tree, None) == (head, False)
    assert not tree.exists()


def test_time_limit_leaves_what_does_not_fit(capsys):
    records = run.main(["--suite", "cpu", "--only", "loaders,sim_throughput", "--time-limit",
                        "1", "--results", "/nonexistent"])
    assert records == []
    assert "--only sim_throughput,loaders" in capsys.readouterr().out


def test_time_limit_runs_a_benchmark_whose_limit_is_the_calls(tmp_path, monkeypatch):
    monkeypatch.setattr(run, "run_one", lambda bench, cls, tree: {"status": "ok", "seconds": 0.0,
                                                                  "rows": []})
    limit = suite.BY_NAME["sim_throughput"].limit_s["cpu"]
    records = run.main(["--suite", "cpu", "--only", "loaders,sim_throughput", "--time-limit",
                        str(limit), "--results", str(tmp_path)])
    assert [r["benchmark"] for r in records] == ["sim_throughput"]  # loaders' limit is longer
    assert (tmp_path / "sim_throughput.jsonl").exists()


def test_report_check_fails_on_a_hand_edited_file(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "TARGET", tmp_path / "BENCHMARKS.md")
    monkeypatch.setattr(report, "README", tmp_path / "README.md")
    (tmp_path / "BENCHMARKS.md").write_text("# edited\n")
    (tmp_path / "README.md").write_text(f"x\n{report.BEGIN}\nold\n{report.END}\ny\n")
    with pytest.raises(SystemExit, match="BENCHMARKS.md, README.md: not what"):
        report.main(["--check"])
    report.main([])
    report.main(["--check"])  # now it is


if __name__ == "__main__":
    sys.exit(pytest.main([__file__]))


def _pipeline_run(tmp_path, success, families):
    """The files of a finished ``train.py all`` run that ``pipeline_paper`` reads."""
    (tmp_path / "expert" / "experts").mkdir(parents=True)
    (tmp_path / "skills").mkdir()
    lines = [{"stage": s, "status": "done", "elapsed_s": 10.0 * (i + 1), "compile_s": 1.0 * i,
              "compile_top": [["f", 1.0 * i]], **({"beside": True} if s == "imitation" else {})}
             for i, s in enumerate(("sim", "expert", "skills", "study", "imitation"))]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (tmp_path / "expert" / "experts" / "population.json").write_text(json.dumps(
        {"experts": [], "training": {"wall_s": 12.0, "members": 3}}))
    (tmp_path / "expert" / "eval_details.json").write_text(json.dumps(
        {f: {"success_rate": s, "max_violation": 0.0, "n_serves": 1000}
         for f, s in success.items()}))
    (tmp_path / "skills" / "skills.json").write_text(json.dumps([{"family": f}
                                                                 for f in families]))
    (tmp_path / "config.json").write_text(json.dumps({"teach": {"power": {"replications": 7}}}))
    (tmp_path / "imitation").mkdir()
    (tmp_path / "imitation" / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in (
        {"step": 0}, {"stage": "imitation", "direct_solver": "newton",
                      "indirect_scan": "sequential"})))
    return tmp_path


@pytest.mark.parametrize("success,families,quality", [
    ({"direct": 0.96, "bank_left": 0.95, "bank_right": 1.0}, ("direct", "bank_left",
                                                               "bank_right"), True),
    ({"direct": 0.96, "bank_left": 0.949, "bank_right": 1.0}, ("direct", "bank_left",
                                                                "bank_right"), False),
    ({"direct": 0.96, "bank_left": 0.95, "bank_right": 1.0}, ("direct", "bank_left"), False)])
def test_pipeline_row_holds_the_quality_bars(tmp_path, success, families, quality):
    """A pipeline row is met only with every family >= 95 % held out and every family in the
    library, and in time; the stages' seconds are the run's own; an unfinished row says so."""
    pipeline = _module("pipeline_paper", "pipeline_paper")
    row = pipeline.summarise(_pipeline_run(tmp_path, success, families), 299.0)
    assert row["stages_s"] == {"sim": 10.0, "expert": 20.0, "skills": 30.0, "study": 40.0,
                               "imitation": 50.0}
    assert row["stages_compile_s"] == {"sim": 0.0, "expert": 1.0, "skills": 2.0, "study": 3.0,
                                       "imitation": 4.0}
    assert row["stages_beside"] == ["imitation"]  # its seconds overlap the others'
    assert row["quality_met"] is quality and row["met"] is quality
    assert row["study_replications"] == 7 and row["population_train_wall_s"] == 12.0
    assert (row["direct_solver"], row["indirect_scan"]) == ("newton", "sequential")
    slow = pipeline.summarise(tmp_path, 301.0)
    assert slow["met"] is False and slow["quality_met"] is quality
    line = suite.pipeline_line([dict(row, impl="jax", finished=True)], "gpu")
    assert line.met is quality and "**299 s**" in line.ours
    assert "imitation 50 [compile 4] beside" in line.ours and "study 40 [compile 3]," in line.ours
    assert suite.pipeline_line([dict(row, impl="jax", finished=True)], "cpu").met is quality
    stopped = suite.pipeline_line([{"impl": "jax", "finished": False, "stages_s": {"sim": 3}}],
                                  "gpu")
    assert stopped.met is False and "did not finish" in stopped.ours and "sim 3" in stopped.ours
