"""Rerun the search that found the ``fitted_to_paper`` strategy population
(``mjxcoach.teach.config.NAMED``; ``mjxcoach.teach.calibration`` says how it searches), then
check it against the default population on fresh replications.

A population fitted to the paper's own eta^2 is no evidence for the learner model when compared
with the paper; this script shows what the strategy learner needs to reproduce those effect
sizes. The last run's output is ``scripts/fit_to_paper.json``.

    python scripts/fit_to_paper.py --out scripts/fit_to_paper.json
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxcoach.artifacts import shipped
from mjxcoach.config import get_config
from mjxcoach.io.rundir import atomic_write_text, json_text
from mjxcoach.skills import library as library_lib
from mjxcoach.teach import learners
from mjxcoach.teach.calibration import (
    PAPER_ETA2,
    PAPER_GRID,
    candidates_from,
    grid,
    make_estimate,
    medians_of,
    search,
)


def main(argv=None) -> dict:
    """Rerun the ``fitted_to_paper`` search on the quick config's synthetic library, then check
    the default population against the best on ``--check`` fresh replications (other keys), on
    the synthetic and the shipped library; print and optionally write the figures as JSON."""
    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("--replications", type=int, default=150, help="per candidate, the search")
    ap.add_argument("--check", type=int, default=500, help="fresh replications, the check")
    ap.add_argument("--out", default=None, help="write the results as JSON to this file")
    args = ap.parse_args(argv)
    config = get_config("quick")
    synthetic = library_lib.synthetic_library(
        config.sim, config.teach.library.num_synthetic, jax.random.PRNGKey(config.seed + 1),
        config.teach.library.bank_fraction)
    base = learners.population_from_config(config.teach.learner.strategy)
    candidates = grid(base, **PAPER_GRID)
    t0 = time.perf_counter()
    result = search(make_estimate(config, synthetic), jax.random.PRNGKey(3), candidates,
                    args.replications, reference=base, prior_weight=1e-3)
    best = medians_of(candidates, result.best, PAPER_GRID)
    print(f"search ({len(result.loss)} candidates x {args.replications} replications, "
          f"{time.perf_counter() - t0:.0f} s): best {best}, "
          f"eta^2 {np.round(result.expected.eta2[result.best], 3).tolist()}")
    out = {"search": {"grid": PAPER_GRID, "replications": args.replications, "best": best,
                      "eta2": result.expected.eta2[result.best].tolist(),
                      "loss": float(result.loss[result.best])},
           "paper_eta2": PAPER_ETA2.tolist(), "check": {}}
    pair = candidates_from(base, 2, {k: jnp.asarray([float(getattr(base.median, k)), v])
                                for k, v in best.items()})
    libraries = {"synthetic": synthetic}
    if shipped("skills/skills.json").exists():
        libraries["shipped"] = library_lib.load_json(shipped("skills/skills.json"))
    for name, library in libraries.items():
        e = make_estimate(config, library, chunk=2)(jax.random.PRNGKey(7), pair, args.check)
        for i, who in enumerate(("default", "fitted_to_paper")):
            row = {f: np.round(np.asarray(getattr(e, f)[i]), 4).tolist()
                   for f in ("eta2", "eta2_sem", "cohens_d", "power", "improvement",
                             "mastered")}
            out["check"][f"{name}/{who}"] = row
            print(f"{name:>9} {who:<16} eta^2 {row['eta2']} d {row['cohens_d']} "
                  f"power {row['power']} mastered {row['mastered']}")
    out["check_replications"] = args.check
    if args.out:
        path = pathlib.Path(args.out)
        atomic_write_text(path, json_text(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
