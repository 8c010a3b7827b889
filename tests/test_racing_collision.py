"""Racing collision geometry and LiDAR against shapely oracles."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from asrl_cli.worlds.collision import (
    TrackSegments,
    boundary_clearance,
    car_collisions,
    footprint_corners,
    pairwise_overlaps,
    rectangles_overlap,
    segment_segment_distance,
)
from asrl_cli.worlds.lidar import Lidar
from asrl_cli.worlds.track import Track
from asrl_cli.worlds.track_files import read_track

TRACKS_DIR = Path(__file__).resolve().parents[1] / "tracks"
SHIPPED = sorted(p.stem for p in TRACKS_DIR.glob("*.yaml"))


@cache
def track(name: str) -> Track:
    return read_track(TRACKS_DIR / f"{name}.yaml")


def polygon(x: float, y: float, psi: float, length: float, width: float) -> shapely.Polygon:
    return shapely.Polygon(footprint_corners(x, y, psi, length, width))


coord = st.floats(-1.0, 1.0, allow_nan=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
extent = st.floats(0.05, 1.0, allow_nan=False)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(coord, coord, angle, coord, coord, angle, extent, extent, extent, extent)
def test_sat_matches_shapely(x1, y1, p1, x2, y2, p2, l1, w1, l2, w2):
    a, b = polygon(x1, y1, p1, l1, w1), polygon(x2, y2, p2, l2, w2)
    # Skip pairs that merely graze each other: there rounding decides either way.
    gap = a.distance(b)
    assume(gap > 1e-9 or a.intersection(b).area > 1e-12)
    got = rectangles_overlap([x1, y1], p1, [x2, y2], p2, l1, w1, l2, w2)
    assert bool(got) == a.intersects(b)


def test_sat_vectorised_batch():
    rng = np.random.default_rng(3)
    n = 3000
    ca, cb = rng.uniform(-0.8, 0.8, (n, 2)), rng.uniform(-0.8, 0.8, (n, 2))
    pa, pb = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    got = rectangles_overlap(ca, pa, cb, pb)
    pa_ = shapely.polygons(footprint_corners(ca[:, 0], ca[:, 1], pa))
    pb_ = shapely.polygons(footprint_corners(cb[:, 0], cb[:, 1], pb))
    assert np.array_equal(got, shapely.intersects(pa_, pb_))
    assert 0.1 < got.mean() < 0.9  # both outcomes well represented


def test_footprint_and_pairwise():
    c = footprint_corners(1.0, 2.0, 0.3, 0.58, 0.31)
    poly = shapely.Polygon(c)
    assert poly.area == pytest.approx(0.58 * 0.31)
    assert poly.centroid.x == pytest.approx(1.0) and poly.centroid.y == pytest.approx(2.0)
    assert shapely.LinearRing(c).is_ccw
    poses = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [5.0, 0.0, 1.0], [5.0, 0.2, -1.0]])
    m = pairwise_overlaps(poses)
    assert np.array_equal(m, m.T) and not m.diagonal().any()
    assert car_collisions(poses).tolist() == [True, True, True, True]
    assert not car_collisions(poses[[0, 2]]).any()


def test_segment_distance_matches_shapely():
    rng = np.random.default_rng(5)
    p0, p1, q0, q1 = (rng.uniform(-1, 1, (500, 2)) for _ in range(4))
    got = segment_segment_distance(p0, p1, q0, q1)
    a = shapely.linestrings(np.stack([p0, p1], axis=1))
    b = shapely.linestrings(np.stack([q0, q1], axis=1))
    np.testing.assert_allclose(got, shapely.distance(a, b), atol=1e-12)


def random_poses(tr: Track, rng: np.random.Generator, n: int, beyond_m: float) -> np.ndarray:
    """Poses across the track, up to ``beyond_m`` past either boundary, roughly along it."""
    s = rng.uniform(0.0, tr.length, n)
    wl, wr = tr.widths(s)
    e = rng.uniform(-wr - beyond_m, wl + beyond_m)
    xy = tr.to_cartesian(s, e)
    return np.column_stack([xy, tr.heading(s) + rng.uniform(-1.2, 1.2, n)]), s


@pytest.mark.parametrize("name", SHIPPED)
def test_boundary_clearance_matches_shapely(name):
    tr = track(name)
    segs = TrackSegments(tr)
    rng = np.random.default_rng(11)
    poses, s = random_poses(tr, rng, 400, beyond_m=0.5)
    got = boundary_clearance(segs, poses, s + rng.uniform(-0.3, 0.3, len(s)))
    polys = shapely.polygons(footprint_corners(poses[:, 0], poses[:, 1], poses[:, 2]))
    np.testing.assert_allclose(got.left, shapely.distance(polys, tr.left_boundary), atol=1e-9)
    np.testing.assert_allclose(got.right, shapely.distance(polys, tr.right_boundary), atol=1e-9)
    inside = shapely.contains_properly(tr.drivable_area, polys)
    assert np.array_equal(got.contact, ~inside)
    assert 0.2 < inside.mean() < 0.9
    # Positive clearance is the distance to the nearer boundary.
    ok = ~got.contact
    np.testing.assert_allclose(got.signed[ok], np.minimum(got.left, got.right)[ok], atol=1e-12)
    # Penetration depth: the farthest corner outside the track, measured to the boundary.
    corners = footprint_corners(poses[:, 0], poses[:, 1], poses[:, 2])
    pts = shapely.points(corners)
    both = shapely.union(tr.left_boundary, tr.right_boundary)
    out = ~shapely.covers(tr.drivable_area, pts)
    depth = np.where(out, shapely.distance(pts, both), 0.0).max(axis=1)
    deep = out.any(axis=1)
    np.testing.assert_allclose(-got.signed[deep], depth[deep], atol=1e-9)
    assert np.all(got.signed[got.contact & ~deep] == 0.0)


def lidar_oracle(
    tr: Track, pose: np.ndarray, angles: np.ndarray, max_range: float, others: np.ndarray | None
) -> np.ndarray:
    """Distance along each ray to its first intersection with boundaries or car outlines."""
    parts = [tr.left_boundary, tr.right_boundary]
    if others is not None:
        polys = shapely.polygons(footprint_corners(others[:, 0], others[:, 1], others[:, 2]))
        parts += list(shapely.boundary(polys))
    geom = shapely.union_all(parts)
    origin = pose[:2]
    ends = origin + max_range * np.column_stack([np.cos(angles), np.sin(angles)])
    rays = shapely.linestrings(np.stack([np.tile(origin, (len(angles), 1)), ends], axis=1))
    hits = shapely.intersection(rays, geom)
    dist = shapely.distance(shapely.Point(origin), hits)
    return np.where(shapely.is_empty(hits), max_range, dist)


@pytest.mark.parametrize("name", SHIPPED)
def test_lidar_matches_shapely(name):
    tr = track(name)
    lidar = Lidar(tr)
    rng = np.random.default_rng(17)
    poses, s = random_poses(tr, rng, 6, beyond_m=-0.2)
    for k, pose in enumerate(poses):
        others = None
        if k % 2:  # two cars ahead, one on each side
            sa = s[k] + np.array([1.5, 3.0])
            others = np.column_stack([tr.to_cartesian(sa, [0.4, -0.4]), tr.heading(sa)])
        ranges = lidar.scan(pose, others)
        assert ranges.shape == (1080,)
        beams = rng.choice(1080, 120, replace=False)
        beams[:2] = (0, 1079)  # both ends of the field of view
        want = lidar_oracle(tr, pose, pose[2] + lidar.angles[beams], lidar.max_range_m, others)
        np.testing.assert_allclose(ranges[beams], want, atol=1e-9)


def test_lidar_short_range_caps():
    tr = track("general")
    lidar = Lidar(tr, n_beams=361, fov_rad=np.pi, max_range_m=1.5)
    pose = np.array([*tr.position(5.0), tr.heading(5.0)])
    ranges = lidar.scan(pose)
    assert ranges.max() == 1.5  # straight ahead sees nothing within 1.5 m
    want = lidar_oracle(tr, pose, pose[2] + lidar.angles, 1.5, None)
    np.testing.assert_allclose(ranges, want, atol=1e-9)


def test_lidar_occlusion_culling_changes_nothing():
    tr = track("hairpins")  # legs close together: far chunks are often in view
    culled, plain = Lidar(tr, near_m=0.5), Lidar(tr, near_m=1e9)
    rng = np.random.default_rng(23)
    poses, _ = random_poses(tr, rng, 20, beyond_m=-0.2)
    for pose in poses:
        np.testing.assert_array_equal(culled.scan(pose), plain.scan(pose))
