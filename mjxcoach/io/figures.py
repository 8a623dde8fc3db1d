"""Figures, saved under ``figures/``.

The backend is the caller's: a notebook shows figures inline, and the command line
(:mod:`mjxcoach.cli`) picks Agg, so a run needs no display."""

from __future__ import annotations

import os
import pathlib
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt

if TYPE_CHECKING:  # for annotations only
    from matplotlib.figure import Figure


def save_figure(fig: Figure, path: os.PathLike, dpi: int = 120) -> pathlib.Path:
    """Save a matplotlib figure to ``path`` (folders made), close it, return the path."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path
