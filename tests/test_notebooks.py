"""Every notebook in notebooks/ runs top to bottom (on the quick settings) in a plain Jupyter
kernel, as a user runs it, and shows its figures inline: a broken notebook, or one whose plots
never appear, fails CI. Notebooks read MJXCOACH_NOTEBOOK_TEST=1 to pick their smallest sizes."""

import os
import pathlib
import re

import jax
import nbformat
import pytest
from nbclient import NotebookClient

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
# a cell that draws: plt.show(), a GIF or PNG displayed, or a library plot function called
DRAWS = re.compile(r"plt\.show\(\)|display\(Image\(|\bplot_\w+\(|\bpower\.plot\(")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, monkeypatch):
    monkeypatch.setenv("MJXCOACH_NOTEBOOK_TEST", "1")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's own (inline) backend
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # the kernel shares the suite's persistent compilation cache (tests/conftest.py)
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", jax.config.jax_compilation_cache_dir)
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                       str(jax.config.jax_persistent_cache_min_compile_time_secs))
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES",
                       str(jax.config.jax_persistent_cache_min_entry_size_bytes))
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    drawing = [c for c in nb.cells if c.cell_type == "code" and DRAWS.search(c.source)]
    assert drawing, "a notebook without a figure"
    for cell in drawing:  # each drawing cell shows an image
        shown = [o for o in cell.outputs if o.get("output_type") in ("display_data",
                                                                      "execute_result")
                 and any(k.startswith("image/") for k in o.get("data", {}))]
        assert shown, f"no image shown by the cell:\n{cell.source[:300]}"
