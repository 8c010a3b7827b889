"""Tests of the racing track layer: Track, YAML/CSV formats, raceline, plotting."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from asrl_cli.worlds.raceline import (
    bending_energy,
    min_curvature_raceline,
    velocity_profile,
)
from asrl_cli.worlds.track import Track, TrackError
from asrl_cli.worlds.track_files import read_track
from asrl_cli.worlds.track_io import (
    import_centerline,
    import_raceline,
    load_track_yaml,
    save_track_yaml,
    track_from_spec,
    write_centerline_csv,
    write_raceline_csv,
)
from asrl_cli.worlds.track_plot import plot_track

TRACKS_DIR = Path(__file__).resolve().parents[1] / "tracks"
SHIPPED = sorted(p.stem for p in TRACKS_DIR.glob("*.yaml"))


def hausdorff(a: Track, b: Track) -> float:
    """Hausdorff distance between the boundary sets of two tracks (either driving direction)."""
    pairs = (
        ((a.left_boundary, b.left_boundary), (a.right_boundary, b.right_boundary))
        if a.is_ccw == b.is_ccw
        else ((a.left_boundary, b.right_boundary), (a.right_boundary, b.left_boundary))
    )
    return max(x.hausdorff_distance(y) for x, y in pairs)


def write_yaml(tmp_path: Path, text: str, name: str = "t.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def stadium_spec(straight: float, radius: float, w: float) -> dict:
    """Two straights and two left semicircles, start in the middle of the bottom straight."""
    arc = {"arc": {"radius_m": radius, "angle_deg": 180, "direction": "left"}}
    return {
        "asrl_track": 1,
        "name": "stadium",
        "width_m": {"left": w, "right": w},
        "start": {"x_m": 0, "y_m": 0, "heading_deg": 0},
        "segments": [
            {"straight": {"length_m": straight / 2}},
            arc,
            {"straight": {"length_m": straight}},
            arc,
            {"straight": {"length_m": straight / 2}},
        ],
    }


@pytest.fixture(scope="module")
def shipped() -> dict[str, Track]:
    return {name: read_track(TRACKS_DIR / f"{name}.yaml") for name in SHIPPED}


@pytest.fixture(scope="module")
def general(shipped: dict[str, Track]) -> Track:
    return shipped["general"]


# ---------------------------------------------------------------------------- shipped tracks
def test_shipped_tracks_present_and_sized(shipped: dict[str, Track]) -> None:
    assert {"general", "oval", "hairpins"} <= set(shipped)
    g = shipped["general"].summary()
    assert 150 < g["length_m"] < 175 and 2.0 <= g["width_total_m"][0] <= 3.0
    assert 60 < shipped["oval"].length < 80
    for track in shipped.values():
        assert track.spline.arclength_error < 1e-4
        assert track.meta["closure"]["gap_pct"] < 0.01  # authored to close almost exactly


@pytest.mark.parametrize("name", SHIPPED)
def test_frenet_round_trip(shipped: dict[str, Track], name: str) -> None:
    track = shipped[name]
    rng = np.random.default_rng(1)
    s = rng.uniform(0, track.length, 4000)
    s[:400] = np.mod(rng.uniform(-1.0, 1.0, 400), track.length)  # around the seam
    wl, wr = track.widths(s)
    ey = rng.uniform(-0.99 * wr, 0.99 * wl)
    xy = track.to_cartesian(s, ey)
    for hint in (None, track.wrap_s(s + rng.uniform(-1.0, 1.0, s.size))):
        s2, ey2 = track.to_frenet(xy, s_hint=hint)
        assert np.all((s2 >= 0) & (s2 < track.length))
        assert np.max(np.linalg.norm(track.to_cartesian(s2, ey2) - xy, axis=1)) < 1e-3
        assert np.max(np.abs(track.ds(s2, s))) < 1e-3
        assert np.max(np.abs(ey2 - ey)) < 1e-3
    s1, e1 = track.to_frenet(xy[0])  # a single point gives scalars
    assert np.ndim(s1) == 0 and abs(track.ds(s1, s[0])) < 1e-3


# ---------------------------------------------------------------------------- analytic geometry
def test_circle_from_arcs_is_analytic() -> None:
    radius = 9.0
    arc = {"arc": {"radius_m": radius, "angle_deg": 90, "direction": "right"}}
    track = track_from_spec(
        {
            "asrl_track": 1,
            "width_m": {"total": 2.0},
            "start": {"x_m": 1, "y_m": 2, "heading_deg": 30},
            "segments": [arc] * 4,
        }
    )
    assert track.length == pytest.approx(2 * math.pi * radius, rel=1e-6)
    assert track.meta["closure"]["gap_m"] < 1e-6
    s = np.linspace(0, track.length, 500, endpoint=False)
    np.testing.assert_allclose(track.curvature(s), -1.0 / radius, rtol=1e-4)
    expected = math.radians(30) - s / radius
    np.testing.assert_allclose(np.angle(np.exp(1j * (track.heading(s) - expected))), 0, atol=1e-5)
    center = np.array([1, 2]) + radius * np.array(
        [math.sin(math.radians(30)), -math.cos(math.radians(30))]
    )
    np.testing.assert_allclose(
        np.linalg.norm(track.position(s) - center, axis=1), radius, rtol=1e-6
    )
    assert not track.is_ccw


def test_oval_is_analytic() -> None:
    straight, radius = 16.0, 6.0
    track = track_from_spec(stadium_spec(straight, radius, 1.2))
    assert track.length == pytest.approx(2 * straight + 2 * math.pi * radius, rel=1e-6)
    s = np.linspace(0, track.length, 4000, endpoint=False)
    k, h = track.curvature(s), track.heading(s)
    joins = np.cumsum([0, straight / 2, math.pi * radius, straight, math.pi * radius])
    away = np.min(np.abs(track.ds(s[:, None], joins[None, :])), axis=1) > 1.5
    on_straight = (track.ds(s, 0.0) ** 2 < (straight / 2) ** 2) | (
        np.abs(s - (joins[2] + straight / 2)) < straight / 2
    )
    bottom = on_straight & (np.abs(track.ds(s, 0.0)) < straight / 2)
    np.testing.assert_allclose(k[away & on_straight], 0.0, atol=1e-3 / radius)
    np.testing.assert_allclose(k[away & ~on_straight], 1.0 / radius, rtol=1e-3)
    np.testing.assert_allclose(h[away & bottom], 0.0, atol=1e-4)
    np.testing.assert_allclose(np.abs(h[away & on_straight & ~bottom]), math.pi, atol=1e-4)


def test_no_kink_at_seam(general: Track) -> None:
    track = general
    eps = 1e-4
    h = track.heading(np.array([track.length - eps, 0.0, eps]))
    assert np.max(np.abs(np.diff(np.unwrap(h)))) < 1e-3
    k = track.curvature(np.array([track.length - eps, eps]))
    assert abs(k[0] - k[1]) < 1e-3


# ---------------------------------------------------------------------------- Frenet robustness
def test_self_approaching_track_uses_hint() -> None:
    width = 2.0  # legs of this paper clip are 1.5 x the width apart (3 m, gap 1 m)
    track = track_from_spec(stadium_spec(20.0, 0.75 * width, width / 2))
    s_bottom = 5.0  # bottom leg runs along +x at y = 0; the top leg along -x at y = 3
    on_edge = np.array([[5.0, 0.95]])  # bottom leg, near its left edge
    s, ey = track.to_frenet(on_edge, s_hint=np.array([s_bottom - 0.3]))
    assert abs(track.ds(s[0], s_bottom)) < 1e-6 and ey[0] == pytest.approx(0.95)
    in_gap = np.array([[5.0, 1.6]])  # off track, nearer the top leg's centerline
    s_glob, _ = track.to_frenet(in_gap)
    assert abs(track.ds(s_glob[0], s_bottom)) > 5.0  # globally nearest: the other leg
    s, ey = track.to_frenet(in_gap, s_hint=np.array([s_bottom + 0.2]))
    assert abs(track.ds(s[0], s_bottom)) < 1e-6 and ey[0] == pytest.approx(1.6)
    # Several cars at once, hints from their own legs, one without a hint.
    top_s = track.to_frenet(np.array([5.0, 3.0]))[0]
    pts = np.array([[5.0, 1.6], [5.0, 1.4], [5.0, 1.4]])
    s, _ = track.to_frenet(pts, s_hint=np.array([s_bottom, top_s, np.nan]))
    np.testing.assert_allclose(track.ds(s, np.array([s_bottom, top_s, s_bottom])), 0, atol=1e-6)


def test_stale_hint_falls_back_to_global(general: Track) -> None:
    xy = general.to_cartesian(np.array([40.0]), np.array([0.3]))
    s, ey = general.to_frenet(xy, s_hint=np.array([10.0]), window_m=2.0)
    assert abs(general.ds(s[0], 40.0)) < 1e-6 and ey[0] == pytest.approx(0.3)


def test_seam_arithmetic(general: Track) -> None:
    length = general.length
    assert general.ds(1.0, length - 1.0) == pytest.approx(2.0)
    assert general.ds(length - 1.0, 1.0) == pytest.approx(-2.0)
    assert general.ds(0.0, length / 2) == pytest.approx(length / 2)  # (-L/2, L/2]
    assert general.ds(length / 2, 0.0) == pytest.approx(length / 2)
    np.testing.assert_allclose(general.ds(np.array([3.0, 3.0 + length]), 1.0), 2.0)
    w = general.wrap_s(np.array([-0.25, length, 2 * length + 1.0, -1e-18]))
    np.testing.assert_allclose(w, [length - 0.25, 0.0, 1.0, 0.0], atol=1e-9)
    assert np.all(w < length)
    before = general.to_cartesian(np.array([length - 0.02]), np.array([-0.5]))
    after = general.to_cartesian(np.array([0.02]), np.array([0.5]))
    on_line = general.to_cartesian(np.array([0.0]), np.array([0.2]))
    s, _ = general.to_frenet(np.vstack([before, after, on_line]))
    assert s[0] == pytest.approx(length - 0.02, abs=1e-6)
    assert s[1] == pytest.approx(0.02, abs=1e-6)
    assert 0 <= s[2] < length and abs(general.ds(s[2], 0.0)) < 1e-6
    assert general.ds(s[1], s[0]) == pytest.approx(0.04, abs=1e-6)


def test_contains_and_boundary_distance(general: Track) -> None:
    s = np.array([5.0, 5.0, 5.0, 60.0])  # main straight (width 1.1 + 1.1) and elsewhere
    xy = general.to_cartesian(s, np.array([0.5, -1.0, 1.3, 0.0]))
    np.testing.assert_array_equal(general.contains(xy), [True, True, False, True])
    np.testing.assert_allclose(general.boundary_distance(xy[:3]), [0.6, 0.1, 0.2], atol=1e-3)


# ---------------------------------------------------------------------------- CSV importers
def _csv_rows(track: Track, spacing: float = 0.5) -> np.ndarray:
    n = int(round(track.length / spacing))
    s = np.arange(n) * (track.length / n)
    wl, wr = track.widths(s)
    return np.column_stack([track.position(s), wr, wl])


def test_centerline_csv_variants_give_same_track(tmp_path: Path, general: Track) -> None:
    rows = _csv_rows(general)
    body = [",".join(f"{v:.6f}" for v in r) for r in rows]
    semi = [";".join(f"{v:.6f}" for v in r) for r in rows]
    variants = {
        "commented_header": ["# x_m,y_m,w_tr_right_m,w_tr_left_m", *body],
        "semicolons_comments": ["# exported by hand", semi[0], "# a comment", *semi[1:]],
        "closing_point": ["x_m, y_m, w_tr_right_m, w_tr_left_m", *body, body[0]],
        "no_header": body,
    }
    fast = {"table_spacing_m": 0.1}  # boundary vertices every 0.1 m: chord error < 0.5 mm
    reference = import_centerline(write_yaml(tmp_path, "\n".join(body), "ref.csv"), **fast)
    assert reference.length == pytest.approx(general.length, rel=1e-4)
    for name, lines in variants.items():
        track = import_centerline(write_yaml(tmp_path, "\n".join(lines), f"{name}.csv"), **fast)
        assert track.length == pytest.approx(reference.length, rel=1e-6), name
        assert hausdorff(track, reference) < 1e-3, name
        np.testing.assert_allclose(track.position(0.0), rows[0, :2], atol=1e-9)

    # The same track described in the other driving direction (rows reversed, widths swapped).
    rev_rows = rows[::-1][:, [0, 1, 3, 2]]
    rev_path = write_yaml(
        tmp_path, "\n".join(";".join(f"{v:.6f}" for v in r) for r in rev_rows), "rev.csv"
    )
    rev = import_centerline(rev_path, **fast)
    assert rev.length == pytest.approx(reference.length, rel=1e-6)
    assert hausdorff(rev, reference) < 1e-3  # same boundary set
    assert rev.is_ccw != reference.is_ccw
    back = rev.reverse()
    assert back.length == pytest.approx(reference.length, rel=1e-6)
    assert back.left_boundary.hausdorff_distance(reference.left_boundary) < 1e-3
    assert back.right_boundary.hausdorff_distance(reference.right_boundary) < 1e-3
    flipped = import_centerline(rev_path, reverse=True, **fast)
    np.testing.assert_allclose(flipped.position(0.0), rev.position(0.0), atol=1e-9)
    assert flipped.left_boundary.hausdorff_distance(reference.left_boundary) < 1e-3


def test_centerline_csv_errors(tmp_path: Path) -> None:
    bad = write_yaml(tmp_path, "1,2,3,4\n1,2,3\n", "bad.csv")
    with pytest.raises(TrackError, match=r"bad\.csv:2: expected 4 columns"):
        import_centerline(bad)
    words = write_yaml(tmp_path, "1,2,3,4\n1,two,3,4\n", "words.csv")
    with pytest.raises(TrackError, match=r"words\.csv:2: not a row of numbers"):
        import_centerline(words)


def test_an_import_track_file_imports_its_centerline_when_read(
    tmp_path: Path, general: Track
) -> None:
    """`import:` names a centerline CSV (relative to the track file) and the options of
    `asrl track import`: reading the file gives the track the import gives."""
    fast = {"table_spacing_m": 0.1}
    data = tmp_path / "data"
    data.mkdir()
    csv = write_centerline_csv(general, data / "general_centerline.csv")
    pointer = write_yaml(
        tmp_path,
        "asrl_track: 1\nimport:\n  centerline: data/general_centerline.csv\n  scale: 0.5\n"
        "  reverse: true\n",
        "half.yaml",
    )
    track = load_track_yaml(pointer, **fast)
    direct = import_centerline(csv, scale=0.5, reverse=True, **fast)
    assert track.name == "half" and track.length == pytest.approx(direct.length, rel=1e-9)
    assert track.length == pytest.approx(0.5 * general.length, rel=1e-3)
    assert hausdorff(track, direct) < 1e-9 and track.is_ccw == direct.is_ccw


def test_an_import_track_file_is_checked_with_positions(tmp_path: Path) -> None:
    cases = {
        "asrl_track: 1\nwidth_m: {total: 2}\nimport: {centerline: a.csv}\n": (
            r":2:1: width_m: does not apply to an 'import' track"
        ),
        "asrl_track: 1\nimport:\n  centerline: a.csv\n  reverse: 3\n": (
            r":4:3: import.reverse: must be true or false, got 3"
        ),
        "asrl_track: 1\nimport:\n  centerline: a.csv\n  scale: 0\n": (
            r":4:3: import.scale: must be > 0"
        ),
        "asrl_track: 1\nimport: {scale: 0.2}\n": r"import: missing required key 'centerline'",
        "asrl_track: 1\nimport: {centerline: a.csv}\n": r":2:1: import: .*a\.csv: cannot read",
    }
    for i, (text, message) in enumerate(cases.items()):
        with pytest.raises(TrackError, match=message):
            load_track_yaml(write_yaml(tmp_path, text, f"case{i}.yaml"))


def test_csv_and_yaml_export_round_trip(tmp_path: Path, shipped: dict[str, Track]) -> None:
    track = shipped["hairpins"]
    via_csv = import_centerline(write_centerline_csv(track, tmp_path / "h.csv"))
    assert hausdorff(via_csv, track) < 1e-3
    via_yaml = load_track_yaml(save_track_yaml(track, tmp_path / "h.yaml"))
    assert via_yaml.name == "hairpins"
    assert hausdorff(via_yaml, track) < 1e-3
    assert via_yaml.length == pytest.approx(track.length, rel=1e-5)
    assert read_track(tmp_path / "h.csv").length == pytest.approx(via_csv.length)


def test_raceline_csv_heading_conventions(tmp_path: Path, shipped: dict[str, Track]) -> None:
    track = shipped["oval"]
    s = np.arange(0, track.length, 0.2)
    xy, heading = track.position(s), track.heading(s)
    v, a = 5.0 + np.sin(s / 10), np.cos(s / 10)
    for convention, psi in (("tum", heading - math.pi / 2), ("tangent", heading)):
        psi = np.angle(np.exp(1j * psi))
        table = np.column_stack([s, xy, psi, track.curvature(s), v, a])
        path = tmp_path / f"{convention}.csv"
        np.savetxt(
            path,
            table,
            delimiter="; ",
            fmt="%.7f",
            header="s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2",
        )
        line = import_raceline(path)
        assert line.heading_convention == convention
        np.testing.assert_allclose(line.xy, xy, atol=1e-6)
        np.testing.assert_allclose(line.v, v, atol=1e-6)
        np.testing.assert_allclose(np.angle(np.exp(1j * (line.heading - heading))), 0, atol=1e-3)
        np.testing.assert_allclose(line.s, s, atol=1e-3)
        assert line.length == pytest.approx(track.length, rel=1e-5)
    optimised = min_curvature_raceline(track, 0.3)
    again = import_raceline(write_raceline_csv(optimised, tmp_path / "opt.csv"))
    assert again.heading_convention == "tum"
    np.testing.assert_allclose(again.xy, optimised.xy, atol=1e-6)
    np.testing.assert_allclose(again.v, optimised.v, atol=1e-6)
    path = tmp_path / "garbage.csv"
    table[:, 3] = heading + 2.0  # neither convention
    np.savetxt(path, table, delimiter=";")
    with pytest.raises(TrackError, match="neither"):
        import_raceline(path)


# ---------------------------------------------------------------------------- validation
def test_invalid_widths_refused(tmp_path: Path) -> None:
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    xy = np.column_stack([10 * np.cos(th), 10 * np.sin(th)])
    wl = np.ones(40)
    wl[7] = 0.0
    with pytest.raises(TrackError, match=r"left width must be > 0 \(point 7"):
        Track(xy, wl, 1.0)
    path = write_yaml(
        tmp_path,
        (
            "asrl_track: 1\nwidth_m: {left: 1.0, right: -0.5}\n"
            "points: [[0, 0], [10, 0], [10, 10], [0, 10]]\n"
        ),
    )
    with pytest.raises(TrackError, match=r"t\.yaml:2:\d+: width_m\.right: must be > 0"):
        load_track_yaml(path)


def test_too_few_points_refused(tmp_path: Path) -> None:
    with pytest.raises(TrackError, match="at least 4 distinct points, got 3"):
        Track(np.array([[0, 0], [10, 0], [5, 8]]), 1.0, 1.0)
    path = write_yaml(
        tmp_path,
        (
            "asrl_track: 1\nwidth_m: {left: 1, right: 1}\n"
            "points: [[0, 0], [10, 0], [5, 8], [0, 0]]\n"
        ),
    )
    with pytest.raises(TrackError, match=r"t\.yaml: .*got 3"):
        load_track_yaml(path)


def test_figure_eight_refused() -> None:
    th = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    lemniscate = np.column_stack([20 * np.sin(th), 10 * np.sin(2 * th)])
    with pytest.raises(TrackError, match="centerline crosses itself"):
        Track(lemniscate, 1.0, 1.0, name="eight")
    spec = {"asrl_track": 1, "width_m": {"left": 1, "right": 1}, "points": lemniscate.tolist()}
    with pytest.raises(TrackError, match=r"eight\.yaml: .*crosses itself"):
        track_from_spec(spec, source="eight.yaml")


def stadium_points(straight: float, radius: float, step: float = 0.1) -> np.ndarray:
    """Counter-clockwise stadium centred on the origin (legs along x at y = +-radius)."""
    n_s, n_a = int(straight / step), int(math.pi * radius / step)
    x = np.linspace(-straight / 2, straight / 2, n_s, endpoint=False)
    a = np.linspace(-math.pi / 2, math.pi / 2, n_a, endpoint=False)
    return np.vstack(
        [
            np.column_stack([x, -radius + 0 * x]),
            np.column_stack([straight / 2 + radius * np.cos(a), radius * np.sin(a)]),
            np.column_stack([-x, radius + 0 * x]),
            np.column_stack([-straight / 2 - radius * np.cos(a), -radius * np.sin(a)]),
        ]
    )


def test_overlapping_and_folding_tracks_refused() -> None:
    xy = stadium_points(20.0, 1.5)  # legs 3 m apart, their inner (left) sides face each other
    w_left = np.where(np.abs(xy[:, 0]) < 8.0, 1.6, 0.8)  # 1.6 m along the legs: they overlap
    with pytest.raises(TrackError, match="boundaries intersect|left boundary crosses itself"):
        Track(xy, w_left, 1.0)
    Track(xy, np.minimum(w_left, 1.4), 1.0)  # 0.2 m gap between the legs: fine
    with pytest.raises(TrackError, match=r"radius of curvature .* smaller than the left"):
        track_from_spec(stadium_spec(20.0, 3.0, 3.2))


def test_yaml_errors_name_file_key_and_line(tmp_path: Path) -> None:
    text = (
        "asrl_track: 1\n"
        "width_m: {left: 1.1, right: 1.1}\n"
        "start: {x_m: 0, y_m: 0}\n"
        "segments:\n"
        "  - straight: {length_m: 20}\n"
        "  - arc: {radius_m: 8, angle_deg: 180, direction: left}\n"
        "  - straight: {length_m: 20}\n"
        "  - arc: {radius_m: 8, angle_deg: 180, direction: left}\n"
    )
    assert load_track_yaml(write_yaml(tmp_path, text, "ok.yaml")).name == "ok"
    cases = {
        "radius": (
            r"x\.yaml:6:\d+: segments\[1\]\.arc\.radius_m: must be > 0, got -8",
            "radius_m: 8, angle_deg: 180, direction: left}\n  - straight",
            "radius_m: -8, angle_deg: 180, direction: left}\n  - straight",
        ),
        "direction": (
            r"x\.yaml:8:\d+: segments\[3\]\.arc\.direction: must be one of",
            "direction: left}\n",
            "direction: up}\n",
        ),
        "key": (
            r"segments\[0\]\.straight: unknown key 'length'",
            "length_m: 20}\n  - arc",
            "length: 20}\n  - arc",
        ),
        "type": (
            r"segments\[1\]: unknown segment type 'spiral'",
            "  - arc: {radius_m: 8, angle",
            "  - spiral: {radius_m: 8, angle",
        ),
        "number": (r"start\.y_m: must be a number, got 'zero'", "y_m: 0", "y_m: zero"),
    }
    for label, (pattern, old, new) in cases.items():
        broken = (
            text.replace(old, new, 1)
            if label != "direction"
            else text[::-1].replace(old[::-1], new[::-1], 1)[::-1]
        )
        assert broken != text, label
        with pytest.raises(TrackError, match=pattern):
            load_track_yaml(write_yaml(tmp_path, broken, "x.yaml"))
    with pytest.raises(TrackError, match="missing required key 'asrl_track'"):
        load_track_yaml(write_yaml(tmp_path, "name: x\n", "v.yaml"))
    with pytest.raises(TrackError, match="exactly one of 'segments', 'points' or 'import'"):
        load_track_yaml(write_yaml(tmp_path, "asrl_track: 1\n", "e.yaml"))
    with pytest.raises(TrackError, match=r"bad\.yaml:\d+:\d+: invalid YAML"):
        load_track_yaml(write_yaml(tmp_path, "asrl_track: [1\n", "bad.yaml"))


def test_segment_closure(tmp_path: Path) -> None:
    spec = stadium_spec(16.0, 6.0, 1.0)
    spec["segments"][2] = {"straight": {"length_m": 16.5}}  # end misses the start by 0.5 m
    track = track_from_spec(spec)
    assert track.meta["closure"]["gap_m"] == pytest.approx(0.5, rel=1e-3)
    assert track.length == pytest.approx(32.5 + 12 * math.pi, rel=1e-3)
    spec["closure"] = "strict"
    with pytest.raises(TrackError, match="do not close: the end is 0.500 m from the start"):
        track_from_spec(spec)
    spec["closure"] = "auto"
    spec["segments"][2] = {"straight": {"length_m": 30.0}}  # 14 m gap: > 5 % of the length
    with pytest.raises(TrackError, match=r"segments: segments do not close.*limit 5 %"):
        track_from_spec(spec)
    spec["segments"][2] = {"straight": {"length_m": 16.0}}
    spec["segments"][3] = {"arc": {"radius_m": 6.0, "angle_deg": 170, "direction": "left"}}
    track = track_from_spec(spec)  # 10 deg short: curvatures scaled, still closes
    assert track.meta["closure"]["heading_gap_deg"] == pytest.approx(-10.0)
    spec["segments"][3] = {"arc": {"radius_m": 6.0, "angle_deg": 180, "direction": "right"}}
    with pytest.raises(TrackError, match="turn by 0.0 deg in total"):
        track_from_spec(spec)


def test_per_segment_widths_ramp() -> None:
    spec = stadium_spec(20.0, 6.0, 1.0)
    spec["width_ramp_m"] = 2.0
    spec["segments"][2] = {"straight": {"length_m": 20.0, "width_m": {"left": 1.5, "right": 0.8}}}
    track = track_from_spec(spec)
    start = 10.0 + 6 * math.pi  # top straight begins here
    wl, wr = track.widths(np.array([start - 1.0, start + 1.0, start + 10.0, start + 21.0]))
    # Changes ramp linearly over the first 2 m of the segment that changes the width.
    np.testing.assert_allclose(wl, [1.0, 1.25, 1.5, 1.25], atol=1e-3)
    np.testing.assert_allclose(wr, [1.0, 0.9, 0.8, 0.9], atol=1e-3)


# ---------------------------------------------------------------------------- raceline
def test_raceline_on_circle_is_the_outer_circle() -> None:
    radius, w, margin = 10.0, 1.0, 0.2
    th = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    track = Track(np.column_stack([radius * np.cos(th), radius * np.sin(th)]), w, w)
    line = min_curvature_raceline(track, margin, a_lat_max=4.0, v_max=20.0)
    r_line = radius + (w - margin)  # counter-clockwise: the outside is on the right
    np.testing.assert_allclose(line.ey, -(w - margin), atol=1e-3)
    np.testing.assert_allclose(line.curvature, 1 / r_line, rtol=1e-3)
    np.testing.assert_allclose(line.v, math.sqrt(4.0 * r_line), rtol=1e-3)
    # The spline through the QP nodes has a tiny curvature ripple (~4e-4 relative) between nodes.
    assert np.max(np.abs(line.a)) < 0.05 * 3.0
    assert line.length == pytest.approx(2 * math.pi * r_line, rel=1e-4)
    capped = min_curvature_raceline(track, margin, a_lat_max=4.0, v_max=5.0)
    np.testing.assert_allclose(capped.v, 5.0)


def test_raceline_on_general_track(general: Track) -> None:
    margin = 0.35
    line = min_curvature_raceline(general, margin)
    center = general.position(np.arange(0, general.length, 0.2))
    assert bending_energy(line.xy) < 0.8 * bending_energy(center)
    lower, upper = line.info["alpha_bounds"]
    assert np.all(line.info["alpha"] >= lower - 1e-9) and np.all(line.info["alpha"] <= upper + 1e-9)
    wl, wr = general.widths(line.s_track)  # bounds hold at the nodes; the spline between them
    assert np.all(line.ey <= wl - margin + 0.01) and np.all(line.ey >= -(wr - margin) - 0.01)
    assert np.any(np.isclose(line.info["alpha"], upper)) and np.any(
        np.isclose(line.info["alpha"], lower)
    )
    assert line.v.max() <= 8.0 + 1e-9 and line.v.min() > 3.0
    assert np.all(line.v <= np.sqrt(5.0 / np.maximum(np.abs(line.curvature), 1e-9)) + 1e-6)
    assert np.all(line.a <= 3.0 + 1e-6) and np.all(line.a >= -5.0 - 1e-6)
    assert 15.0 < line.lap_time < 40.0
    squeezed = min_curvature_raceline(general, 1.2)  # wider than the half-width: the middle
    assert squeezed.info["status"] == "centerline" and squeezed.info["squeezed_m"] > 0
    wl, wr = general.widths(squeezed.s_track)
    assert np.max(np.abs(squeezed.ey - 0.5 * (wl - wr))) < 0.01


def test_velocity_profile_limits_and_seam() -> None:
    n, ds = 400, 0.25
    s = np.arange(n) * ds
    kappa = np.where((s > 30) & (s < 40), 0.5, 0.0)  # one tight corner on a 100 m loop
    args = (3.0, 2.0, 4.0, 10.0)
    v, a = velocity_profile(s, kappa, *args, length=n * ds)
    corner = kappa > 0
    np.testing.assert_allclose(v[corner], math.sqrt(3.0 / 0.5), rtol=1e-9)
    assert v.max() == pytest.approx(10.0)
    assert a.max() <= 2.0 + 1e-9 and a.min() >= -4.0 - 1e-9
    # Braking into the corner starts where v^2 = v_c^2 + 2 a_brake d.
    v_c = math.sqrt(6.0)
    d_brake = (10.0**2 - v_c**2) / (2 * 4.0)
    i_entry = np.flatnonzero(corner)[0]
    assert v[i_entry - int(d_brake / ds) - 2] == pytest.approx(10.0)
    # Rotating the loop (moving the seam) rotates the profile: no seam artefacts.
    v_rot, _ = velocity_profile(s, np.roll(kappa, 123), *args, length=n * ds)
    np.testing.assert_allclose(v_rot, np.roll(v, 123), atol=1e-9)


# ---------------------------------------------------------------------------- plotting
def test_plot_track_writes_png(tmp_path: Path, shipped: dict[str, Track]) -> None:
    track = shipped["oval"]
    out = plot_track(
        track, tmp_path / "sub" / "oval.png", raceline=min_curvature_raceline(track, 0.3)
    )
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert plot_track(track, tmp_path / "plain.png").stat().st_size > 10_000
