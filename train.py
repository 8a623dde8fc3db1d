"""mjxcoach entrypoint: `python train.py [STAGE] [--preset P] [--set key=value ...]`.

Intentionally thin: parse flags, build the config, call mjxcoach.pipeline.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

STAGE_CHOICES = ("sim", "expert", "skills", "study", "imitation", "all")


def _parser() -> argparse.ArgumentParser:
    from mjxcoach import pipeline

    stages = "\n".join(f"  {name:<10} {text}" for name, (_, text) in pipeline.STAGES.items())
    epilog = (
        f"stages:\n{stages}\n  {'all':<10} every stage above in order (the default), each in a "
        "sub-folder of the run directory, with one report.md\n\n"
        "presets: quick (CPU, minutes; the default), paper (the papers' sizes), full (GPU scale)\n"
        "every run directory holds config.json, metrics.jsonl, figures/ and report.md"
    )
    p = argparse.ArgumentParser(
        prog="train.py", description=__doc__.splitlines()[0], epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter, add_help=False,
    )
    p.add_argument("-h", "--help", action="store_true",
                   help="show this help (`train.py STAGE --help`: that stage's options and "
                   "config keys) and exit")
    p.add_argument("stage", nargs="?", default=None, help="one of: " + ", ".join(STAGE_CHOICES))
    p.add_argument("--preset", default="quick", help="quick | paper | full (default quick)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set sim.physics.dt=0.001 (repeatable)")
    p.add_argument("--run-dir", default=None,
                   help="run directory (default runs/<stage>-<preset>, never overwritten)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --run-dir from its last checkpoint")
    p.add_argument("--from-checkpoint", action="store_true",
                   help="expert and skills: use the shipped checkpoints/expert/ and "
                   "checkpoints/skills/ instead of training")
    p.add_argument("--data", default=None,
                   help="study and imitation only: real data, a study rounds CSV or an "
                   "imitation coded-sessions CSV")
    p.add_argument("--questionnaires", default=None, help="study only: questionnaires CSV")
    p.add_argument("--devices", type=int, default=None, help="number of devices (default all)")
    return p


def _stage_help(stage: str, preset: str) -> str:
    """What ``train.py STAGE --help`` prints: the stage, the options it reads and the config keys
    of the sections it reads with their values under ``preset``."""
    from mjxcoach import config as config_lib
    from mjxcoach import pipeline

    flags = ["--preset P", "--set KEY=VALUE", "--run-dir DIR", "--resume", "--devices N"]
    if stage in pipeline.FROM_CHECKPOINT:
        flags.insert(4, "--from-checkpoint")
    flags += [f"--{name} FILE" for name, (stages, _) in pipeline.DATA_OPTIONS.items()
              if stage in stages]
    lines = [f"usage: train.py {stage} " + " ".join(f"[{f}]" for f in flags), "",
             f"{stage}: {pipeline.STAGES[stage][1]}", ""]
    config = config_lib.get_config(preset)
    for section in pipeline.SECTIONS_READ[stage]:
        lines.append(f"config keys of {section} (--set {section}.KEY=VALUE; "
                     f"values of the {preset} preset):")
        for key, value in config_lib.flat_items(config[section], section + "."):
            lines.append(f"  {key} = {value!r}")
        lines.append("")
    lines.append("`python train.py --help` for every stage and option")
    return "\n".join(lines)


def _fail(message: str) -> None:
    print(f"train.py: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    parser.error = _fail  # one-line errors, exit code 2
    args = parser.parse_args(argv)
    if args.stage is not None and args.stage not in STAGE_CHOICES:
        _fail(f"unknown stage {args.stage!r}; choose one of {', '.join(STAGE_CHOICES)}")

    from mjxcoach import config as config_lib
    from mjxcoach import pipeline
    from mjxcoach.io.rundir import RunDirError, fresh_run_path

    if args.help:
        if args.stage in (None, "all"):
            parser.print_help()
            return 0
        try:
            print(_stage_help(args.stage, args.preset))
        except config_lib.InputError as e:
            _fail(str(e))
        return 0
    args.stage = args.stage or "all"

    options = pipeline.StageOptions(
        resume=args.resume, from_checkpoint=args.from_checkpoint, data=args.data,
        questionnaires=args.questionnaires, devices=args.devices,
    )
    try:
        pipeline.check_options(args.stage, options)
        config = config_lib.get_config(args.preset, args.overrides)
    except config_lib.InputError as e:
        _fail(str(e))

    if args.run_dir is None:
        default = pathlib.Path("runs") / f"{args.stage}-{args.preset}"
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
    except (RunDirError, pipeline.StageNotReady, config_lib.InputError, FileNotFoundError) as e:
        _fail(str(e))
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished work is kept in {path}. "
              f"Continue with: python train.py {args.stage} --resume --run-dir {path}",
              file=sys.stderr)
        return 130
    print(f"done: {path / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
