"""Frames for people: the navigation plane drawn with matplotlib (Agg, no screen needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def draw_navigation(env, size_px: int = 480) -> np.ndarray:
    """RGB frame: robots, their goals, the ego's safe distance and collision radius."""
    ep, world = env.ep, env.world
    p = ep.x[:, env._p]
    fig = plt.figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    ax = fig.add_axes([0.02, 0.02, 0.96, 0.96])
    margin = 4.0
    ax.set_xlim(-margin, world.arena_m + margin)
    ax.set_ylim(-margin, world.arena_m + margin)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.add_patch(
        plt.Rectangle((0, 0), world.arena_m, world.arena_m, fill=False, ls=":", color="0.6")
    )
    d_s = env._others_param("D_s")
    for i in range(ep.n):
        colour = "tab:blue" if i == 0 else ("tab:red" if ep.reactive[i] else "tab:gray")
        ax.plot(*ep.goals[i], marker="*", ms=12 if i == 0 else 8, color=colour, alpha=0.8)
        ax.plot(
            [p[i, 0], ep.goals[i, 0]], [p[i, 1], ep.goals[i, 1]], color=colour, lw=0.5, alpha=0.3
        )
        ax.add_patch(plt.Circle(p[i], 0.6, color=colour))
        if i > 0 and ep.reactive[i] and d_s:
            ax.add_patch(plt.Circle(p[i], d_s[i - 1], fill=False, color=colour, lw=0.6, ls="--"))
    ax.add_patch(plt.Circle(p[0], world.collision_distance_m, fill=False, color="tab:blue", lw=1.0))
    res = env.last_filter
    text = f"t = {ep.steps * world.dt_s:4.1f} s"
    if res is not None:
        h_min = res.h[res.active].min(initial=np.inf)
        text += f"   gamma = {np.round(res.gamma, 2).tolist()}   h_min = {h_min:.2f}"
    ax.text(0.02, 0.97, text, transform=ax.transAxes, va="top", fontsize=8, family="monospace")
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame
