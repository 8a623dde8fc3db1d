"""The notebooks' shared parts, and their executed pages under ``docs/notebooks/``.

Every notebook starts with the same install cell and carries an "Open in Colab" badge, both made
from one constant: the repository's address, ``Repository`` in ``pyproject.toml``'s
``[project.urls]``. The install cell uses the clone the notebook sits in, else an installed
mjxcoach, else clones ``REPO_URL`` and installs it (Colab). ``sync`` writes the cell and the
badge into every notebook and the badges into the README (run it after changing the address);
``render`` executes notebooks at their full sizes in a fresh kernel outside the clone and writes
each as a markdown page with its figures (``docs/notebooks/NAME.md`` and
``docs/notebooks/NAME/``), which the repository's page shows where the notebooks themselves keep
no outputs::

    python scripts/notebooks.py sync
    python scripts/notebooks.py render [01_sim ...]

``tests/test_notebooks.py`` checks that the notebooks are what ``sync`` writes and renders each
executed notebook with :func:`render_markdown`.
"""

import argparse
import base64
import os
import pathlib
import re
import sys
import tempfile
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
PAGES = ROOT / "docs" / "notebooks"
COLAB = "https://colab.research.google.com"
BADGE = re.compile(r"^\[!\[Open in Colab\]\(.*\n?", re.M)
MARK = "# Install."  # the install cell starts with this line


def repo_url() -> str:
    """The repository's address: ``[project.urls] Repository`` in ``pyproject.toml``."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return project["urls"]["Repository"].rstrip("/")


def install_cell(url: str) -> str:
    return f'''\
{MARK} Inside a clone of the repository, the clone's package is imported; elsewhere an
# installed mjxcoach (`pip install mjxcoach`); with neither (Colab), the repository at REPO_URL
# is cloned and installed (REPO_URL: pyproject.toml's [project.urls] Repository).
import importlib.util
import pathlib
import subprocess
import sys

REPO_URL = "{url}"

here = pathlib.Path.cwd().resolve()
clone = next((p for p in (here, *here.parents) if (p / "mjxcoach" / "__init__.py").exists()), None)
if clone is None and importlib.util.find_spec("mjxcoach") is None:
    if not pathlib.Path("mjxcoach", ".git").exists():
        subprocess.run(["git", "clone", "-q", "--depth", "1", REPO_URL, "mjxcoach"], check=True)
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "-e", "mjxcoach"], check=True)
    clone = pathlib.Path("mjxcoach").resolve()
if clone is not None and str(clone) not in sys.path:
    sys.path.insert(0, str(clone))
import mjxcoach

print("mjxcoach", mjxcoach.__version__, "from", pathlib.Path(mjxcoach.__file__).parent)'''


def badge(url: str, name: str) -> str:
    """The "Open in Colab" badge of notebook ``name`` (a GitHub address is required)."""
    path = url.split("://", 1)[-1].removeprefix("github.com/")
    return (f"[![Open in Colab]({COLAB}/assets/colab-badge.svg)]"
            f"({COLAB}/github/{path}/blob/main/notebooks/{name})")


def synced(nb, name: str, url: str):
    """``nb`` with the install cell and badge for ``url`` (the first code cell is the install
    cell, the first markdown cell's title line is followed by the badge)."""
    import nbformat

    title = next(c for c in nb.cells if c.cell_type == "markdown")
    lines = BADGE.sub("", title.source).split("\n")
    title.source = "\n".join([lines[0], "", badge(url, name), *lines[1:]]).replace(
        "\n\n\n", "\n\n")
    code = [c for c in nb.cells if c.cell_type == "code"]
    if code and code[0].source.startswith(MARK):
        code[0].source = install_cell(url)
    else:
        nb.cells.insert(nb.cells.index(title) + 1, nbformat.v4.new_code_cell(install_cell(url)))
    return nb


def sync(check: bool = False) -> list[str]:
    """Write the install cell and badge into every notebook, and the badges into the README's
    list of notebooks; with ``check``, write nothing. Returns the names of the files that
    differed."""
    import nbformat

    url, stale = repo_url(), []
    readme = ROOT / "README.md"
    text = readme.read_text()
    new = re.sub(r"\[!\[Open in Colab\]\([^)]*\)\]\([^)]*/notebooks/([\w.-]+\.ipynb)\)",
                 lambda m: badge(url, m.group(1)), text)
    if new != text:
        stale.append(readme.name)
        if not check:
            readme.write_text(new)
    for path in sorted(NOTEBOOKS.glob("*.ipynb")):
        text = path.read_text()
        nb = synced(nbformat.reads(text, as_version=4), path.name, url)
        new = nbformat.writes(nb) + "\n"
        if new != text:
            stale.append(path.name)
            if not check:
                path.write_text(new)
    return stale


def _output_markdown(output, folder: pathlib.Path, stem: str) -> str:
    data = output.get("data", {})
    for mime, ext in (("image/png", "png"), ("image/gif", "gif"), ("image/jpeg", "jpg")):
        if mime in data:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f"{stem}.{ext}").write_bytes(base64.b64decode(data[mime]))
            return f"![{stem}]({folder.name}/{stem}.{ext})"
    if output.get("output_type") == "stream":
        if output.get("name") == "stderr":  # warnings and progress bars
            return ""
        text = output["text"]
    elif "text/markdown" in data:
        return data["text/markdown"]
    elif "text/html" in data and "<table" in data["text/html"]:
        return data["text/html"]
    elif "text/plain" in data:
        text = data["text/plain"]
    else:
        return ""
    return "```text\n" + text.rstrip("\n") + "\n```" if text.strip() else ""


def render_markdown(nb, name: str, out: pathlib.Path) -> pathlib.Path:
    """Write executed notebook ``nb`` as ``out/NAME.md`` with its images in ``out/NAME/``;
    returns the page."""
    stem = pathlib.Path(name).stem
    folder = out / stem
    parts = [f"<!-- executed and written by `python scripts/notebooks.py render {stem}` "
             f"from notebooks/{name} -->"]
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "markdown":
            parts.append(BADGE.sub("", cell.source).strip())
        elif cell.cell_type == "code" and not cell.source.startswith(MARK):
            parts.append("```python\n" + cell.source.rstrip("\n") + "\n```")
            for j, output in enumerate(cell.get("outputs", [])):
                if output.get("output_type") == "error":
                    raise RuntimeError(f"{name}: cell {i} raised {output['ename']}")
                text = _output_markdown(output, folder, f"cell{i:02d}_{j}")
                if text:
                    parts.append(text)
    page = out / f"{stem}.md"
    out.mkdir(parents=True, exist_ok=True)
    page.write_text(tidy("\n\n".join(p for p in parts if p) + "\n"))
    return page


def tidy(page: str) -> str:
    """A page as the repository shows it: pandas' ``<style>`` blocks (which a markdown page
    would print as text) dropped, runs of blank lines made one."""
    page = re.sub(r"<style[^>]*>.*?</style>\n?", "", page, flags=re.S)
    return re.sub(r"\n{3,}", "\n\n", page)


def execute(path: pathlib.Path, env: dict[str, str] | None = None):
    """Run notebook ``path`` top to bottom in a fresh kernel whose working folder is outside the
    clone (as a copy of it would be), with this checkout importable."""
    import nbformat
    from nbclient import NotebookClient

    os.environ.update(env or {})
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    nb = nbformat.read(path, as_version=4)
    with tempfile.TemporaryDirectory(prefix="mjxcoach-notebook-") as cwd:
        NotebookClient(nb, timeout=3600, kernel_name="python3",
                       resources={"metadata": {"path": cwd}}).execute()
    return nb


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("sync", help="write the install cell and the Colab badge into every notebook")
    render = sub.add_parser("render", help="execute notebooks and write docs/notebooks/")
    render.add_argument("names", nargs="*", help="notebook names (default: all)")
    args = parser.parse_args(argv)
    if args.command == "sync":
        print("\n".join(f"wrote {name}" for name in sync()) or "notebooks up to date")
        return 0
    paths = sorted(NOTEBOOKS.glob("*.ipynb"))
    if args.names:
        paths = [p for p in paths if p.stem in args.names or p.name in args.names]
    for path in paths:
        nb = execute(path)
        folder = PAGES / path.stem
        for old in folder.glob("*") if folder.exists() else ():
            old.unlink()
        print("wrote", render_markdown(nb, path.name, PAGES).relative_to(ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main())
