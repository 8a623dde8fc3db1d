"""Parameter and model recovery of the learner theories on the paper's protocol
(``mjxcoach.teach.fit.recovery_tables``), written as ``recovery.csv`` and
``model_recovery.csv`` into ``--out``. ``train.py study --fit`` runs the same at the preset's
``teach.fit`` sizes; this script sets the sizes per data kind.

    python scripts/recovery.py --out DIR [--per-group 50] [--outcomes-per-group 50]
"""

import argparse
import json
import pathlib
import time

import jax

from mjxcoach import config as config_lib
from mjxcoach.skills.library import find_library
from mjxcoach.teach import fit
from mjxcoach.teach import report as teach_report


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--per-group", type=int, default=50)
    ap.add_argument("--outcomes-per-group", type=int, default=50)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    config = config_lib.get_config(args.preset, args.set)
    library, origin = find_library(config)
    where = teach_report.library_origin(origin)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.PRNGKey(config.seed)
    tables, timing = [], {}
    for strikes, n in ((True, args.per_group), (False, args.outcomes_per_group)):
        if n <= 0:
            continue
        t = time.time()
        tables.append(fit.recovery_tables(config, library, key, (strikes,), n))
        timing["strikes" if strikes else "outcomes"] = round(time.time() - t, 1)
        print(tables[-1][0].to_string(), tables[-1][1].to_string(), timing, flush=True)
    import pandas as pd
    pd.concat([t[0] for t in tables]).to_csv(out / "recovery.csv", index=False)
    pd.concat([t[1] for t in tables]).to_csv(out / "model_recovery.csv", index=False)
    (out / "figures").mkdir(exist_ok=True)
    fit.recovery_figure(pd.concat([t[0] for t in tables]), pd.concat([t[1] for t in tables]),
                        out / "figures" / "recovery.png")
    (out / "recovery.json").write_text(json.dumps({
        "library": where, "device": str(jax.devices()[0]), "seconds": timing,
        "settings": fit.settings_from_config(config.teach.fit)._asdict(),
        "per_group": {"strikes": args.per_group, "outcomes": args.outcomes_per_group}},
        indent=2))


if __name__ == "__main__":
    main()
