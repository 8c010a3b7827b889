"""Library side of the ``asrl track ...`` commands: show, import, raceline, summary.

Each function returns its result (a path or a summary dict) and prints nothing; the CLI formats
it. Bad track files raise the track layer's :class:`~asrl_cli.worlds.track.TrackError` (a
``ValueError``) with the file named; nothing here catches it.

A track file may carry its raceline (the ``raceline:`` key, written by ``track import
--raceline``); else a raceline file may sit beside it, named after it as in the common
``<name>_centerline.csv`` / ``<name>_raceline.csv`` pairs (``tracks/oval.yaml`` ->
``tracks/oval_raceline.csv``). :func:`show_track` uses either when present and otherwise computes
the minimum-curvature raceline.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from asrl_cli.worlds.collision import CAR_WIDTH_M
from asrl_cli.worlds.raceline import Raceline, given_raceline, min_curvature_raceline
from asrl_cli.worlds.track import Track
from asrl_cli.worlds.track_files import read_track
from asrl_cli.worlds.track_io import (
    import_centerline,
    import_raceline,
    save_track_yaml,
    write_raceline_csv,
)
from asrl_cli.worlds.track_plot import plot_track

# Raceline clearance from each boundary: half the F1TENTH car width plus 0.2 m (as the racing
# planners' tests use).
DEFAULT_RACELINE_MARGIN_M = 0.5 * CAR_WIDTH_M + 0.2
RACELINE_SUFFIX = "_raceline.csv"


def raceline_sidecar(track_path: str | Path) -> Path:
    """Where a track's own raceline file would be: ``<name>_raceline.csv`` beside it.

    :param track_path: the track file (``.yaml`` or ``<name>_centerline.csv``).
    """
    path = Path(track_path)
    return path.with_name(re.sub(r"_centerline$", "", path.stem) + RACELINE_SUFFIX)


def summarize_track(track: Track) -> dict[str, Any]:
    """Key figures of a track, flat and ready to print or dump as JSON.

    :param track: the track.
    :return: ``name``, ``length_m``, ``width_min_m``, ``width_max_m`` (total width),
        ``min_radius_m``, ``direction`` (``ccw``/``cw``), ``points`` (input points of the
        centerline), ``source``, plus the track's meta (closure report, import origin).
    """
    info = track.summary()
    width_min, width_max = info.pop("width_total_m")
    fit = info.pop("fit", None) or {}
    return {
        "name": info.pop("name"),
        "length_m": float(info.pop("length_m")),
        "width_min_m": float(width_min),
        "width_max_m": float(width_max),
        "min_radius_m": float(info.pop("min_radius_m")),
        "direction": info.pop("direction"),
        "points": int(len(track.spline.input_s)),
        "source": track.source,
        "raceline": track.raceline.source if track.raceline is not None else None,
        **info,
        **{f"fit_{key}": value for key, value in fit.items()},
    }


def show_track(
    track_path: str | Path, out_png: str | Path, raceline_margin_m: float | None = None
) -> Path:
    """Plot a track with its raceline coloured by speed.

    :param track_path: ``.yaml`` track or centerline ``.csv``.
    :param out_png: output PNG (parent directories are created).
    :param raceline_margin_m: compute the minimum-curvature raceline with this clearance from
        the boundaries. None: the track's own raceline (its ``raceline:`` key, else a raceline
        file beside it, see :func:`raceline_sidecar`), else one computed with
        :data:`DEFAULT_RACELINE_MARGIN_M`. A computed raceline that fell back to the
        centerline is drawn too (with a warning, and said so in the title).
    :return: the PNG path.
    :raises TrackError: invalid track or raceline file.
    """
    track = read_track(track_path)
    sidecar = raceline_sidecar(track_path)
    raceline: Raceline
    if raceline_margin_m is None and track.raceline is not None:
        raceline = given_raceline(track)
    elif raceline_margin_m is None and sidecar.is_file():
        raceline = import_raceline(sidecar)
    else:
        margin = DEFAULT_RACELINE_MARGIN_M if raceline_margin_m is None else raceline_margin_m
        raceline = min_curvature_raceline(track, margin)
    title = None
    if raceline.info.get("status") == "centerline":
        title = f"{track.name}: {track.length:.1f} m (raceline: the centerline, the QP failed)"
    return plot_track(track, out_png, raceline, title=title)


def import_track(
    csv_path: str | Path,
    out_yaml: str | Path,
    *,
    reverse: bool = False,
    scale: float = 1.0,
    units: str = "m",
    noise_m: float | None = None,
    tolerance_m: float | None = None,
    narrow: bool = True,
    raceline: str | Path | None = None,
) -> dict[str, Any]:
    """Import a ``x_m, y_m, w_tr_right_m, w_tr_left_m`` centerline CSV as a YAML track.

    The points are fitted by a smoothing spline and the track is built (and so validated:
    closed, no fold-overs or overlaps) before anything is written. Keyword arguments are those
    of :func:`~asrl_cli.worlds.track_io.import_centerline`.

    :param csv_path: centerline CSV.
    :param out_yaml: output track file (``points`` form; parent directories are created).
    :return: :func:`summarize_track` of the imported track (with the fit's figures as
        ``fit_*``) plus ``yaml`` (the path written).
    :raises TrackError: malformed file or invalid geometry, with the file named.
    """
    track = import_centerline(
        csv_path,
        reverse=reverse,
        scale=scale,
        units=units,
        noise_m=noise_m,
        tolerance_m=tolerance_m,
        narrow=narrow,
        raceline=raceline,
    )
    out = Path(out_yaml)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_track_yaml(track, out)
    return {**summarize_track(track), "yaml": str(out)}


def compute_raceline(
    track_path: str | Path,
    margin_m: float = DEFAULT_RACELINE_MARGIN_M,
    out_csv: str | Path | None = None,
    **limits: float,
) -> dict[str, Any]:
    """Minimum-curvature raceline and velocity profile of a track.

    :param track_path: ``.yaml`` track or centerline ``.csv``.
    :param margin_m: clearance kept from each boundary, m.
    :param out_csv: also write the 7-column ``s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps;
        ax_mps2`` raceline CSV here (parent directories are created).
    :param limits: keyword arguments of :func:`~asrl_cli.worlds.raceline.min_curvature_raceline`
        (``a_lat_max``, ``a_long_accel_max``, ``a_long_brake_max``, ``v_max``, ``spacing_m``,
        ``iterations``, ``out_spacing_m``).
    :return: ``track``, ``status`` (``solved``; ``iterate`` or ``centerline`` if the QP did
        not converge), ``margin_m``, ``length_m``, ``lap_time_s``, ``v_min_mps``,
        ``v_max_mps``, ``solve_time_s``, ``iterations``, ``nodes``, ``points``, ``csv`` (path
        or None).
    :raises TrackError: invalid track file.
    """
    track = read_track(track_path)
    raceline = min_curvature_raceline(track, margin_m, **limits)
    written = None
    if out_csv is not None:
        out = Path(out_csv)
        out.parent.mkdir(parents=True, exist_ok=True)
        written = str(write_raceline_csv(raceline, out))
    return {
        "track": track.name,
        "status": raceline.info["status"],
        "margin_m": float(margin_m),
        "length_m": float(raceline.length),
        "lap_time_s": float(raceline.lap_time),
        "v_min_mps": float(raceline.v.min()),
        "v_max_mps": float(raceline.v.max()),
        "solve_time_s": float(raceline.info["solve_time_s"]),
        "iterations": int(raceline.info["iterations"]),
        "nodes": int(raceline.info["nodes"]),
        "points": int(len(raceline.s)),
        "csv": written,
    }


__all__ = [
    "DEFAULT_RACELINE_MARGIN_M",
    "compute_raceline",
    "import_track",
    "raceline_sidecar",
    "show_track",
    "summarize_track",
]
