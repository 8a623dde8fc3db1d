"""The sim stage's report section (``python train.py sim``): its prose and outcome table,
composed from the values the stage computed (``sim.json``'s fields)."""

from __future__ import annotations


def section(c, result: dict) -> str:
    """The markdown section for the sim config ``c`` and the ``sim.json`` fields ``result``."""
    n, striker, env_sps = result["n_serves"], result["striker"], result["env_steps_per_s"]
    rate = f"{100 * result['success_rate']:.0f}%"
    ttg = result["mean_time_to_goal_s"]
    speed = "- | -" if env_sps is None else (
        f"{env_sps:,.0f} | {result['physics_steps_per_s']:,.0f}")
    return "\n".join([
        f"Served {n} pucks (|v_x| in {tuple(c.serve.speed_x)} m/s, v_y in {tuple(c.serve.vy)} "
        f"m/s) and repelled them with the scripted {striker} striker aimed at the goal.",
        "",
        "| serves | success | hit | mean time to goal | env steps/s | physics steps/s |",
        "|---|---|---|---|---|---|",
        f"| {n} | {rate} | {100 * result['hit_rate']:.0f}% | "
        f"{'-' if ttg is None else f'{ttg:.2f} s'} | {speed} ({result['device']}) |",
        "",
        "![table](figures/table.png)",
        "",
        "Rollout of the first serve: [figures/rollout.gif](figures/rollout.gif)",
    ])
