"""mjxcoach command line: `python train.py [STAGE] [--preset P] [--set key=value ...]`.

The same CLI is installed as the ``mjxcoach`` console script (``mjxcoach STAGE ...``); the
repository's ``train.py`` calls :func:`main`. Intentionally thin: parse flags, build the config,
call :mod:`mjxcoach.pipeline`.
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import secrets
import sys

STAGE_CHOICES = ("sim", "expert", "skills", "study", "imitation", "all")
COACH_EXTRA = "the browser coach needs its web stack: pip install 'mjxcoach[coach]'"
PROG = "train.py"  # how the user called it: train.py, or the mjxcoach console script


def _parser() -> argparse.ArgumentParser:
    from mjxcoach import pipeline

    stages = "\n".join(f"  {name:<10} {text}" for name, (_, text) in pipeline.STAGES.items())
    epilog = (
        f"stages:\n{stages}\n  {'all':<10} every stage above in order (the default), each in a "
        "sub-folder of the run directory, with one report.md\n"
        f"  {'coach':<10} coach real people in the browser: Play-to-Coach's study protocol on "
        f"a local web server (`{PROG} coach --help`)\n\n"
        "presets: quick (CPU, minutes; the default), paper (the papers' sizes), full (GPU scale)\n"
        "every run directory holds config.json, metrics.jsonl, figures/ and report.md"
    )
    p = argparse.ArgumentParser(
        prog=PROG, description=__doc__.splitlines()[0], epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter, add_help=False,
    )
    p.add_argument("-h", "--help", action="store_true",
                   help=f"show this help (`{PROG} STAGE --help`: that stage's options and "
                   "config keys) and exit")
    p.add_argument("stage", nargs="?", default=None, help="one of: " + ", ".join(STAGE_CHOICES))
    p.add_argument("--preset", default=None, help="quick | paper | full (default quick)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="a saved config.json (e.g. runs/NAME/config.json) as the base, preset "
                   "included; --set applies on top")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set sim.physics.dt=0.001 (repeatable)")
    p.add_argument("--run-dir", default=None,
                   help="run directory (default runs/<stage>-<preset>, never overwritten)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --run-dir from its last checkpoint")
    p.add_argument("--from-checkpoint", action="store_true",
                   help="expert and skills: use the shipped mjxcoach/checkpoints/experts/ and "
                   "mjxcoach/checkpoints/skills/ instead of training")
    p.add_argument("--data", default=None,
                   help="study and imitation only: real data, a study rounds CSV or an "
                   "imitation coded-sessions CSV")
    p.add_argument("--questionnaires", default=None, help="study only: questionnaires CSV")
    p.add_argument("--library", default=None, metavar="PATH",
                   help="study only: the skill library to teach, a skills.json or the folder "
                   "holding it (default: the skills stage of the run, else the shipped library, "
                   "else the synthetic one)")
    p.add_argument("--fit", action="store_true",
                   help="study only: fit the learner theories to --data (a pilot) and size a "
                   "study with the fitted populations; without --data, the parameter and "
                   "model recovery of the protocol")
    p.add_argument("--keep-incomplete", action="store_true",
                   help="study --data only: keep participants whose status is aborted or "
                   "incomplete (left out by default, each named in one line)")
    p.add_argument("--devices", type=int, default=None, help="number of devices (default all)")
    order = p.add_mutually_exclusive_group()
    order.add_argument("--in-sequence", dest="in_sequence", action="store_true", default=None,
                       help="all only: run the stages one after another (the default when JAX "
                       "runs on the CPU)")
    order.add_argument("--beside", dest="in_sequence", action="store_false",
                       help="all only: run the imitation stage, which reads no other stage's "
                       "output, in a thread beside the others (the default off the CPU)")
    return p


def _stage_help(stage: str, preset: str) -> str:
    """What ``train.py STAGE --help`` prints: the stage, the options it reads and the config keys
    of the sections it reads with their values under ``preset``."""
    from mjxcoach import config as config_lib
    from mjxcoach import pipeline

    flags = ["--preset P | --config FILE", "--set KEY=VALUE", "--run-dir DIR", "--resume",
             "--devices N"]
    if stage in pipeline.FROM_CHECKPOINT:
        flags.insert(4, "--from-checkpoint")
    flags += [f"--{name} {'PATH' if name == 'library' else 'FILE'}"
              for name, (stages, _) in pipeline.DATA_OPTIONS.items() if stage in stages]
    lines = [f"usage: {PROG} {stage} " + " ".join(f"[{f}]" for f in flags), "",
             f"{stage}: {pipeline.STAGES[stage][1]}", ""]
    config = config_lib.get_config(preset)
    for section in pipeline.SECTIONS_READ[stage]:
        lines.append(f"config keys of {section} (--set {section}.KEY=VALUE; "
                     f"values of the {preset} preset):")
        docs = config_lib.field_docs(section)
        for key, value in config_lib.flat_items(config[section], section + "."):
            doc = _few_words(docs.get(key.split(".", 1)[1], ""))
            lines.append(f"  {key} = {value!r}" + (f"  # {doc}" if doc else ""))
        lines.append("")
    lines.append(f"`{PROG} --help` for every stage and option")
    return "\n".join(lines)


def _few_words(doc: str, limit: int = 90) -> str:
    """A field doc's first sentence, cut at a word under ``limit`` characters."""
    import re

    first = re.split(r"(?<=\w)\. ", doc)[0].rstrip(".")
    if len(first) <= limit:
        return first
    return first[:limit].rsplit(" ", 1)[0] + " ..."


def _check_paths(args) -> None:
    """Input files exist and are files, the run directory is (or can be made) a directory, and
    the device count is positive: one-line errors before any work or any folder is made."""
    for flag, value in (("--data", args.data), ("--questionnaires", args.questionnaires),
                        ("--config", args.config)):
        if value is None:
            continue
        path = pathlib.Path(value)
        if path.is_dir():
            _fail(f"{flag} {value} is a directory: give a file")
        if not path.exists():
            _fail(f"{flag} {value}: cannot be read (no such file)")
    if args.run_dir is not None:
        run_dir = pathlib.Path(args.run_dir)
        for part in (run_dir, *run_dir.parents):
            if part.exists() and not part.is_dir():
                _fail(f"--run-dir {args.run_dir}: {part} is a file, not a directory")
    if args.devices is not None and args.devices < 1:
        _fail(f"--devices {args.devices}: must be >= 1 (default: every visible device)")


def _resume_command(argv: list[str], path) -> str:
    """The command that continues this run exactly as it ran: its own arguments (preset,
    --set, ...) with ``--resume --run-dir PATH``."""
    import shlex

    kept, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--run-dir":
            skip = True
        elif arg != "--resume" and not arg.startswith("--run-dir="):
            kept.append(arg)
    return shlex.join([*_command().split(), *kept, "--resume", "--run-dir", str(path)])


def _preset(args) -> str:
    """The preset asked for, quick when none is (an empty ``--preset ""`` is refused by the
    config, naming the presets, never taken for the default)."""
    return "quick" if args.preset is None else args.preset


class _Console(logging.Handler):
    """The library's log lines as the command line shows them: the message alone, INFO on
    stdout, WARNING and above on stderr (the streams of the moment, as a test captures them)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            stream = sys.stderr if record.levelno >= logging.WARNING else sys.stdout
            print(self.format(record), file=stream, flush=True)
        except Exception:  # logging's contract: emit never raises
            self.handleError(record)


def _console_logging() -> None:
    """Show the ``mjxcoach`` loggers' INFO lines and above (once per process)."""
    logger = logging.getLogger("mjxcoach")
    root = logging.getLogger()
    if not root.handlers:
        # other libraries' warnings as before (logging's last resort: the message on stderr);
        # and a root with a handler is never given logging's default one by a library's first
        # logging.info(), which would print every mjxcoach line a second time
        others = _Console(logging.WARNING)
        others.addFilter(lambda record: not record.name.startswith("mjxcoach"))
        root.addHandler(others)
    if not any(isinstance(h, _Console) for h in logger.handlers):
        logger.addHandler(_Console())
    if logger.level == logging.NOTSET:
        logger.setLevel(logging.INFO)


def _fail(message: str) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def console() -> None:
    """The ``mjxcoach`` console script: the same command line as ``python train.py``."""
    global PROG
    PROG = "mjxcoach"
    sys.exit(main())


def _compilation_cache(io_config) -> None:
    """JAX's persistent compilation cache, on unless ``io.compilation_cache=false``: a second
    run of the same programs reads them instead of compiling (a cache folder set in JAX's own
    config or environment is kept)."""
    import os

    import jax

    if not io_config.compilation_cache or jax.config.jax_compilation_cache_dir:
        return
    folder = io_config.compilation_cache_dir or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "mjxcoach", "jax")
    jax.config.update("jax_compilation_cache_dir", folder)


def main(argv: list[str] | None = None) -> int:
    # the arguments are parsed, and --help answered, before JAX, MJX, brax or matplotlib is
    # imported: the modules read here (mjxcoach.pipeline, mjxcoach.config) import none of them
    parser = _parser()
    parser.error = _fail  # one-line errors, exit code 2
    argv = sys.argv[1:] if argv is None else list(argv)
    _console_logging()
    if argv[:1] == ["coach"]:
        return coach(argv[1:])
    args = parser.parse_args(argv)
    if args.stage is not None and args.stage not in STAGE_CHOICES:
        _fail(f"unknown stage {args.stage!r}; choose one of {', '.join(STAGE_CHOICES)}")

    from mjxcoach import config as config_lib
    from mjxcoach import pipeline
    from mjxcoach.io.rundir import RunDirError, fresh_run_path

    if args.config is not None and args.preset is not None:
        _fail(f"--config {args.config} carries its own preset; drop --preset {args.preset} "
              "(or drop --config)")
    if args.help:
        if args.stage in (None, "all"):
            parser.print_help()
            return 0
        try:
            print(_stage_help(args.stage, _preset(args)))
        except config_lib.InputError as e:
            _fail(str(e))
        return 0
    args.stage = args.stage or "all"

    options = pipeline.StageOptions(
        resume=args.resume, from_checkpoint=args.from_checkpoint, data=args.data,
        questionnaires=args.questionnaires, library=args.library, devices=args.devices,
        fit=args.fit,
        keep_incomplete=args.keep_incomplete, in_sequence=args.in_sequence,
    )
    try:
        pipeline.check_options(args.stage, options)
        _check_paths(args)
        if args.config is not None:
            config = config_lib.load_config(args.config, args.overrides)
        else:
            config = config_lib.get_config(_preset(args), args.overrides)
    except config_lib.InputError as e:
        _fail(str(e))
    import matplotlib

    matplotlib.use("Agg")  # a run draws into files; no display needed
    from mjxcoach.rl.evaluate import NonFiniteError  # imports JAX

    _compilation_cache(config.io)

    if args.run_dir is None:
        default = pathlib.Path("runs") / f"{args.stage}-{config.preset}"
        path = default if args.resume else fresh_run_path(default)
        if path != default:
            print(f"{default} exists; writing to {path} (use --resume --run-dir {default} "
                  "to continue that run)")
    else:
        path = pathlib.Path(args.run_dir)
    try:
        if args.stage == "all":
            pipeline.run_all(config, path, options)
        else:
            pipeline.run_stage(args.stage, config, path, options)
    except (RunDirError, config_lib.InputError, FileNotFoundError) as e:
        _fail(str(e))
    except NonFiniteError as e:  # a diverged training: what was measured is kept
        _fail(f"{e}; finished work is kept in {path}")
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished work is kept in {path}. "
              f"Continue with: {_resume_command(argv, path)}", file=sys.stderr)
        return 130
    print(f"done: {path / 'report.md'}")
    return 0


def _command() -> str:
    return "python train.py" if PROG == "train.py" else PROG


def _coach_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f"{PROG} coach", description=(
            "Coach real people in the browser: the robot serves, the coach picks the skill to "
            "teach, the participant plays with a mouse, pen or touch screen. Every round is "
            "committed to the study folder's database before the next serve; a restarted "
            "server resumes every participant."),
        epilog=f"`{PROG} coach export --study-dir DIR` writes rounds.csv and answers.csv (with "
               "participants.csv, trajectories.csv, events.csv and a copy of the database; "
               "docs/coach.md lists every column), which "
               f"`{PROG} study --data DIR/export/rounds.csv --questionnaires "
               "DIR/export/answers.csv` analyses")
    p.add_argument("action", nargs="?", default="serve", choices=("serve", "export"),
                   help="serve (default): run the server; export: write the study's files")
    p.add_argument("--preset", default=None, help="quick (a short pilot; the default) | paper "
                   "(the paper's 5, 30, 100, 50 rounds and rests)")
    p.add_argument("--config", default=None, metavar="FILE", help="a saved config.json")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set teach.coach.rounds='(1,5,10,5)'")
    p.add_argument("--study-dir", default=None,
                   help="the study's folder (default runs/coach-<preset>); an existing study "
                   "is continued")
    p.add_argument("--library", default=None, metavar="PATH",
                   help="the skill library to teach: a skills.json or the folder holding it "
                   "(default: the shipped library, mjxcoach/checkpoints/skills)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default "
                   "127.0.0.1: this machine only; 0.0.0.0 for the lab's network)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765)")
    p.add_argument("--token", default=None, help="the experimenter's token (default: the "
                   "study's, kept hashed in the study folder; a new study makes a random one, "
                   "printed at start)")
    p.add_argument("--new-token", action="store_true", help="replace the study's experimenter "
                   "token by a new random one (printed at start)")
    p.add_argument("--out", default=None, help="export: folder for the CSVs (default "
                   "STUDY_DIR/export)")
    return p


def coach(argv: list[str]) -> int:
    """``train.py coach [serve|export] ...``: the browser coach (mjxcoach.teach.coach)."""
    parser = _coach_parser()
    parser.error = _fail
    args = parser.parse_args(argv)
    from mjxcoach import config as config_lib  # noqa: PLC0415

    if args.config is not None and args.preset is not None:
        _fail(f"--config {args.config} carries its own preset; drop --preset {args.preset}")
    if not 1 <= args.port <= 65535:
        _fail(f"--port {args.port}: must be in [1, 65535]")
    try:
        if args.config is not None:
            config = config_lib.load_config(args.config, args.overrides)
        else:
            config = config_lib.get_config(_preset(args), args.overrides)
    except (config_lib.InputError, FileNotFoundError) as e:
        _fail(str(e))
    study_dir = pathlib.Path(args.study_dir or f"runs/coach-{config.preset}")
    _compilation_cache(config.io)  # a restarted server reads its teacher instead of compiling
    try:
        from mjxcoach.teach.coach import store  # noqa: PLC0415
    except ImportError:
        _fail(COACH_EXTRA)
    if args.action == "export":
        if not (study_dir / store.DB_NAME).exists():
            _fail(f"--study-dir {study_dir}: no study there (no {store.DB_NAME})")
        db = store.Store(study_dir)
        try:
            files = store.export(db, args.out or study_dir / "export")
        finally:
            db.close()
        print("wrote " + ", ".join(str(f) for f in files))
        print(f"analyse: {_command()} study --data {files.rounds} --questionnaires "
              f"{files.answers}")
        return 0
    try:
        import starlette  # noqa: F401, PLC0415
        import uvicorn  # noqa: F401, PLC0415
        import websockets  # noqa: F401, PLC0415
    except ImportError:
        _fail(COACH_EXTRA)
    from mjxcoach.skills import library as library_lib  # noqa: PLC0415
    from mjxcoach.teach import report  # noqa: PLC0415
    from mjxcoach.teach.coach import server  # noqa: PLC0415

    try:
        library, origin = library_lib.coach_library(config, args.library)
        where = report.library_origin(origin)
        if args.new_token and args.token:
            _fail("--new-token makes a random token; drop --token (or --new-token)")
        token = secrets.token_urlsafe(18) if args.new_token else args.token
        coach_ = server.Coach(config, library, study_dir, where, token)
    except (config_lib.InputError, store.StoreError, ValueError) as e:
        _fail(str(e))
    print(f"teaching {library.num_skills} skills from {where}")
    try:
        stopped = server.serve(coach_, args.host, args.port)
    except KeyboardInterrupt:
        stopped = "SIGINT"
    finally:
        coach_.store.close()
    print(f"stopped{f' ({stopped})' if stopped else ''}; every committed round is in "
          f"{coach_.store.path}", flush=True)
    return 0
