"""Tests of the track command functions: show, import, raceline, summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from asrl_cli.worlds.track import TrackError
from asrl_cli.worlds.track_commands import (
    compute_raceline,
    import_track,
    raceline_sidecar,
    show_track,
    summarize_track,
)
from asrl_cli.worlds.track_files import read_track
from asrl_cli.worlds.track_io import import_raceline

TRACKS_DIR = Path(__file__).resolve().parents[1] / "tracks"
SHIPPED = sorted(TRACKS_DIR.glob("*.yaml"))


def circle_csv(path: Path, radius: float = 10.0, n: int = 120, width: float = 1.0) -> Path:
    """A centerline CSV of a counter-clockwise circle with constant widths."""
    t = np.arange(n) * (2 * np.pi / n)
    xy = radius * np.column_stack([np.cos(t), np.sin(t)])
    table = np.column_stack([xy, np.full(n, width), np.full(n, width)])
    np.savetxt(path, table, delimiter=",", fmt="%.6f", header="x_m,y_m,w_tr_right_m,w_tr_left_m")
    return path


@pytest.mark.parametrize("track_file", SHIPPED, ids=lambda p: p.stem)
def test_show_track_writes_png(tmp_path: Path, track_file: Path) -> None:
    out = show_track(track_file, tmp_path / "sub" / f"{track_file.stem}.png")
    assert out == tmp_path / "sub" / f"{track_file.stem}.png"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_show_track_uses_raceline_file(tmp_path: Path) -> None:
    track_file = tmp_path / "ring.csv"
    circle_csv(track_file)
    assert raceline_sidecar(track_file) == tmp_path / "ring_raceline.csv"
    assert raceline_sidecar(tmp_path / "a_centerline.csv") == tmp_path / "a_raceline.csv"
    summary = compute_raceline(track_file, 0.3, out_csv=raceline_sidecar(track_file))
    assert summary["csv"] == str(tmp_path / "ring_raceline.csv")
    assert show_track(track_file, tmp_path / "ring.png").is_file()
    # A sidecar that is not a raceline is read (and refused), not silently replaced.
    raceline_sidecar(track_file).write_text("1;2;3\n")
    with pytest.raises(TrackError, match="ring_raceline.csv"):
        show_track(track_file, tmp_path / "ring2.png")
    # An explicit margin computes the raceline instead.
    assert show_track(track_file, tmp_path / "ring3.png", raceline_margin_m=0.3).is_file()


def test_import_track_round_trip(tmp_path: Path) -> None:
    csv = circle_csv(tmp_path / "circle_centerline.csv")
    summary = import_track(csv, tmp_path / "out" / "circle.yaml")
    assert summary["yaml"] == str(tmp_path / "out" / "circle.yaml")
    assert summary["name"] == "circle"
    assert summary["points_read"] == 120
    assert summary["fit_max_deviation_m"] < 1e-3  # noise-free: the fit keeps the points
    assert summary["length_m"] == pytest.approx(2 * np.pi * 10.0, rel=1e-3)
    assert summary["width_min_m"] == pytest.approx(2.0)
    assert summary["width_max_m"] == pytest.approx(2.0)
    assert summary["min_radius_m"] == pytest.approx(10.0, rel=1e-2)
    assert summary["direction"] == "ccw"
    again = read_track(summary["yaml"])
    assert again.length == pytest.approx(summary["length_m"], rel=1e-3)
    assert summarize_track(again)["width_min_m"] == pytest.approx(2.0, rel=1e-3)

    reverse = import_track(csv, tmp_path / "rev.yaml", reverse=True)
    assert reverse["direction"] == "cw"
    assert reverse["length_m"] == pytest.approx(summary["length_m"], rel=1e-3)


def test_import_track_broken_csv_names_file(tmp_path: Path) -> None:
    bad = tmp_path / "broken.csv"
    bad.write_text("0,0,1,1\n10,0,1,1\n")
    with pytest.raises(TrackError, match="broken.csv"):
        import_track(bad, tmp_path / "broken.yaml")
    assert not (tmp_path / "broken.yaml").exists()
    assert issubclass(TrackError, ValueError)


def test_compute_raceline_summary_and_csv(tmp_path: Path) -> None:
    out = tmp_path / "csv" / "oval_raceline.csv"
    summary = compute_raceline(TRACKS_DIR / "oval.yaml", out_csv=out, v_max=6.0)
    assert summary["track"] == "oval"
    assert 0 < summary["lap_time_s"] < np.inf
    assert 0 < summary["v_min_mps"] <= summary["v_max_mps"] <= 6.0 + 1e-9
    assert summary["solve_time_s"] > 0
    assert summary["csv"] == str(out)
    rows = np.loadtxt(out, delimiter=";")
    assert rows.shape == (summary["points"], 7)
    line = import_raceline(out)
    assert line.length == pytest.approx(summary["length_m"], rel=1e-3)
    assert line.lap_time == pytest.approx(summary["lap_time_s"], rel=1e-2)
    assert compute_raceline(TRACKS_DIR / "oval.yaml")["csv"] is None


def test_bad_track_file_names_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("asrl_track: 1\nsegments: [{straight: {length_m: 5}}]\n")
    for call in (
        lambda: show_track(bad, tmp_path / "bad.png"),
        lambda: compute_raceline(bad),
    ):
        with pytest.raises(TrackError, match="bad.yaml"):
            call()


def test_show_track_draws_a_track_whose_raceline_failed(tmp_path: Path, caplog) -> None:
    # A margin wider than the half-width leaves the QP nothing to do: the raceline falls back
    # to the middle of the track, with a warning, and the track is still drawn.
    out = show_track(TRACKS_DIR / "oval.yaml", tmp_path / "oval.png", raceline_margin_m=1.5)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "leaves no room" in caplog.text and "the raceline is the centerline" in caplog.text
    summary = compute_raceline(TRACKS_DIR / "oval.yaml", margin_m=1.5)
    assert summary["status"] == "centerline"
