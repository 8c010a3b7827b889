"""Importing measured centerlines: the smoothing fit (noise, tolerance, narrowing of folded
corners), the import options (scale, units, raceline, reverse) and the raceline key."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.worlds.centerline_fit import FOLD_LIMIT, FitFailure, fit_centerline
from asrl_cli.worlds.raceline import given_raceline
from asrl_cli.worlds.track import Track, TrackError
from asrl_cli.worlds.track_files import read_track
from asrl_cli.worlds.track_io import import_centerline, load_track_yaml, save_track_yaml

TRACKS_DIR = Path(__file__).resolve().parents[1] / "tracks"
SIGMA = 0.02  # the noise of the checks: 2 cm


def write_csv(path: Path, xy: np.ndarray, w_left, w_right) -> Path:
    wl = np.broadcast_to(w_left, len(xy))
    wr = np.broadcast_to(w_right, len(xy))
    np.savetxt(path, np.column_stack([xy, wr, wl]), delimiter=",", fmt="%.6f")
    return path


def resample(xy: np.ndarray, spacing: float) -> np.ndarray:
    """Points every `spacing` m along a dense closed polyline."""
    closed = np.vstack([xy, xy[:1]])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    s = np.arange(int(cum[-1] / spacing)) * (cum[-1] / int(cum[-1] / spacing))
    return np.column_stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])])


def fitted(xy: np.ndarray, width: float = 1.1, **kwargs) -> tuple[Track, object]:
    fit = fit_centerline(xy, np.full(len(xy), width), np.full(len(xy), width), **kwargs)
    return Track(fit.xy, fit.w_left, fit.w_right), fit


# ---------------------------------------------------------------------------- noisy shapes
@pytest.mark.parametrize("radius", [5.0, 10.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_noisy_circle_curvature_within_5_percent(radius: float, seed: int) -> None:
    n = int(2 * math.pi * radius / 0.1)  # a point every 0.1 m, as measured centerlines
    t = np.arange(n) * (2 * math.pi / n)
    rng = np.random.default_rng(seed)
    xy = radius * np.column_stack([np.cos(t), np.sin(t)]) + rng.normal(0, SIGMA, (n, 2))
    track, fit = fitted(xy)
    assert fit.noise_m == pytest.approx(SIGMA, rel=0.15)  # estimated from the points
    s = np.linspace(0, track.length, 3000, endpoint=False)
    np.testing.assert_allclose(track.curvature(s) * radius, 1.0, atol=0.05)
    assert fit.max_deviation_m <= fit.tolerance_m
    raw_kappa = np.abs(np.diff(np.unwrap(np.arctan2(*np.diff(xy, axis=0).T[::-1])))) / 0.1
    assert raw_kappa.max() * radius > 2.0  # what interpolating the points would have given


@pytest.mark.parametrize("seed", [0, 1])
def test_noisy_oval_curvature_within_5_percent(seed: int) -> None:
    a, b = 20.0, 12.0  # an oval circuit: radius 7.2 m at its ends, 33 m along its sides
    th = np.linspace(0, 2 * math.pi, 20000, endpoint=False)
    xy = resample(np.column_stack([a * np.cos(th), b * np.sin(th)]), 0.1)
    xy += np.random.default_rng(seed).normal(0, SIGMA, xy.shape)
    track, _ = fitted(xy)
    p = track.position(np.linspace(0, track.length, 3000, endpoint=False))
    phase = np.arctan2(p[:, 1] / b, p[:, 0] / a)
    true = a * b / ((b * np.cos(phase)) ** 2 + (a * np.sin(phase)) ** 2) ** 1.5
    s = np.linspace(0, track.length, 3000, endpoint=False)
    np.testing.assert_allclose(track.curvature(s) / true, 1.0, atol=0.05)


@pytest.mark.parametrize("name", ["general", "oval", "hairpins"])
@pytest.mark.parametrize("spacing", [0.1, 0.25])
def test_noise_free_tracks_are_unchanged(tmp_path: Path, name: str, spacing: float) -> None:
    """Points sampled from an analytic track import as that track, to well under 1 mm."""
    source = read_track(TRACKS_DIR / f"{name}.yaml")
    n = int(round(source.length / spacing))
    s = np.arange(n) * (source.length / n)
    wl, wr = source.widths(s)
    track = import_centerline(write_csv(tmp_path / f"{name}.csv", source.position(s), wl, wr))
    assert track.meta["fit"]["max_deviation_m"] < 1e-3
    assert track.meta["fit"]["narrowed_length_m"] == 0.0
    assert track.length == pytest.approx(source.length, rel=1e-5)
    for mine, theirs in (
        (track.left_boundary, source.left_boundary),
        (track.right_boundary, source.right_boundary),
    ):
        assert mine.hausdorff_distance(theirs) < 1e-3


def test_tolerance_caps_the_smoothing() -> None:
    n = 630
    t = np.arange(n) * (2 * math.pi / n)
    xy = 10.0 * np.column_stack([np.cos(t), np.sin(t)])
    xy += np.random.default_rng(3).normal(0, 0.05, (n, 2))
    _, free = fitted(xy)
    _, capped = fitted(xy, tolerance_m=0.17)
    assert free.max_deviation_m > 0.17 and not free.capped
    assert capped.capped and capped.max_deviation_m <= 0.17 + 1e-9
    assert capped.smoothing_length_m < free.smoothing_length_m
    with pytest.raises(FitFailure, match="scatter by 0.05.* within the tolerance 0.12 m"):
        fitted(xy, tolerance_m=0.12)  # less than the noise allows any curve


# ---------------------------------------------------------------------------- sharp corners
def hairpin_stadium(radius: float = 0.9, straight: float = 10.0) -> np.ndarray:
    """Counter-clockwise stadium with tight ends: its legs are 2 radius apart."""
    step = 0.1
    x = np.arange(-straight / 2, straight / 2, step)
    a = np.arange(-math.pi / 2, math.pi / 2, step / radius)
    return np.vstack(
        [
            np.column_stack([x, -radius + 0 * x]),
            np.column_stack([straight / 2 + radius * np.cos(a), radius * np.sin(a)]),
            np.column_stack([-x, radius + 0 * x]),
            np.column_stack([-straight / 2 - radius * np.cos(a), -radius * np.sin(a)]),
        ]
    )


def test_folded_corners_are_narrowed_or_refused(tmp_path: Path) -> None:
    csv = write_csv(tmp_path / "hairpin.csv", hairpin_stadium(), 1.1, 1.1)
    with pytest.raises(TrackError, match=r"hairpin\.csv: .*folds over itself.*--no-narrow"):
        import_centerline(csv, narrow=False)
    track = import_centerline(csv)
    fit = track.meta["fit"]
    # The left (inner) side may keep 0.9 of the room: the radius at the ends, half the legs'
    # distance between them; the right side keeps its 1.1 m.
    # (a little more where the fit rounds the joins of legs and ends)
    assert 1.1 - FOLD_LIMIT * 0.9 - 0.01 <= fit["narrowed_max_m"] <= 0.4
    s = np.linspace(0, track.length, 2000, endpoint=False)
    wl, wr = track.widths(s)
    assert wl.max() <= FOLD_LIMIT * 0.9 + 0.02 and wr.min() == pytest.approx(1.1, abs=1e-3)
    # A track built without the importer keeps the refusal, and says what to do.
    with pytest.raises(TrackError, match="folds over itself; give the corner a larger radius"):
        Track(hairpin_stadium(), 1.1, 1.1)


def test_self_crossing_centerline_is_refused(tmp_path: Path) -> None:
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    eight = np.column_stack([20 * np.sin(th), 10 * np.sin(2 * th)])
    with pytest.raises(TrackError, match=r"eight\.csv: .*centerline crosses itself"):
        import_centerline(write_csv(tmp_path / "eight.csv", eight, 1.0, 1.0))


# ---------------------------------------------------------------------------- import options
def circle_files(tmp_path: Path) -> tuple[Path, Path, Path]:
    """A 10 m circle centerline, its raceline in the 7-column format and in TUM's x,y."""
    n = 200
    t = np.arange(n) * (2 * math.pi / n)
    xy = 10.0 * np.column_stack([np.cos(t), np.sin(t)])
    center = write_csv(tmp_path / "ring_centerline.csv", xy, 1.0, 1.0)
    rl = 10.4 * np.column_stack([np.cos(t), np.sin(t)])
    s = 10.4 * t
    seven = np.column_stack([s, rl, t + math.pi, np.full(n, 1 / 10.4), np.full(n, 5.0), 0 * t])
    f1tenth = tmp_path / "ring_raceline.csv"
    np.savetxt(f1tenth, seven, delimiter="; ", fmt="%.7f", header="s_m; x_m; y_m; psi_rad")
    tum = tmp_path / "ring_xy.csv"
    np.savetxt(tum, rl, delimiter=",", fmt="%.6f", header="x_m,y_m")
    return center, f1tenth, tum


def test_scale_units_and_given_racelines(tmp_path: Path) -> None:
    center, f1tenth, tum = circle_files(tmp_path)
    plain = import_centerline(center)
    assert plain.length == pytest.approx(2 * math.pi * 10.0, rel=1e-3)
    half = import_centerline(center, scale=0.5)
    assert half.length == pytest.approx(plain.length * 0.5, rel=1e-6)
    rows = np.loadtxt(center, delimiter=",")
    in_cm = tmp_path / "ring_cm.csv"
    np.savetxt(in_cm, rows * 100.0, delimiter=",", fmt="%.4f")
    assert import_centerline(in_cm, units="cm").length == pytest.approx(plain.length, rel=1e-6)

    with_speeds = import_centerline(center, raceline=f1tenth)
    assert with_speeds.raceline.v is not None and np.all(with_speeds.raceline.v == 5.0)
    line = given_raceline(with_speeds)
    assert line.info["status"] == "given" and np.all(line.v == 5.0)
    assert np.max(np.abs(line.ey + 0.4)) < 1e-3  # 0.4 m outside: right of a ccw circle
    timed = given_raceline(import_centerline(center, raceline=tum), v_max=6.0)
    assert timed.info["status"] == "given, timed" and timed.v.max() <= 6.0 + 1e-9
    scaled = import_centerline(center, raceline=f1tenth, scale=0.5)
    assert scaled.raceline.v is None  # speeds of another size of track: re-timed
    np.testing.assert_allclose(np.hypot(*scaled.raceline.xy.T), 5.2, rtol=1e-6)

    back = import_centerline(center, raceline=f1tenth, reverse=True)
    assert back.is_ccw != plain.is_ccw and back.raceline.v is None
    assert np.max(np.abs(given_raceline(back).ey - 0.4)) < 1e-3  # driven clockwise: left

    # The raceline survives the YAML round trip, with its speeds.
    path = save_track_yaml(with_speeds, tmp_path / "ring.yaml")
    again = load_track_yaml(path)
    np.testing.assert_allclose(again.raceline.xy, with_speeds.raceline.xy, atol=1e-4)
    np.testing.assert_allclose(again.raceline.v, 5.0)


def test_raceline_key_errors_name_their_line(tmp_path: Path) -> None:
    head = "asrl_track: 1\nwidth_m: {left: 1.0, right: 1.0}\n"
    head += "points: [[0, 0], [10, 0], [10, 10], [0, 10]]\n"
    cases = {
        "raceline: [[1, 1], [9, 1], [9, 9]]\n": r"x\.yaml:4:\d+: raceline: must have at least 4",
        "raceline:\n  - [1, 1]\n  - [9, 1]\n  - [9, 9, 3]\n  - [1, 9]\n": (
            r"x\.yaml:7:\d+: raceline\[2\]: must be \[x, y\] or \[x, y, v_mps\]"
        ),
        "raceline:\n  - [1, 1, 2]\n  - [9, 1, 2]\n  - [9, 9, 0]\n  - [1, 9, 2]\n": (
            r"x\.yaml:7:\d+: raceline\[2\]\[2\]: speed must be > 0"
        ),
        "raceline: nowhere.csv\n": r"x\.yaml:4:\d+: raceline: .*nowhere\.csv: cannot read",
    }
    for tail, pattern in cases.items():
        (tmp_path / "x.yaml").write_text(head + tail)
        with pytest.raises(TrackError, match=pattern):
            load_track_yaml(tmp_path / "x.yaml")
    # YAML 1.2 numbers (1e1) read as numbers, as ruamel reads them
    (tmp_path / "x.yaml").write_text(head.replace("[10, 0]", "[1e1, 0]"))
    assert load_track_yaml(tmp_path / "x.yaml").length > 30


def test_track_import_cli(tmp_path: Path) -> None:
    center, f1tenth, _ = circle_files(tmp_path)
    out = tmp_path / "ring.yaml"
    runner = CliRunner()
    result = runner.invoke(
        app,
        ["track", "import", str(center), "--out", str(out), "--raceline", str(f1tenth)],
    )
    assert result.exit_code == 0, result.output
    assert "max deviation" in result.output and "raceline from" in result.output
    assert load_track_yaml(out).raceline is not None
    for bad in (["--smooth", "lots"], ["--units", "furlong"], ["--scale", "-1"]):
        result = runner.invoke(app, ["track", "import", str(center), "--out", str(out), *bad])
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    result = runner.invoke(
        app, ["track", "import", str(center), "--out", str(out), "--smooth", "0.01"]
    )
    assert result.exit_code == 0 and "noise 0.01 m" in result.output
