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


# ------------------------------------------------ the config's hand-offs from teach to below

LAYER_OF_FILE = {str(path): layer(module) for module, path in MODULES.items()}
BELOW_TEACH = MAY_IMPORT["teach"] - {"config"}  # the packages teach hands work down to
FILES_BELOW_TEACH = {f for f, layer_ in LAYER_OF_FILE.items() if layer_ in BELOW_TEACH}


def _config_forms():
    """The types the config travels in: the config tree and its sections, and the table the
    simulator reads from its ``sim`` section (``sim.analytic.TableSpec``)."""
    import ml_collections

    from mjxcoach.sim import analytic
    return (ml_collections.ConfigDict, analytic.TableSpec)


def _carries(value, forms, depth=2) -> bool:
    if isinstance(value, forms):
        return True
    if depth and isinstance(value, (tuple, list)):
        return any(_carries(v, forms, depth - 1) for v in value)
    if depth and isinstance(value, dict):
        return any(_carries(v, forms, depth - 1) for v in value.values())
    return False


def handoffs(fn) -> list[str]:
    """Run ``fn()`` and list each time the config passes from teach to a layer below and back:
    a call from a frame of the teach layer into a frame of a layer below it (``sim``,
    ``skills``, ``io``, ``sharding``, ``artifacts``) whose arguments carry the config, that is
    the config tree or one of its sections, or the ``TableSpec`` the simulator makes of the
    ``sim`` section (the config's table in the simulator's form), also inside a tuple, list or
    dict argument. The config tree's own modules, which define and check it, are where it
    comes from, not a layer it is handed down to. A call made through JAX (``vmap``, ``jit``,
    ``lax.scan`` bodies) counts as made by the package's frame that handed the function to
    JAX. A lower layer's object built once from the config (the ``AirHockeyEnv``, the
    ``RoundModel``) and then asked with a round's data is not the config: building it is the
    pass. Each entry reads ``caller -> callee (argument)``."""
    import sys

    forms = _config_forms()
    found = []

    def ours(frame):  # the nearest frame of the package's files, and its layer
        while frame is not None and frame.f_code.co_filename not in LAYER_OF_FILE:
            frame = frame.f_back
        return frame, LAYER_OF_FILE.get(frame.f_code.co_filename) if frame else None

    def trace(frame, event, _):  # called at each Python call; None: no line events
        if frame.f_code.co_filename not in FILES_BELOW_TEACH:
            return
        caller, caller_layer = ours(frame.f_back)
        if caller_layer != "teach":
            return
        code = frame.f_code
        count = (code.co_argcount + code.co_kwonlyargcount + bool(code.co_flags & 4)
                 + bool(code.co_flags & 8))
        for name in code.co_varnames[:count]:
            if _carries(frame.f_locals.get(name), forms):
                found.append(f"{pathlib.Path(caller.f_code.co_filename).name}:"
                             f"{caller.f_code.co_name} -> "
                             f"{pathlib.Path(code.co_filename).name}:{code.co_name} ({name})")
                break

    previous = sys.gettrace()
    sys.settrace(trace)
    try:
        fn()
    finally:
        sys.settrace(previous)
    return found


@pytest.mark.slow  # tracing every Python call of a study's trace (about 10 s)
def test_make_study_hands_the_config_below_teach_at_most_twice():
    """Building the default config's study with ``make_study`` and tracing it once
    (``jax.eval_shape``), the config goes from teach to a layer below and back at most twice:
    teach reads the table once into the round model (``sim.analytic.RoundModel``) that the
    study and its learner ask about serves and strikes, instead of handing the table to the
    simulator for every question."""
    import jax

    from mjxcoach.config import get_config
    from mjxcoach.skills.library import synthetic_library
    from mjxcoach.teach import study

    config = get_config()
    library = synthetic_library(config.sim, 4)
    found = handoffs(lambda: jax.eval_shape(study.make_study(config, library),
                                            jax.random.key(0)))
    assert len(found) <= 2, found


def test_the_handoff_count_sees_calls_through_jax():
    """The oracle's own check: a function compiled as if it were in ``teach/study.py`` that
    reads the table from the config once, then hands the table to the simulator directly and
    through ``jax.vmap``, is found three times, naming each callee and argument; the same
    calls from a test's frame are not teach's."""
    import jax
    import jax.numpy as jnp

    from mjxcoach.config import get_config
    from mjxcoach.sim import analytic

    source = ("def planted(analytic, jax, jnp, config):\n"
              "    spec = analytic.table_spec(config.sim)\n"
              "    analytic.serve_to_hit(spec, jnp.array([-1.0, 0.2]))\n"
              "    jax.vmap(analytic.serve_to_hit, (None, 0))(spec, jnp.array([[-1.0, 0.2]]))\n")
    space = {}
    exec(compile(source, str(PACKAGE / "teach" / "study.py"), "exec"), space)
    config = get_config()
    found = handoffs(lambda: space["planted"](analytic, jax, jnp, config))
    assert found == ["study.py:planted -> analytic.py:table_spec (sim_config)",
                     "study.py:planted -> analytic.py:serve_to_hit (spec)",
                     "study.py:planted -> analytic.py:serve_to_hit (spec)"], found
    assert handoffs(lambda: analytic.serve_to_hit(analytic.table_spec(config.sim),
                                                  jnp.array([-1.0, 0.2]))) == []
