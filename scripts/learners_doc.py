"""Write the generated parts of ``docs/learners.md`` from the committed
``benchmarks/results/learners_paper/`` rows: between its ``<!-- recovery -->`` marks what the
recovery found (``model_recovery.csv``: how often the held-out likelihood picks the true theory;
``recovery.csv``: which fields are identifiable), and between its ``<!-- tables -->`` marks per
learner field its default, its source, the study's decomposition effect with the median moved
down and up (``sensitivity.csv``) and its recovery r from strikes and from outcomes.

    python scripts/learners_doc.py            # rewrite the tables
    python scripts/learners_doc.py --check    # exit 1 if the doc is not what this writes
"""

import argparse
import pathlib
import sys
import textwrap

import pandas as pd

from mjxcoach.teach.config import THEORIES, default_config

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "learners.md"
ROWS = ROOT / "benchmarks" / "results" / "learners_paper"
MARKS = ("<!-- tables -->", "<!-- /tables -->")
RECOVERY_MARKS = ("<!-- recovery -->", "<!-- /recovery -->")
NEWELL = "Newell & Rosenbloom 1981: power-law exponents of practice 0.2-0.6"
# where each default comes from: a published figure, or "assumed" (its sensitivity row says
# how much the study's answer depends on it)
SOURCES = {
    "motor_noise": "assumed (practised aimed strikes: a few degrees)",
    "speed_noise": "assumed (speed matters little for a goal reached well in time)",
    "learning_rate": "assumed",
    "generalisation": "assumed",
    "trust": "assumed (participants are told the robot will teach them)",
    "trust_gain": "assumed; direction from Hancock et al. 2011 (robot performance is the "
                  "strongest factor of trust in robots)",
    "trust_loss": "assumed; direction as trust_gain",
    "imitation": "assumed",
    "exploration": "assumed",
    "frustration": "assumed",
    "fatigue": "assumed",
    "naivety": "assumed (novices send the puck back the way it came)",
    "bias": "assumed",
    "preferred_speed": "assumed",
    "miss": "assumed (novices intercept most serves at 0.5-0.85 m/s)",
    "copying": "assumed, broad (spread 1 in logit units): what the fit estimates",
    "reading_noise": "assumed (about 2 degrees reading an arrow off a screen)",
    "angle_sd": "assumed: a non-dominant-hand novice who aims right scores about half of "
                "the first rounds (+-0.3 rad scores on the mid-table goal)",
    "angle_sd_floor": "assumed (practised aimed strikes: a few degrees)",
    "speed_sd": "assumed",
    "speed_sd_floor": "assumed",
    "practice_rate": NEWELL,
    "transfer": "assumed; specificity of practice (Proteau 1992) says below 1",
    "value_rate": "assumed",
}


def tables() -> str:
    sens = pd.read_csv(ROWS / "sensitivity.csv")
    rec = pd.read_csv(ROWS / "recovery.csv")
    config = default_config()
    out = []
    for theory, fields in THEORIES.items():
        s, r = sens[sens.theory == theory], rec[rec.theory == theory]
        base = s[s.parameter == "-"].iloc[0]
        out += ["", f"**{theory}** (at the defaults: decomposition effect "
                f"{base['decomposition']:+.3f} [{base['decomposition_lo']:+.3f}, "
                f"{base['decomposition_hi']:+.3f}], success {base['success']:.2f}; "
                f"{int(base['replications'])} studies each)", "",
                "| field | (median, spread) | source | median down: effect | median up: effect "
                "| r, strikes | r, outcomes |", "|---|---|---|---|---|---|---|"]
        for name in fields:
            lo = s[(s.parameter == name) & (s.direction == -1)].iloc[0]
            hi = s[(s.parameter == name) & (s.direction == 1)].iloc[0]
            rs = r[(r.parameter == name) & (r.data == "strikes")].iloc[0]
            ro = r[(r.parameter == name) & (r.data == "outcomes")].iloc[0]
            mark = lambda row: f"**{row['r']:.2f}**" if row["identifiable"] else f"{row['r']:.2f}"
            out.append(f"| `{name}` | {tuple(config.learner[theory][name])} | {SOURCES[name]} | "
                       f"{lo['median']:.3g}: {lo['decomposition']:+.3f} | "
                       f"{hi['median']:.3g}: {hi['decomposition']:+.3f} | {mark(rs)} | "
                       f"{mark(ro)} |")
    return "\n".join(out) + "\n"


def recovery() -> str:
    """The two paragraphs of what the recovery found, with strikes and from outcomes alone."""
    models = pd.read_csv(ROWS / "model_recovery.csv")
    rec = pd.read_csv(ROWS / "recovery.csv")
    names = lambda rows: ", ".join(f"`{p}`" for p in rows["parameter"])  # noqa: E731

    def picks(data):
        right = models[(models.data == data) & (models.true_theory == models.chosen_theory)]
        return " and ".join(f"{row.share:.0%} of {row.true_theory}" for row in right.itertuples()
                            ).replace("%", " %") + " participants"

    strikes, outcomes = rec[rec.data == "strikes"], rec[rec.data == "outcomes"]
    yes = "; ".join(f"{t} {names(strikes[(strikes.theory == t) & strikes.identifiable])}"
                    for t in THEORIES)
    no = "; ".join(f"{t} {names(strikes[(strikes.theory == t) & ~strikes.identifiable])}"
                   for t in THEORIES)
    found = outcomes[outcomes.identifiable]
    best = "; ".join(
        f"{t} `{row.parameter}` {row.r:.2f}" for t in THEORIES
        for row in [outcomes[outcomes.theory == t].sort_values("r").iloc[-1]])
    outcome_fields = (f"identifiable: {names(found)}" if len(found) else
                      "no parameter of either theory reaches r = 0.8")
    paragraphs = [
        "**With strikes recorded** (as the browser coach records them), the held-out "
        f"log-likelihood picks the true theory for {picks('strikes')} "
        "([model_recovery.csv](../benchmarks/results/learners_paper/model_recovery.csv)). "
        f"Identifiable (r >= 0.8, bold in the tables below): {yes}. Not identified by one "
        f"person's rounds of the protocol: {no}; their fits stay near the prior, and a pilot "
        "says nothing about them.",
        f"**With outcomes alone** (successes and failures), {outcome_fields} (the best: "
        f"{best}), and the held-out log-likelihood picks the true theory for only "
        f"{picks('outcomes')}. The protocol's outcomes cannot tell the theories apart person "
        "by person: a pilot for fitting learner models must record strikes."]
    return "".join(textwrap.fill(p, 96, initial_indent="* ", subsequent_indent="  ",
                                 break_on_hyphens=False) + "\n" for p in paragraphs)


def _between(text: str, marks: tuple[str, str], body: str) -> str:
    head, rest = text.split(marks[0], 1)
    _, tail = rest.split(marks[1], 1)
    return head + marks[0] + "\n" + body + marks[1] + tail


def render(text: str) -> str:
    return _between(_between(text, RECOVERY_MARKS, recovery()), MARKS, tables())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    text = DOC.read_text()
    new = render(text)
    if args.check:
        sys.exit(0 if new == text else 1)
    DOC.write_text(new)


if __name__ == "__main__":
    main()
