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
