"""Frames for people: the navigation plane drawn with matplotlib (Agg, no screen needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def draw_navigation(env, size_px: int = 480) -> np.ndarray:
    """RGB frame: obstacles, robots, their goals, the ego's safe distance and collision
    radius."""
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
    if ep.obstacles is not None:  # static obstacles, grey
        circles = ep.obstacles.circles
        for j, polygon in enumerate(ep.obstacles.polygons):
            shape = (
                plt.Circle(circles[j, :2], circles[j, 2])
                if polygon is None
                else plt.Polygon(polygon, closed=True)
            )
            shape.set(color="0.35", alpha=0.6)
            ax.add_patch(shape)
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


def draw_racing(env, size_px: int = 480, view_m: float = 12.0) -> np.ndarray:
    """RGB frame around the ego: boundaries, the filter's wall margins, raceline, cars (ego in
    blue), the ego's local plan, and the gammas used."""
    from asrl_cli.worlds.collision import footprint_corners

    race, track, world = env.race, env.track, env.world
    cache = getattr(env, "_render_cache", None)
    if cache is None:
        grid = np.linspace(0.0, track.length, int(track.length / 0.25), endpoint=False)
        wl, wr = track.widths(grid)
        margin = _wall_margin(env)
        cache = {
            "left": track.to_cartesian(grid, wl),
            "right": track.to_cartesian(grid, -wr),
            "left_m": track.to_cartesian(grid, wl - margin),
            "right_m": track.to_cartesian(grid, -(wr - margin)),
            "raceline": env.raceline.xy,
        }
        env._render_cache = cache
    poses = env._poses()
    fig = plt.figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    ax = fig.add_axes([0.0, 0.0, 1.0, 1.0])
    cx, cy = poses[0, :2]
    ax.set_xlim(cx - view_m, cx + view_m)
    ax.set_ylim(cy - view_m, cy + view_m)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_facecolor("0.93")
    for key, style in (
        ("left", dict(color="k", lw=1.5)),
        ("right", dict(color="k", lw=1.5)),
        ("left_m", dict(color="tab:orange", lw=0.7, ls="--")),
        ("right_m", dict(color="tab:orange", lw=0.7, ls="--")),
        ("raceline", dict(color="tab:green", lw=0.8, alpha=0.6)),
    ):
        xy = np.vstack([cache[key], cache[key][:1]])
        ax.plot(xy[:, 0], xy[:, 1], **style)
    corners = footprint_corners(
        poses[:, 0], poses[:, 1], poses[:, 2], world.car_length_m, world.car_width_m
    )
    for i in range(race.n):
        colour = "tab:blue" if i == 0 else ("0.4" if race.crashed[i] else "tab:red")
        ax.add_patch(plt.Polygon(corners[i], closed=True, color=colour))
    plan = getattr(env, "_plan", None)
    if plan is not None:
        ax.plot(plan.path_xy[0, :, 0], plan.path_xy[0, :, 1], color="tab:blue", lw=1, alpha=0.7)
    res = env.last_filter
    text = f"t = {race.steps * world.control_period_s:4.1f} s  rank {env._rank()}/{race.n}"
    if res is not None:
        text += f"  gamma = {np.round(res.gamma, 2).tolist()}"
    ax.text(0.02, 0.97, text, transform=ax.transAxes, va="top", fontsize=8, family="monospace")
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame


def _wall_margin(env) -> float:
    """The wall barriers' `margin` param, for drawing where the filter keeps the car."""
    for b in env.compiled.ego_plan.barriers:
        if "margin" in b.param_names:
            return float(b.param_defaults[b.param_names.index("margin")])
    return 0.0
