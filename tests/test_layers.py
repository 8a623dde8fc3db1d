"""The house's layers (docs/architecture.md): every import of every module of the package, at
module level or inside a function, parsed from the source, goes to a layer the importing one may
import; a stage module imports no other stage."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "mjxcoach"

# layer -> the layers its modules may import (docs/architecture.md, "The rule of each folder");
# a module may always import its own layer
MAY_IMPORT = {
    "config": set(),
    "io": {"config"},
    "artifacts": {"config", "io"},
    "sharding": {"config"},
    "sim": {"config", "io", "sharding"},
    "rl": {"config", "io", "sharding", "sim", "artifacts"},
    "skills": {"config", "io", "sharding", "sim", "rl", "artifacts"},
    "teach": {"config", "io", "sharding", "sim", "skills", "artifacts"},
    "coach": {"config", "io", "sharding", "sim", "skills", "artifacts", "teach"},
    "imitation": {"config", "io", "sharding"},
}
# the top: stage order and the command line import any layer (the pipeline not the CLI)
LAYERS = ("config", "io", "artifacts", "sharding", "sim", "rl", "skills", "teach", "coach",
          "imitation", "stage")
MAY_IMPORT["pipeline"] = set(LAYERS)
MAY_IMPORT["cli"] = set(LAYERS) | {"pipeline"}
# a section config that validates with its package's geometry: ``sim.mjcf`` imports only
# NumPy and the config layer (checked below), so reading the config stays cheap
EXCEPTIONS = {("mjxcoach.sim.config", "mjxcoach.sim.mjcf")}
# the stage modules the pipeline runs: each also may import its own package's layer
STAGE_OF = {"mjxcoach.sim.stage": "sim", "mjxcoach.rl.stage": "rl",
            "mjxcoach.skills.stage": "skills", "mjxcoach.teach.stage": "teach",
            "mjxcoach.imitation.stage": "imitation"}


def layer(module: str) -> str:
    """The layer of a module (dotted name) of the package."""
    parts = module.split(".")
    if module in STAGE_OF:
        return "stage"
    if module == "mjxcoach" or parts[-1] == "config":  # the config tree and its sections
        return "config"
    if len(parts) >= 3 and parts[1:3] == ["teach", "coach"]:
        return "coach"
    return {"io": "io", "artifacts": "artifacts", "sharding": "sharding", "sim": "sim",
            "rl": "rl", "skills": "skills", "teach": "teach", "imitation": "imitation",
            "pipeline": "pipeline", "cli": "cli"}[parts[1]]


def modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = modules()


def imports(module: str, path: pathlib.Path) -> list[tuple[int, str]]:
    """(line, module imported) of every import of the package's modules in ``path``, wherever
    it stands (module level, a function, a try block); ``from pkg import name`` is the module
    ``pkg.name`` where that is one, else ``pkg``."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("mjxcoach")]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package of this module
                up = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            if not base.startswith("mjxcoach"):
                continue
            for alias in node.names:
                name = f"{base}.{alias.name}"
                out.append((node.lineno, name if name in MODULES else base))
    return out


def violations() -> list[str]:
    found = []
    for module, path in MODULES.items():
        where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
        ours = layer(module)
        allowed = {ours} | MAY_IMPORT.get(ours, set())
        if ours == "stage":
            allowed = {STAGE_OF[module]} | MAY_IMPORT[STAGE_OF[module]] | {"artifacts"}
        for line, target in imports(module, path):
            if (module, target) in EXCEPTIONS:
                continue
            theirs = layer(target)
            if ours == "stage" and theirs == "stage" and target != module:
                found.append(f"{where}:{line}: stage {module} imports the "
                             f"stage {target}")
            elif theirs not in allowed and not (ours == "stage" and theirs == "stage"):
                found.append(f"{where}:{line}: {module} ({ours}) imports "
                             f"{target} ({theirs})")
    return found


def test_every_import_goes_to_a_layer_its_module_may_import():
    assert violations() == []
    for _, target in EXCEPTIONS:  # an exception's module imports nothing above the config
        assert {layer(t) for _, t in imports(target, MODULES[target])} <= {"config"}


def test_the_checker_sees_imports_inside_functions_and_names_them(tmp_path, monkeypatch):
    """The oracle's own check: a lower layer importing a higher one inside a function, the
    artifacts module importing a stage package's module, and a stage importing another stage
    are each found, with their line."""
    source = {
        "mjxcoach.io.figures": "def f():\n    from mjxcoach.teach import study\n",
        "mjxcoach.artifacts": "import json\n\ndef g():\n    from mjxcoach.rl import population\n",
        "mjxcoach.rl.stage": "from mjxcoach.skills import stage as other\n",
    }
    fake = {}
    for module, text in source.items():
        path = tmp_path / (module.replace(".", "_") + ".py")
        path.write_text(text)
        fake[module] = path
    fake.update({m: p for m, p in MODULES.items() if m not in fake and m in (
        "mjxcoach.teach.study", "mjxcoach.rl.population", "mjxcoach.skills.stage")})
    monkeypatch.setattr(__import__(__name__), "MODULES", fake)
    found = violations()
    assert any("io_figures.py:2: mjxcoach.io.figures (io) imports mjxcoach.teach.study (teach)"
               in f for f in found), found
    assert any("artifacts.py:4: mjxcoach.artifacts (artifacts) imports "
               "mjxcoach.rl.population (rl)" in f for f in found), found
    assert any("stage mjxcoach.rl.stage imports the stage mjxcoach.skills.stage" in f
               for f in found), found


@pytest.mark.parametrize("module, expected", [
    ("mjxcoach.rl.config", "config"), ("mjxcoach.teach.coach.server", "coach"),
    ("mjxcoach.teach.stage", "stage"), ("mjxcoach.sim.analytic", "sim"), ("mjxcoach", "config"),
])
def test_layer_names(module, expected):
    assert layer(module) == expected
