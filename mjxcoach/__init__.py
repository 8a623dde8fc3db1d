"""mjxcoach: robot coaches in JAX (Play-to-Coach air hockey, RUBI apprenticeship learning).

Subpackages, in data-flow order: :mod:`mjxcoach.sim` (the MJX table and its brax env),
:mod:`mjxcoach.rl` (ATACOM + PPO experts), :mod:`mjxcoach.skills` (VQ-VAE skill discovery),
:mod:`mjxcoach.teach` (ZPDES, learners, studies, statistics), and beside them
:mod:`mjxcoach.imitation` (RUBI apprenticeship learning); :mod:`mjxcoach.io` (run directories,
checkpoints, figures) and :mod:`mjxcoach.artifacts` (the shipped expert population and skill
library, and where a stage finds them). Each subpackage exports its public functions by name
(``from mjxcoach.teach import make_study``), imported on first use; its ``__init__.pyi`` lists
the same names for editors and type checkers. ``import mjxcoach`` imports none of them (nor
JAX): ``mjxcoach.teach`` is imported when first used.
"""

import importlib

__version__ = "0.1.0"
# the subpackages and modules of the public API, each imported on first attribute access
__all__ = ["__version__", "artifacts", "config", "imitation", "io", "rl", "sharding", "sim",
           "skills", "teach"]


def __getattr__(name: str):
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def lazy_exports(package: str, names: dict[str, str]) -> tuple:
    """``(__getattr__, __dir__)`` for a package that exports ``names`` and imports each module
    on first use (PEP 562), so that importing a package's config stays cheap. ``names`` maps an
    exported name to its module relative to ``package`` (``"study"``), or to ``"module:attr"``
    where the export is named differently (``"fit_direct": "logistic:fit"``)."""

    def __getattr__(name):
        if name in names:
            module, _, attr = names[name].partition(":")
            return getattr(importlib.import_module(f"{package}.{module}"), attr or name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(names)

    return __getattr__, __dir__
