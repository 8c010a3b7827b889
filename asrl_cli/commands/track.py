"""`asrl track show | import | raceline`: race tracks."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path
from typing import Annotated

import typer

from asrl_cli import outputs
from asrl_cli.commands._common import console, invocation, user_errors

track_app = typer.Typer(help="Race tracks: show, import, raceline.", no_args_is_help=True)


@track_app.command("show")
@user_errors
def track_show(
    track: Annotated[Path, typer.Argument(help="Track file (.yaml or centerline .csv).")],
    out: Annotated[Path, typer.Option(help="PNG to write.")] = Path("track.png"),
    margin: Annotated[float | None, typer.Option(help="Raceline boundary margin, m.")] = None,
) -> None:
    """Plot centerline, boundaries and the raceline coloured by speed."""
    from asrl_cli.worlds.track_commands import show_track

    with outputs.claim_file(out, command=invocation("track show")):
        console.print(f"wrote {show_track(track, out, raceline_margin_m=margin)}")


@track_app.command("import")
@user_errors
def track_import(
    csv: Annotated[
        Path, typer.Argument(help="Centerline CSV: x_m, y_m, w_tr_right_m, w_tr_left_m")
    ],
    out: Annotated[Path, typer.Option(help="Track YAML to write.")],
    reverse: Annotated[bool, typer.Option(help="Drive the other way round.")] = False,
    scale: Annotated[
        float,
        typer.Option(help="Multiply every length, e.g. 0.1: a full-scale circuit at F1TENTH size."),
    ] = 1.0,
    units: Annotated[str, typer.Option(help="Unit of the file: m, cm, mm, km, ft, in.")] = "m",
    smooth: Annotated[
        str, typer.Option(help="Noise level of the points in m for the smoothing fit, or auto.")
    ] = "auto",
    tolerance: Annotated[
        float | None,
        typer.Option(
            help="Largest distance of a point from the fit, m (default 10 % of the width)."
        ),
    ] = None,
    narrow: Annotated[
        bool, typer.Option(help="Narrow widths that would fold their boundary at sharp corners.")
    ] = True,
    raceline: Annotated[
        Path | None, typer.Option(help="Raceline to race on: F1TENTH 7-column or TUM x,y CSV.")
    ] = None,
) -> None:
    """Import a centerline CSV (commas or semicolons, # comments) as a track file, fitted by a
    smoothing spline within a tolerance of the points."""
    from asrl_cli.worlds.track_commands import import_track

    try:
        noise = None if smooth == "auto" else float(smooth)
    except ValueError:
        raise ValueError(f"--smooth must be a number of metres or auto, got {smooth!r}") from None
    with outputs.claim_file(out, command=invocation("track import")):
        summary = import_track(
            csv,
            out,
            reverse=reverse,
            scale=scale,
            units=units,
            noise_m=noise,
            tolerance_m=tolerance,
            narrow=narrow,
            raceline=raceline,
        )
    console.print(
        f"wrote {out}: {summary['length_m']:.1f} m, min radius {summary['min_radius_m']:.2f} m;"
        f" fit: noise {summary['fit_noise_m']:.3g} m, max deviation"
        f" {summary['fit_max_deviation_m']:.3g} m (tolerance {summary['fit_tolerance_m']:.3g} m)"
        + (
            f", narrowed over {summary['fit_narrowed_length_m']:.1f} m by up to"
            f" {summary['fit_narrowed_max_m']:.3g} m"
            if summary["fit_narrowed_length_m"] > 0
            else ""
        )
        + (f"; raceline from {summary['raceline']}" if summary["raceline"] else ""),
        markup=False,
        soft_wrap=True,
    )


@track_app.command("raceline")
@user_errors
def track_raceline(
    track: Annotated[Path, typer.Argument(help="Track file.")],
    margin: Annotated[float, typer.Option(help="Boundary margin, m.")] = 0.355,
    out: Annotated[Path | None, typer.Option(help="7-column raceline CSV to write.")] = None,
) -> None:
    """Minimum-curvature raceline (osqp) and its velocity profile."""
    from asrl_cli.worlds.track_commands import compute_raceline

    claim = nullcontext() if out is None else outputs.claim_file(out, command="asrl track raceline")
    with claim:
        summary = compute_raceline(track, margin_m=margin, out_csv=out)
    for key, value in summary.items():
        console.print(f"  {key}: {value}", markup=False)
