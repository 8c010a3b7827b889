"""Static obstacles of the navigation plane: placed once per episode, tested for entry, and seen
by barriers (`for_each: obstacle`) as circles.

A disc is its own circle; a polygon is tested as the polygon and enters barriers as its bounding
circle (the vertices' mean, the farthest vertex from it), so a barrier that keeps a robot out
of that circle keeps it out of the polygon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from asrl_cli.scenario.schema import CircleObstacle, PolygonObstacle


@dataclass
class Obstacles:
    """One episode's obstacles."""

    circles: np.ndarray  # (k, 3): centre x, y and radius, as barriers see every obstacle
    polygons: list[np.ndarray | None]  # per obstacle: (m, 2) vertices, None for a disc

    @property
    def count(self) -> int:
        return len(self.polygons)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(n, k) distance of each point from each obstacle's boundary, negative inside."""
        points = np.atleast_2d(points)
        out = np.empty((points.shape[0], self.count))
        for j, poly in enumerate(self.polygons):
            if poly is None:
                centre, r = self.circles[j, :2], self.circles[j, 2]
                out[:, j] = np.linalg.norm(points - centre, axis=1) - r
            else:
                out[:, j] = _polygon_signed_distance(points, poly)
        return out

    def contains(self, point: np.ndarray) -> bool:
        """Whether the point is inside (or on) some obstacle."""
        return bool(self.count) and bool((self.signed_distance(point) <= 0).any())


def place(specs: list[CircleObstacle | PolygonObstacle], rng: np.random.Generator, sample):
    """Draw every obstacle's sampled values, in the order listed (`sample` draws one field)."""
    circles, polygons = np.zeros((len(specs), 3)), []
    for j, spec in enumerate(specs):
        if isinstance(spec, CircleObstacle):
            circles[j] = [sample(spec.p[0], rng), sample(spec.p[1], rng), sample(spec.r, rng)]
            polygons.append(None)
            continue
        offset = np.array([sample(spec.offset[0], rng), sample(spec.offset[1], rng)])
        vertices = np.asarray(spec.polygon, dtype=float) + offset
        centre = vertices.mean(axis=0)
        circles[j] = [*centre, np.linalg.norm(vertices - centre, axis=1).max()]
        polygons.append(vertices)
    return Obstacles(circles, polygons)


def _polygon_signed_distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distance to the polygon's edges, negative inside (even-odd rule)."""
    a, b = vertices, np.roll(vertices, -1, axis=0)
    ab = b - a  # (m, 2)
    ap = points[:, None, :] - a[None]  # (n, m, 2)
    t = np.clip(np.einsum("nmi,mi->nm", ap, ab) / np.maximum((ab * ab).sum(1), 1e-300), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    distance = np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)
    # A ray from the point towards +x crosses the edges that straddle its y, right of it.
    y, x = points[:, 1:2], points[:, 0:1]
    straddles = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[None, :, 0] + (y - a[None, :, 1]) * ab[None, :, 0] / ab[None, :, 1]
    inside = (straddles & (x < x_cross)).sum(axis=1) % 2 == 1
    return np.where(inside, -distance, distance)
