"""Top-down pictures of the table (matplotlib, on the caller's backend) and rollout GIFs (PIL).

``render_state`` draws the table, rims, goal rectangle, puck, mallets (the coach's too) and arm
links; ``render_rollout_gif`` animates stacked states from a scan over env steps; ``draw_arrow``
is the serve / hitting-state arrow of the paper's Fig. 2 (blue serve, red hitting state).
"""

from __future__ import annotations

import io
import os
import pathlib

import numpy as np

from mjxcoach.sim import arm, mjcf

_TABLE = "#dfe9f3"
_RIM = "#34495e"


def draw_arrow(ax, xy, v, color, scale: float = 0.25, **kw):
    """Arrow from ``xy`` along velocity ``v`` (m/s), ``scale`` metres per m/s."""
    x, y = np.asarray(xy, float)[:2]
    vx, vy = np.asarray(v, float)[:2]
    return ax.annotate("", xy=(x + scale * vx, y + scale * vy), xytext=(x, y),
                       arrowprops=dict(arrowstyle="-|>", color=color, lw=2, **kw))


def draw_table(ax, sim):
    import matplotlib.patches as patches

    t = sim.table
    half_l, half_w = t.length / 2, t.width / 2
    ax.add_patch(patches.Rectangle((-half_l, -half_w), t.length, t.width, fc=_TABLE, ec=_RIM,
                                   lw=4, zorder=0))
    ax.plot([0, 0], [-half_w, half_w], color="#9fb3c8", lw=1, zorder=1)
    (gx, gy), (sx, sy) = sim.goal.center, sim.goal.size
    # the paper's Fig. 1: "the goal region ... bounded by the green box"
    ax.add_patch(patches.Rectangle((gx - sx / 2, gy - sy / 2), sx, sy, fc="#d5f5e3", ec="#1e8449",
                                   lw=1.5, alpha=0.9, zorder=1, label="goal"))
    ax.set_xlim(-half_l - 0.05, half_l + 0.05)
    ax.set_ylim(-half_w - 0.05, half_w + 0.05)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)
    ax.text(-half_l, half_w + 0.015, "learner", fontsize=8, va="bottom")
    ax.text(half_l, half_w + 0.015, "coach", fontsize=8, va="bottom", ha="right")


def render_state(sim, puck_xy, arm_q=None, hand_xy=None, ax=None):
    """Top-down picture of one state; returns the matplotlib Axes."""
    import matplotlib.patches as patches
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 3.2))
    draw_table(ax, sim)
    t = sim.table
    if sim.coach.enabled:
        ax.add_patch(patches.Circle(mjcf.coach_mallet_xy(sim), t.mallet_radius, fc="#6c7480",
                                    ec="k", zorder=3))
    if arm_q is not None:
        joints = np.asarray(arm.joint_positions(np.asarray(arm_q, np.float32),
                                                sim.expert.link_lengths, sim.expert.base_x))
        ax.plot(joints[:, 0], joints[:, 1], "-o", color="#7f8c8d", lw=4, ms=5, zorder=2)
        lo_x, hi_x = ax.get_xlim()
        ax.set_xlim(min(lo_x, joints[:, 0].min() - 0.05), hi_x)
        half_y = max(ax.get_ylim()[1], np.abs(joints[:, 1]).max() + 0.05)
        ax.set_ylim(-half_y, half_y)
        ax.add_patch(patches.Circle(joints[-1], t.mallet_radius, fc="#27ae60", ec="k", zorder=3))
    if hand_xy is not None:
        ax.add_patch(patches.Circle(np.asarray(hand_xy)[:2], t.mallet_radius, fc="#e67e22",
                                    ec="k", zorder=3))
    ax.add_patch(patches.Circle(np.asarray(puck_xy)[:2], t.puck_radius, fc="#c0392b", ec="k",
                                zorder=4))
    return ax


def render_rollout_gif(sim, frames, path: os.PathLike, every: int = 1):
    """Write an animated GIF of a rollout.

    ``frames``: a dict (or NamedTuple) of stacked arrays with ``puck`` (T, >=2) and optionally
    ``arm_q`` (T, 3) and ``hand`` (T, >=2), one per env step, e.g. collected by a ``lax.scan``;
    ``every`` keeps every n-th frame. Plays in real time.
    """
    from matplotlib.figure import Figure
    from PIL import Image

    get = frames.get if isinstance(frames, dict) else lambda k: getattr(frames, k, None)
    puck = np.asarray(get("puck"))
    arm_q, hand = get("arm_q"), get("hand")
    images = []
    # a Figure of its own, outside pyplot's global state: safe in a thread (figures.beside)
    fig = Figure(figsize=(5.2, 2.7), dpi=80)
    ax = fig.subplots()
    for i in range(0, len(puck), every):
        ax.clear()
        render_state(sim, puck[i], None if arm_q is None else np.asarray(arm_q)[i],
                     None if hand is None else np.asarray(hand)[i], ax=ax)
        ax.set_title(f"t = {i * sim.physics.control_dt:.2f} s", fontsize=8)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        buf.seek(0)
        images.append(Image.open(buf).convert("P", palette=Image.ADAPTIVE))
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:],
                   duration=int(1000 * every * sim.physics.control_dt), loop=0)
    return path
