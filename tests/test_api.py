"""The public API as tools see it: each subpackage's ``__init__.pyi`` lists exactly its lazy
exports (scripts/api_stubs.py writes them), a static completer (jedi) completes and signs every
exported name, ``py.typed`` ships, exported functions annotate their arguments, and importing
the packages imports no JAX."""

import importlib
import importlib.util
import inspect
import pathlib
import subprocess
import sys
import tomllib

import jedi
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("api_stubs", ROOT / "scripts" / "api_stubs.py")
stubs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(stubs)
PACKAGES = stubs.PACKAGES


def _complete(source: str) -> list:
    project = jedi.Project(ROOT, sys_path=[str(ROOT), *sys.path], smart_sys_path=False)
    lines = source.split("\n")
    return jedi.Script(source, path=ROOT / "example.py", project=project).complete(
        len(lines), len(lines[-1]))


@pytest.mark.parametrize("package", PACKAGES)
def test_the_stub_lists_exactly_the_lazy_exports(package):
    module = importlib.import_module(f"mjxcoach.{package}")
    assert stubs.path(package).read_text() == stubs.stub(package), (
        f"mjxcoach/{package}/__init__.pyi is stale: run `python scripts/api_stubs.py`")
    assert sorted(module.__all__) == sorted(module._NAMES) == sorted(dir(module))
    for name in module.__all__:  # each name the stub imports is what the package returns
        target, _, attr = module._NAMES[name].partition(":")
        origin = importlib.import_module(f"mjxcoach.{package}.{target}")
        assert getattr(module, name) is getattr(origin, attr or name)


def test_a_static_completer_completes_every_export():
    names = [c.name for c in _complete("from mjxcoach.teach import make_")]
    teach = importlib.import_module("mjxcoach.teach")
    assert sorted(names) == sorted(n for n in teach.__all__ if n.startswith("make_"))
    for package in PACKAGES:
        module = importlib.import_module(f"mjxcoach.{package}")
        completed = {c.name for c in _complete(f"from mjxcoach.{package} import ")}
        assert set(module.__all__) <= completed, (package, set(module.__all__) - completed)
    # and a renamed export signs as its function, with its parameters
    signature = jedi.Script("from mjxcoach.imitation import fit_direct\nfit_direct(",
                            path=ROOT / "example.py",
                            project=jedi.Project(ROOT, sys_path=[str(ROOT), *sys.path])
                            ).get_signatures(2, 11)
    assert [p.name for p in signature[0].params][:4] == ["x", "y", "sample_weight", "ridge"]
    top = {c.name for c in _complete("import mjxcoach\nmjxcoach.")}
    mjxcoach = importlib.import_module("mjxcoach")
    assert set(mjxcoach.__all__) <= top


def test_py_typed_and_the_stubs_are_package_data():
    import fnmatch

    assert (ROOT / "mjxcoach" / "py.typed").is_file()
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())[
        "tool"]["setuptools"]["package-data"]["mjxcoach"]
    for path in [ROOT / "mjxcoach" / "py.typed", *map(stubs.path, PACKAGES)]:
        relative = path.relative_to(ROOT / "mjxcoach").as_posix()
        assert any(fnmatch.fnmatch(relative, p) for p in patterns), relative


def test_the_top_package_names_its_api_and_imports_no_jax():
    code = ("import sys, mjxcoach\n"
            "import mjxcoach.sim, mjxcoach.rl, mjxcoach.skills, mjxcoach.teach\n"
            "import mjxcoach.imitation, mjxcoach.io\n"
            "assert 'jax' not in sys.modules, 'jax imported'\n"
            "print(sorted(mjxcoach.__all__))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    mjxcoach = importlib.import_module("mjxcoach")
    assert out.strip() == str(sorted(mjxcoach.__all__))
    for name in mjxcoach.__all__:  # each a module (imported on first use) or the version
        value = getattr(mjxcoach, name)
        assert inspect.ismodule(value) or name == "__version__", name


def _unannotated(package: str) -> list[str]:
    module = importlib.import_module(f"mjxcoach.{package}")
    out = []
    for name in module.__all__:
        obj = getattr(module, name)
        if inspect.isclass(obj):
            if "__init__" not in vars(obj):  # a NamedTuple, a dataclass: its fields annotated
                continue
            obj = obj.__init__
        elif not callable(obj):
            continue
        out += [f"{name}({p.name})" for p in inspect.signature(obj).parameters.values()
                if p.name != "self" and p.annotation is inspect.Parameter.empty]
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_exported_functions_annotate_their_arguments(package):
    assert _unannotated(package) == []
