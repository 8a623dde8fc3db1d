"""Every notebook in notebooks/ runs top to bottom (on the quick settings) in a plain Jupyter
kernel, as a user runs it: copied out of the clone (the kernel's working folder is a temporary
one) with mjxcoach importable, and shows its figures inline, which its rendered page keeps: a
broken notebook, or one whose plots never appear, fails CI. Notebooks read
MJXCOACH_NOTEBOOK_TEST=1 to pick their smallest sizes."""

import importlib.util
import os
import pathlib
import re
import shutil
import sys

import jax
import nbformat
import pytest
from linkcheck import broken_links
from nbclient import NotebookClient

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
_spec = importlib.util.spec_from_file_location("notebooks_script",
                                               ROOT / "scripts" / "notebooks.py")
script = sys.modules["notebooks_script"] = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(script)
# a cell that draws: plt.show(), a GIF or PNG displayed, or a library plot function called
DRAWS = re.compile(r"plt\.show\(\)|display\(Image\(|\bplot_\w+\(|\bpower\.plot\(")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, monkeypatch, tmp_path):
    monkeypatch.setenv("MJXCOACH_NOTEBOOK_TEST", "1")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's own (inline) backend
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # the kernel shares the suite's persistent compilation cache (tests/conftest.py)
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", jax.config.jax_compilation_cache_dir)
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                       str(jax.config.jax_persistent_cache_min_compile_time_secs))
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES",
                       str(jax.config.jax_persistent_cache_min_entry_size_bytes))
    copy = tmp_path / "elsewhere" / path.name  # a notebook copied out of the repository
    copy.parent.mkdir()
    shutil.copy(path, copy)
    nb = nbformat.read(copy, as_version=4)
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(copy.parent)}})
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
    # the install cell found the package it was given, not a clone; cloned nothing
    install = next(c for c in nb.cells if c.cell_type == "code")
    assert install.source == script.install_cell(script.repo_url())
    assert f"from {ROOT / 'mjxcoach'}" in "".join(o.get("text", "") for o in install.outputs)
    assert not (copy.parent / "mjxcoach").exists()
    # the rendered page keeps every image the notebook showed, each one a file it links
    page = script.render_markdown(nb, path.name, tmp_path / "docs")
    text = page.read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(images) == sum(
        any(k.startswith("image/") for k in o.get("data", {}))
        for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert images and broken_links(text, page.parent) == []


def test_notebooks_carry_the_install_cell_and_badge_of_the_repository():
    """Every notebook starts with the install cell and the Colab badge made from pyproject's
    [project.urls] Repository (scripts/notebooks.py sync writes them), and has a rendered page
    under docs/notebooks/ whose images exist."""
    assert script.sync(check=True) == []
    url = script.repo_url()
    assert url.startswith("https://github.com/")
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        assert script.badge(url, path.name) in nb.cells[0].source
        assert nb.cells[1].source == script.install_cell(url)
        assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), path.name
        page = ROOT / "docs" / "notebooks" / f"{path.stem}.md"
        text = page.read_text()
        assert f"notebooks/{path.name}" in text and "![" in text, page
        assert broken_links(text, page.parent) == [], page
