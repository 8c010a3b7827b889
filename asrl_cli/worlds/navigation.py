"""The navigation plane: where robots start and aim, and when they touch."""

from __future__ import annotations

import numpy as np

from asrl_cli.scenario.schema import NavigationWorld
from asrl_cli.worlds.obstacles import Obstacles


def border_point(rng: np.random.Generator, size: float) -> np.ndarray:
    """A point on the border of [0, size]^2: one coordinate on an edge, the other uniform."""
    free, edge = rng.uniform(0.0, size), rng.choice([0.0, size])
    return np.array([edge, free]) if rng.random() < 0.5 else np.array([free, edge])


def spawn(
    rng: np.random.Generator, n: int, world: NavigationWorld, obstacles: Obstacles | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals on the border, by rejection sampling with the declared separations (and
    `obstacle_clearance_m` outside every obstacle).

    After `sample_tries` failed draws the last draw is kept (as the authors' sampler does), so a
    crowded setting still produces an episode; the separations are then best-effort.
    """
    starts, goals = np.zeros((n, 2)), np.zeros((n, 2))

    def clear(point: np.ndarray) -> bool:
        if obstacles is None or not obstacles.count:
            return True
        return bool(obstacles.signed_distance(point).min() >= world.obstacle_clearance_m)

    for i in range(n):
        for _ in range(world.sample_tries):
            s = border_point(rng, world.arena_m)
            if not clear(s):
                continue
            if i == 0 or np.min(np.linalg.norm(starts[:i] - s, axis=1)) >= world.start_separation_m:
                break
        starts[i] = s
        for _ in range(world.sample_tries):
            g = border_point(rng, world.arena_m)
            far_from_start = np.linalg.norm(g - s) >= world.goal_distance_from_start_m
            apart = (
                i == 0 or np.min(np.linalg.norm(goals[:i] - g, axis=1)) >= world.goal_separation_m
            )
            if far_from_start and apart and clear(g):
                break
        goals[i] = g
    return starts, goals


def distances_to(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points - origin, axis=-1)
