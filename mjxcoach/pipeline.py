"""Stage wiring used by train.py and the notebooks.

Each stage lives in its package as ``<package>/stage.py`` with
``run(config, run: RunDir, options: StageOptions) -> str`` that writes its files into ``run``
and returns the markdown section it adds to ``report.md``. ``all`` runs the stages in data-flow
order (sim -> expert -> skills -> study; imitation beside them), each in a sub-folder of the run
directory, and gives each stage the folders of the stages before it as inputs. The imitation stage
reads no other stage's output, so off the CPU ``all`` runs it in a thread beside the chain
(:data:`BESIDE`): its compiling and host work overlap the chain's, and its device work fills the
chain's gaps. On the CPU, where the stages would share the cores that run them, on MuJoCo Warp
(``sim.physics.impl=warp``), whose CUDA graph capture failed in the expert stage while the
imitation stage ran beside it (CUDA error 904, "capturing stream has unjoined work"), and with
``StageOptions.in_sequence``, one stage runs after another.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import hashlib
import importlib
import json
import logging
import pathlib
import posixpath
import re
import shutil
import threading
import time

import ml_collections

from mjxcoach.config import InputError
from mjxcoach.io.rundir import (
    RunDir,
    RunDirError,
    atomic_write_text,
    json_text,
    open_run_dir,
    read_jsonl,
)

log = logging.getLogger(__name__)

# the events JAX records while it turns a function into an executable: tracing to a jaxpr,
# lowering to MLIR and the backend's compile (a persistent-cache hit records none of the last)
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")
# owner -> program -> seconds, this process's since the listener was registered; the owner is
# the stage a thread of :func:`run_all` runs beside the chain (:data:`BESIDE`), else None (the
# main thread and any other thread, those a stage starts included)
_compile_programs: dict[str | None, dict[str, float]] = {}
_owner = threading.local()
_compile_lock = threading.Lock()


def _on_duration(event: str, duration: float, fun_name: str = "?", **_) -> None:
    if event in _COMPILE_EVENTS:  # tracing names the function f, lowering and compiling jit(f)
        fun_name = re.sub(r"^(jit|pjit)\((.*)\)$", r"\2", fun_name)
        with _compile_lock:
            programs = _compile_programs.setdefault(getattr(_owner, "stage", None), {})
            programs[fun_name] = programs.get(fun_name, 0.0) + duration


@functools.cache
def _listen() -> None:
    import jax

    jax.monitoring.register_event_duration_secs_listener(_on_duration)


def compile_seconds() -> dict[str, float]:
    """Seconds this process has spent tracing, lowering and compiling each JAX program (by its
    function's name) since the first call, which registers the listener; a stage's share is the
    difference across it (:func:`compile_since`). A stage that :func:`run_all` runs beside the
    chain has its own count: called in its thread, this returns that stage's, elsewhere the
    rest's. Programs compiled at the same time in two threads each count their own seconds."""
    _listen()
    with _compile_lock:
        return dict(_compile_programs.get(getattr(_owner, "stage", None), {}))


def compile_since(before: dict[str, float], top: int = 5) -> dict:
    """What compiled since ``before`` (a :func:`compile_seconds`): ``compile_s``, the total,
    and ``compile_top``, the ``top`` programs that took the most ([name, seconds])."""
    now = compile_seconds()
    spent = {k: v - before.get(k, 0.0) for k, v in now.items() if v > before.get(k, 0.0)}
    ranked = sorted(spent.items(), key=lambda kv: -kv[1])[:top]
    return {"compile_s": round(sum(spent.values()), 3),
            "compile_top": [[k, round(v, 3)] for k, v in ranked]}


# stage -> (module, one sentence for --help: what it does and what it writes)
STAGES = {
    "sim": ("mjxcoach.sim.stage",
            "serve pucks in the MJX air-hockey table, repel them with a scripted mallet, write "
            "outcomes (sim.json), a rendered picture and a rollout GIF"),
    "expert": ("mjxcoach.rl.stage",
               "train the ATACOM + PPO expert, write the checkpoint, learning curve and eval.json"),
    "skills": ("mjxcoach.skills.stage",
               "roll the expert out over serves, fit the VQ-VAE, write skills.json and the "
               "instruction pictures"),
    "study": ("mjxcoach.teach.stage",
              "simulate (or, with --data, analyse) a teaching study: rounds.csv, summary.csv, "
              "anova.csv, tukey.csv, mastered.csv, figures"),
    "imitation": ("mjxcoach.imitation.stage",
                  "fit the RUBI direct and indirect teacher models to simulated (or --data) "
                  "coded sessions: table1.csv, table2.csv, rhythm.json, figures"),
}
ALL_ORDER = ("sim", "expert", "skills", "study", "imitation")
# stages of ALL_ORDER that read no other stage's output: `all` runs each in a thread of its own
# beside the others off the CPU (StageOptions.in_sequence, in_sequence)
BESIDE = ("imitation",)
# stage -> the config sections it reads (`train.py STAGE --help` lists their keys)
SECTIONS_READ = {"sim": ("sim", "io"), "expert": ("rl", "sim", "io"),
                 "skills": ("skills", "sim", "io"), "study": ("teach", "sim", "io"),
                 "imitation": ("imitation", "io")}
# StageOptions field -> (the stages that read it, what it is for each); any other stage, `all`
# included (study and imitation read different schemas), refuses it before running anything
DATA_OPTIONS = {
    "data": (("study", "imitation"), "a study rounds CSV or imitation coded-sessions CSV"),
    "questionnaires": (("study",), "a study questionnaires CSV"),
    "library": (("study",), "the skill library to teach: a skills.json or the folder holding "
                "it"),
}
# stages that read --from-checkpoint (`all` passes it to them)
FROM_CHECKPOINT = ("expert", "skills")


@dataclasses.dataclass(frozen=True)
class StageOptions:
    resume: bool = False
    from_checkpoint: bool = False
    data: str | None = None
    questionnaires: str | None = None
    # study: the skill library to teach (a skills.json or its folder) instead of the one
    # mjxcoach.skills.library.find_library finds
    library: str | None = None
    devices: int | None = None
    fit: bool = False  # study: fit the learner theories (teach.pilot) / run their recovery
    # study --data: keep aborted and incomplete participants (they are left out otherwise)
    keep_incomplete: bool = False
    # stage name -> run directory of an earlier stage of this run (for `all`)
    inputs: dict = dataclasses.field(default_factory=dict)
    # all: True runs the stages one after another, BESIDE ones included (each stage's time is
    # then its own alone); False runs the BESIDE ones beside the others; None (the default):
    # beside unless JAX runs on the CPU, where the stages would share the cores that run them,
    # or the physics is MuJoCo Warp, whose CUDA graph capture failed with a stage beside it
    in_sequence: bool | None = None


def check_options(stage: str, options: StageOptions) -> None:
    """Raise :class:`InputError` for a data option that ``stage`` would ignore or misread."""
    for name, (stages, what) in DATA_OPTIONS.items():
        if getattr(options, name) is not None and stage not in stages:
            flag = "--" + name
            raise InputError(
                f"{flag} ({what}) is read only by the {' and '.join(stages)} stage"
                f"{'s' if len(stages) > 1 else ''}, not by {stage}: run "
                + " or ".join(f"`python train.py {s} {flag} FILE`" for s in stages))
    if options.fit and stage != "study":
        raise InputError(f"--fit (fit the learner theories to a pilot) is read only by the "
                         f"study stage, not by {stage}: run `python train.py study --fit "
                         "--data FILE`")
    if options.library is not None and options.data is not None and not options.fit:
        raise InputError("--library (the skill library to teach) is read by a simulated study "
                         "or by --fit, not by the analysis of --data alone: drop --library, or "
                         "add --fit")
    if options.keep_incomplete and (stage != "study" or options.data is None):
        raise InputError("--keep-incomplete (keep aborted and incomplete participants of real "
                         "data) is read only by the study stage with --data: run `python "
                         "train.py study --data FILE --keep-incomplete`")
    if options.in_sequence is not None and stage != "all":
        flag = "--in-sequence" if options.in_sequence else "--beside"
        raise InputError(f"{flag} (how all runs its stages) is read only by all, not by "
                         f"{stage}: one stage runs alone anyway")
    if options.from_checkpoint and stage not in (*FROM_CHECKPOINT, "all"):
        raise InputError(f"--from-checkpoint (start from the shipped mjxcoach/checkpoints/) is "
                         f"read only by the {' and '.join(FROM_CHECKPOINT)} stages (and all), "
                         f"not by {stage}")


def data_inputs(options: StageOptions) -> dict:
    """The data files of this call, each as {path, sha256}: kept in the run directory's
    ``inputs.json`` so that ``--resume`` cannot mix the results of two different data files."""
    out = {}
    for name in DATA_OPTIONS:
        value = getattr(options, name)
        if value is not None:
            f = pathlib.Path(value)
            digest = hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else None
            out[name] = {"path": str(f.resolve()), "sha256": digest}
    return out


def _open(path, config, options: StageOptions, what: str) -> tuple[RunDir, bool]:
    """open_run_dir plus the checks of this call's data files; returns (run, fresh)."""
    run = open_run_dir(path, config, resume=options.resume)
    fresh = not run.resumed
    if options.resume and fresh:
        log.info("[%s] --resume: nothing to resume in %s; starting a fresh run", what, run.path)
    inputs, recorded = data_inputs(options), run.path / "inputs.json"
    if not fresh:
        before = json.loads(recorded.read_text()) if recorded.exists() else {}
        if before != inputs:
            def shown(d):
                return ", ".join(f"--{k} {v['path']}" for k, v in d.items()) or "no data files"
            raise RunDirError(f"cannot resume {run.path}: it was run with {shown(before)}, this "
                              f"call has {shown(inputs)} (or a changed file); use a new --run-dir")
    if inputs:
        atomic_write_text(recorded, json_text(inputs, indent=2) + "\n")
    return run, fresh


def _discard_if_empty(run: RunDir) -> None:
    """Remove a run directory this call created when a bad input stopped it before any result
    (only config.json, inputs.json and empty folders in it): the same --run-dir can be retried."""
    kept = {"config.json", "inputs.json"}
    files = [f for f in run.path.rglob("*") if f.is_file()]
    if all(f.parent == run.path and f.name in kept for f in files):
        shutil.rmtree(run.path, ignore_errors=True)


def _module(stage: str):
    return importlib.import_module(STAGES[stage][0])


def run_stage(stage: str, config: ml_collections.ConfigDict, path, options: StageOptions) -> str:
    """Run one stage into run directory ``path``; returns its report section."""
    check_options(stage, options)
    module = _module(stage)
    run, fresh = _open(path, config, options, stage)
    start = time.time()
    try:
        section = module.run(config, run, options)
    except InputError:
        run.close()
        if fresh:
            _discard_if_empty(run)
        raise
    finally:
        run.close()  # its TensorBoard writer
    elapsed = time.time() - start
    _write_report(run, [f"# {stage}", section], config, elapsed)
    return section


SECTION_FILE = "section.md"  # a finished stage's report section, for the combined report


def _finished_stages(top) -> set[str]:
    """The stages a run's metrics record as done whose section is on disk."""
    rows = read_jsonl(top.metrics_path) if top.metrics_path.exists() else []
    return {r["stage"] for r in rows if r.get("status") == "done"
            and (top.path / str(r["stage"]) / SECTION_FILE).exists()}


def run_all(config: ml_collections.ConfigDict, path, options: StageOptions) -> str:
    """Every stage, each in ``path/<stage>``; one combined report.

    The stages of :data:`ALL_ORDER` run in order, each given the folders of the ones before it,
    except those of :data:`BESIDE`, which start first, each in a thread, and run beside the
    others (unless :func:`in_sequence`: on the CPU, or with ``options.in_sequence``). The
    top-level ``metrics.jsonl`` gets one line per stage as it ends: ``stage``, ``status`` (done,
    failed, interrupted, or kept: with ``options.resume``, a stage that had finished is not run
    again), ``elapsed_s``, ``run_dir`` (and ``error``; a finished stage's ``compile_s`` and
    ``compile_top``, and ``beside`` for one that ran beside the others, whose seconds overlap
    theirs). A stage that fails does not stop one running beside it: its results are kept, then
    the first failure is raised (an interruption stops at once).
    """
    check_options("all", options)
    top, _ = _open(path, config, options, "all")
    start = time.time()
    finished = _finished_stages(top) if options.resume else set()
    lock = threading.Lock()

    def record(**row):
        with lock:
            top.log(**row)

    sections, inputs, failures = {}, {}, []
    beside = {} if in_sequence(options, config) else {
        stage: _Beside(stage, config, top.path, options, record)
        for stage in ALL_ORDER if stage in BESIDE and stage not in finished}
    try:
        for stage in ALL_ORDER:
            sub = top.path / stage
            if stage in finished:  # --resume: a stage that finished keeps its results
                log.info("[%s] finished earlier: kept %s", stage, sub)
                record(stage=stage, status="kept", elapsed_s=0.0, run_dir=str(sub))
                sections[stage] = (sub / SECTION_FILE).read_text()
            elif stage in beside:
                continue  # reads no stage's folder, and no later stage reads its
            else:
                stage_options = dataclasses.replace(options, inputs=dict(inputs))
                try:
                    sections[stage] = _run_in_all(stage, config, sub, stage_options, record)
                except KeyboardInterrupt:
                    raise
                except BaseException as e:  # recorded; the stages beside it still finish
                    failures.append(e)
                    break
            inputs[stage] = sub
        for stage, thread in beside.items():
            if failures and thread.is_alive():
                log.info("[%s] running beside the failed stage: waiting for it (its results "
                         "are kept)", stage)
            sections.update(thread.wait())
            failures += thread.failure
    except KeyboardInterrupt as e:
        for stage, thread in beside.items():  # a daemon thread: it stops with the process
            if thread.is_alive():
                record(stage=stage, status="interrupted", elapsed_s=thread.elapsed(),
                       run_dir=str(top.path / stage), error=f"{type(e).__name__}: {e}")
        raise
    finally:
        top.close()
    if failures:
        raise failures[0]
    parts = [f"## {stage} ([folder]({stage}/))\n\n{rebase_links(_demote(sections[stage]), stage)}"
             for stage in ALL_ORDER]
    _write_report(top, ["# mjxcoach run", *parts], config, time.time() - start)
    return "\n\n".join(parts)


def in_sequence(options: StageOptions, config=None) -> bool:
    """Whether :func:`run_all` runs every stage in order (``options.in_sequence``; None: when
    JAX's backend is the CPU or ``config`` steps the physics on MuJoCo Warp)."""
    if options.in_sequence is not None:
        return bool(options.in_sequence)
    if config is not None and str(config.sim.physics.impl) == "warp":
        return True
    import jax

    return jax.default_backend() == "cpu"


def _run_in_all(stage: str, config, sub: pathlib.Path, options: StageOptions, record) -> str:
    """One stage of :func:`run_all` into ``sub``, its top-level line written by ``record``."""
    module = _module(stage)
    stage_run = open_run_dir(sub, config, resume=options.resume)
    log.info("[%s] %s -> %s", stage, STAGES[stage][1], sub)
    t0, c0 = time.time(), compile_seconds()
    try:
        section = module.run(config, stage_run, options)
    except BaseException as e:  # the record of a stage that did not finish, then re-raise
        status = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
        record(stage=stage, status=status, elapsed_s=round(time.time() - t0, 3),
               run_dir=str(sub), error=f"{type(e).__name__}: {e}")
        raise
    finally:
        stage_run.close()  # its TensorBoard writer
    elapsed = time.time() - t0
    _write_report(stage_run, [f"# {stage}", section], config, elapsed)
    atomic_write_text(sub / SECTION_FILE, section)  # what a resumed `all` reuses
    record(stage=stage, status="done", elapsed_s=round(elapsed, 3), **compile_since(c0),
           run_dir=str(sub), **({"beside": True} if getattr(_owner, "stage", None) else {}))
    return section


class _Beside(threading.Thread):
    """A stage of :data:`BESIDE` running in its own thread from construction; its compile
    records are its own (:func:`compile_seconds`). A daemon: an interrupted run stops it."""

    def __init__(self, stage, config, top: pathlib.Path, options: StageOptions, record):
        super().__init__(name=f"mjxcoach-{stage}", daemon=True)
        self.stage, self.failure, self._section = stage, [], None
        self._args = (stage, config, top / stage, dataclasses.replace(options, inputs={}), record)
        self._t0 = time.time()
        self.start()

    def run(self):
        _owner.stage = self.stage
        try:
            self._section = _run_in_all(*self._args)
        except BaseException as e:  # recorded by _run_in_all; raised by run_all
            self.failure.append(e)

    def elapsed(self) -> float:
        return round(time.time() - self._t0, 3)

    def wait(self) -> dict:
        """Join; -> {stage: section} when it finished, else {}."""
        self.join()
        return {} if self.failure else {self.stage: self._section}


# a markdown link or image: [text](target) / ![alt](target), target without spaces
_LINK = re.compile(r"(!?\[[^\]]*\])\(([^)\s]+)\)")


def rebase_links(markdown: str, folder: str) -> str:
    """Relative link and image targets of ``markdown`` (written for a report in ``folder``)
    rewritten for a report one level up: ``figures/x.png`` -> ``<folder>/figures/x.png``.
    Absolute paths, URLs and ``#anchors`` stay as they are."""
    def rebase(match):
        target = match.group(2)
        if target.startswith(("#", "/")) or re.match(r"[a-zA-Z][a-zA-Z0-9+.-]*:", target):
            return match.group(0)
        return f"{match.group(1)}({posixpath.join(folder, target)})"

    return _LINK.sub(rebase, markdown)


def _demote(markdown: str) -> str:
    """Push headings one level down so stage sections nest under the run's report."""
    return "\n".join("#" + line if line.startswith("#") else line for line in markdown.splitlines())


def _write_report(run: RunDir, sections, config, elapsed_s: float) -> pathlib.Path:
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    footer = (
        f"\n\n---\npreset `{config.preset}`, seed {config.seed}, finished {stamp}, "
        f"{elapsed_s:.1f} s. Full config: [config.json](config.json)."
    )
    atomic_write_text(run.report_path, "\n\n".join(sections) + footer + "\n")
    return run.report_path
