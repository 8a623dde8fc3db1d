"""The expert stage's report section (``python train.py expert``): where the population comes
from, the held-out evaluation table per expert, the training line and the figure links."""

from __future__ import annotations

import pathlib

from mjxcoach.sim.env import FAMILIES


def section(members, evals, records: list[dict], names: dict, figures: dict, training,
            updates: int | None, atacom: bool, curve: str | None = None) -> str:
    """The markdown section.

    ``evals``: per member, ``evaluate.summary``'s (main, details); ``records``: the training
    metrics (deduplicated); ``names``: member index -> name; ``figures``: name -> path;
    ``training``: the population's training record, None for the shipped population (then
    ``updates``, the PPO updates per expert, is None too); ``curve``: the sentence on the
    held-out curve during training, if there is one.
    """
    if training is None:
        source = "the shipped population `mjxcoach/checkpoints/experts/`"
    else:
        source = (f"trained here ({updates} PPO updates per "
                  f"expert, {training['wall_s']:.0f} s for the population)")
    lines = [
        f"Expert population: {source}; ATACOM {'on' if atacom else 'off'}. "
        "Success counts goals of the expert's own shot family on the held-out serves of the "
        "paper's distribution; \"any path\" counts every goal.",
        "",
        *eval_table(members, evals),
        "",
    ]
    if records:
        lines += [training_line(records, names), ""]
    if curve:
        lines += [curve, ""]
    lines += [f"![{k}](figures/{pathlib.Path(p).name})" for k, p in figures.items()]
    if training is not None:
        lines += ["", "The population is in [experts/](experts/) (copy it to "
                  "`mjxcoach/checkpoints/experts/` to ship it)."]
    return "\n".join(lines)


def eval_table(members, evals) -> list[str]:
    """One row per expert: its held-out success, paths, violations, hits, time to goal."""
    lines = [
        "| expert | held-out serves | success rate | any path | direct / bank left / bank "
        "right | max violation | violation rate | hit rate | mean time to goal |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m, (e, d) in zip(members, evals):
        ttg = e["mean_time_to_goal_s"]
        shares = " / ".join(f"{d['family_share'][f]:.0%}" for f in FAMILIES)
        lines.append(
            f"| {m.family} | {e['n_serves']} | {e['success_rate']:.1%} | {d['goal_rate']:.1%} "
            f"| {shares} | {e['max_violation']:.4f} | {d['violation_rate']:.1%} | "
            f"{d['hit_rate']:.1%} | {'n/a' if ttg is None else f'{ttg:.2f} s'} |")
    return lines


def training_line(records: list[dict], names: dict) -> str:
    """Env steps per expert, each member's success at its last update, the env steps/s."""
    last = {}
    for r in records:
        last[r.get("seed", 0)] = r
    steps = int(max(r["env_steps"] for r in last.values()))
    return (f"Training: {steps} env steps per expert; last update's success per member: "
            + ", ".join(f"{names.get(s, s)} "
                        f"{r['success_rate']:.0%}" for s, r in sorted(last.items()))
            + f"; {records[-1]['steps_per_s']:.0f} env steps/s (all members).")
