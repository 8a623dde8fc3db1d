"""Figures, saved under ``figures/``.

The backend is the caller's: a notebook shows figures inline, and the command line
(:mod:`mjxcoach.cli`) picks Agg, so a run needs no display."""

from __future__ import annotations

import contextlib
import os
import pathlib
import threading
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt

if TYPE_CHECKING:  # for annotations only
    from matplotlib.figure import Figure


def save_figure(fig: Figure, path: os.PathLike, dpi: int = 120) -> pathlib.Path:
    """Save a matplotlib figure to ``path`` (folders made), close it, return the path. A
    ``matplotlib.figure.Figure`` made without pyplot is not in pyplot's global state, so a
    thread beside pyplot's may save it."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    if fig.canvas.manager is not None:  # pyplot's
        plt.close(fig)
    return path


@contextlib.contextmanager
def beside(write: Callable[[], object]) -> Iterator[None]:
    """Run ``write()`` (figures that are report, not result: a GIF) in a thread while the
    ``with`` body runs; on leaving, wait for it and raise what it raised. Its files are
    written when the ``with`` block ends, also when the body fails. ``write`` must not use
    pyplot's global state (make its own ``matplotlib.figure.Figure``)."""
    failure: list[BaseException] = []

    def target():
        try:
            write()
        except BaseException as e:  # re-raised in the caller's thread
            failure.append(e)

    thread = threading.Thread(target=target, name="mjxcoach-figures", daemon=True)
    thread.start()
    try:
        yield
    finally:
        thread.join()
    if failure:
        raise failure[0]
