"""Sensitivity of the simulated study to every learner parameter's default: each median moved
down and up one step (``mjxcoach.teach.difficulty.parameter_sensitivity``), the expected
decomposition effect and success of the study; ``docs/learners.md`` cites the table.

    python scripts/sensitivity.py --out FILE.csv [--preset paper] [--replications 50]
"""

import argparse

import jax
import pandas as pd

from mjxcoach import config as config_lib
from mjxcoach.skills.library import find_library
from mjxcoach.teach import difficulty


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--replications", type=int, default=50)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    config = config_lib.get_config(args.preset, args.set)
    library, _ = find_library(config)
    key = jax.random.PRNGKey(config.seed)
    tables = [difficulty.parameter_sensitivity(config, library, t, key, args.replications)
              for t in difficulty.NO_LEARNING]
    table = pd.concat(tables, ignore_index=True)
    table.to_csv(args.out, index=False, float_format="%.4g")
    print(table.to_string())


if __name__ == "__main__":
    main()
