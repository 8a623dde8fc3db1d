"""mjxcoach: robot coaches in JAX (Play-to-Coach air hockey, RUBI apprenticeship learning).

Subpackages, in data-flow order: :mod:`mjxcoach.sim` (the MJX table and its brax env),
:mod:`mjxcoach.rl` (ATACOM + PPO experts), :mod:`mjxcoach.skills` (VQ-VAE skill discovery),
:mod:`mjxcoach.teach` (ZPDES, learners, studies, statistics), and beside them
:mod:`mjxcoach.imitation` (RUBI apprenticeship learning); :mod:`mjxcoach.io` (run directories,
checkpoints, shipped artifacts). Each exports its public functions by name
(``from mjxcoach.teach import make_study``), imported on first use.
"""

import importlib

__version__ = "0.1.0"


def lazy_exports(package: str, names: dict[str, str]):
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
