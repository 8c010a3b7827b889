"""Render a track (and optionally a raceline coloured by speed) to a PNG with matplotlib Agg."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import PathPatch
from matplotlib.path import Path as MplPath

from asrl_cli.outputs import save_figure
from asrl_cli.worlds.raceline import Raceline
from asrl_cli.worlds.track import Track


def _area_patch(track: Track) -> PathPatch:
    """Drivable area as one compound path (outer ring plus the hole)."""
    rings = [np.asarray(track.drivable_area.exterior.coords)]
    rings += [np.asarray(r.coords) for r in track.drivable_area.interiors]
    verts = np.vstack(rings)
    codes = np.concatenate(
        [[MplPath.MOVETO] + [MplPath.LINETO] * (len(r) - 2) + [MplPath.CLOSEPOLY] for r in rings]
    )
    return PathPatch(MplPath(verts, codes), facecolor="0.88", edgecolor="none", zorder=0)


def plot_track(
    track: Track,
    out_png: str | Path,
    raceline: Raceline | None = None,
    *,
    title: str | None = None,
    dpi: int = 150,
) -> Path:
    """Draw centerline, boundaries, start/finish line, driving direction and raceline.

    Uses the Agg canvas directly (no pyplot), so it is safe in headless runs and threads.

    :param track: the track.
    :param out_png: output PNG path (parent directories are created).
    :param raceline: optional raceline, drawn coloured by speed with a colourbar.
    :param title: figure title (default: name, length, width and min radius).
    :param dpi: resolution.
    :return: the path written.
    """
    fig = Figure(figsize=(8, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.add_patch(_area_patch(track))
    for ring in (track.left_boundary, track.right_boundary):
        xy = np.asarray(ring.coords)
        ax.plot(xy[:, 0], xy[:, 1], color="black", lw=1.2)
    center = np.vstack([track.table_xy, track.table_xy[:1]])
    ax.plot(center[:, 0], center[:, 1], color="0.45", lw=0.8, ls=(0, (4, 3)), label="centerline")

    if raceline is not None:
        pts = np.vstack([raceline.xy, raceline.xy[:1]])
        speed = np.append(raceline.v, raceline.v[0])
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(segs, cmap="plasma", lw=2.2, zorder=3)
        lc.set_array(0.5 * (speed[:-1] + speed[1:]))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="raceline speed [m/s]", shrink=0.8)

    # Start/finish line across the track at s = 0, and an arrow showing the driving direction.
    wl, wr = track.widths(0.0)
    ends = track.to_cartesian(np.array([0.0, 0.0]), np.array([wl, -wr]))
    ax.plot(ends[:, 0], ends[:, 1], color="tab:red", lw=3.0, zorder=4, label="start/finish")
    arrow_len = min(4.0, 0.05 * track.length)
    tail, head = track.position(np.array([0.5, 0.5 + arrow_len]))
    ax.annotate(
        "",
        xy=head,
        xytext=tail,
        zorder=5,
        arrowprops={"arrowstyle": "-|>", "color": "tab:red", "lw": 2.0, "mutation_scale": 18},
    )

    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.margins(0.04)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    info = track.summary()
    ax.set_title(
        title
        or f"{track.name}: {info['length_m']:.1f} m, width {info['width_total_m'][0]:.2f}"
        f"-{info['width_total_m'][1]:.2f} m, min radius {info['min_radius_m']:.2f} m"
    )
    return save_figure(fig, Path(out_png), dpi=dpi)


__all__ = ["plot_track"]
