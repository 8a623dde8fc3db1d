"""Input and output: run directories (``config.json``, ``metrics.jsonl``, ``figures/``,
``report.md``), orbax checkpoints, figures (where artifacts come from: ``mjxcoach.artifacts``).
"""

from mjxcoach import lazy_exports

_NAMES = {
    "RunDir": "rundir", "open_run_dir": "rundir", "read_jsonl": "rundir",
    "json_text": "rundir",
    "Checkpoints": "checkpoints", "save_pytree": "checkpoints", "load_pytree": "checkpoints",
    "save_figure": "figures",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = lazy_exports("mjxcoach.io", _NAMES)
