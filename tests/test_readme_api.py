"""The README's "Python API" examples run as written (one namespace, in order)."""

import os
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _api_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_readme_python_api_examples_run(tmp_path, capsys):
    blocks = _api_blocks()
    assert len(blocks) >= 3
    os.chdir(tmp_path)  # an example that writes files writes them here
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, "README.md (Python API)", "exec"), namespace)  # noqa: S102
    out = capsys.readouterr().out
    # what the examples print is what their comments say
    assert f"(8, {namespace['env'].observation_size}) (8,)\n" in out
    anova = namespace["anova_2x2"](namespace["table"]["improvement"], namespace["table"]["group"])
    assert {"F", "p", "eta2", "difference", "cohens_d"} <= set(anova.columns)
    assert "decomposition" in out and out.endswith("(3, 5)\n")


DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
        *sorted((ROOT / "docs" / "notebooks").glob("*.md"))]


def test_the_readme_is_a_front_page_whose_links_and_figures_resolve():
    """The README stays a front page (at most 200 lines) that links every docs page and every
    notebook with its executed page and Colab badge; no link of the README or a docs page is
    broken, and no figure is drawn as a table row (an image on the line under a table)."""
    import importlib.util
    import sys

    sys.path.insert(0, str(ROOT / "tests"))
    from linkcheck import broken_links, images_in_tables

    spec = importlib.util.spec_from_file_location("nb_script", ROOT / "scripts" / "notebooks.py")
    notebooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(notebooks)  # the badges are made from pyproject's Repository
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert f"(docs/{page.name})" in readme, page.name
    for notebook in sorted((ROOT / "notebooks").glob("*.ipynb")):
        assert f"(notebooks/{notebook.name})" in readme, notebook.name
        assert f"(docs/notebooks/{notebook.stem}.md)" in readme, notebook.name
        assert notebooks.badge(notebooks.repo_url(), notebook.name) in readme, notebook.name
    for page in DOCS:
        text = page.read_text()
        assert broken_links(text, page.parent) == [], page
        assert images_in_tables(text) == [], page
        for src in re.findall(r'<img src="([^"]+)"', text):  # HTML images too
            assert (page.parent / src).is_file(), (page, src)


def test_the_docs_point_to_the_modules_that_exist():
    """Every ``mjxcoach.X.Y`` the README and the docs name is a module or an attribute of one
    (``mjxcoach.io`` holds run directories; the shipped artifacts are ``mjxcoach.artifacts``)."""
    import importlib

    names = set()
    for page in DOCS:
        names |= set(re.findall(r"`(mjxcoach(?:\.\w+)+)", page.read_text()))
    assert "mjxcoach.artifacts" in names
    for name in sorted(names):
        parts = name.split(".")
        for cut in range(len(parts), 0, -1):  # the longest importable prefix
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
                break
            except ImportError:
                continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)  # AttributeError names a stale reference
