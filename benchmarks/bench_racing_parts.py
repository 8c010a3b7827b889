"""Racing building blocks, timed one call at a time (run by hand):
`python benchmarks/bench_racing_parts.py [--track general] [--repeats 2000]`.

Times, on realistic inputs (cars spread along the raceline of the track):
SAT overlap for 9 cars (all 36 pairs), exact footprint-boundary clearance for 9 cars, one
1080-beam LiDAR scan (walls only, and with 8 other cars), one lattice replan (165 candidates,
two opponents), pure pursuit for 8 opponents, and a local-plan action for one ego. Prints median
and 90th-percentile microseconds per call, and JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from asrl_cli.behaviours.lattice import LatticePlanner
from asrl_cli.behaviours.local_plan import FrenetLocalPlanner
from asrl_cli.behaviours.pure_pursuit import PurePursuit
from asrl_cli.worlds.collision import TrackSegments, boundary_clearance, car_collisions
from asrl_cli.worlds.lidar import Lidar
from asrl_cli.worlds.raceline import min_curvature_raceline
from asrl_cli.worlds.track_files import read_track

TRACKS = Path(__file__).resolve().parents[1] / "tracks"


def timed(fn: Callable[[], object], repeats: int) -> dict[str, float]:
    """Median and p90 wall time of single calls, microseconds (after a short warm-up)."""
    for _ in range(min(50, repeats)):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e6)
    samples.sort()
    return {"median_us": statistics.median(samples), "p90_us": samples[int(0.9 * len(samples))]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--track", default="general")
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args()

    track = read_track(TRACKS / f"{args.track}.yaml")
    rl = min_curvature_raceline(track, 0.35)
    segments = TrackSegments(track)
    lidar = Lidar(track, segments=segments)
    rng = np.random.default_rng(0)
    # Nine cars a few metres apart on the raceline, slightly off it.
    idx = (np.arange(9) * 18 + 5) % len(rl.x)
    poses = np.column_stack([rl.x[idx], rl.y[idx], rl.heading[idx]])
    poses[:, :2] += rng.normal(0.0, 0.1, (9, 2))
    s9, _ = track.to_frenet(poses[:, :2])
    speeds = rl.v[idx] * 0.6
    pp = PurePursuit(rl)
    lattice = LatticePlanner(track, rl)
    opponents = np.column_stack([poses[1:3], speeds[1:3]])
    ego, v_ego, s_ego = poses[0], float(speeds[0]), float(s9[0])
    lattice.plan(ego, v_ego, opponents, s_ego)  # a previous plan, so similarity is costed
    local = FrenetLocalPlanner(track)
    action = np.array([[0.3, 0.5]])

    results = {
        "sat_9_cars": timed(lambda: car_collisions(poses), args.repeats),
        "boundary_clearance_9_cars": timed(
            lambda: boundary_clearance(segments, poses, s9), args.repeats
        ),
        "lidar_scan_1080": timed(lambda: lidar.scan(ego), args.repeats),
        "lidar_scan_1080_with_8_cars": timed(lambda: lidar.scan(ego, poses[1:]), args.repeats),
        "lattice_replan_165": timed(
            lambda: lattice.plan(ego, v_ego, opponents, s_ego), args.repeats
        ),
        "pure_pursuit_8_opponents": timed(lambda: pp.act(poses[1:], speeds[1:], 0.6), args.repeats),
        "local_plan_action_1_ego": timed(
            lambda: local.act(ego[None], [v_ego], action, [s_ego]), args.repeats
        ),
    }
    if args.json:
        print(json.dumps({"track": args.track, **results}, indent=2))
        return
    print(f"track {args.track} ({track.length:.1f} m), {args.repeats} calls each")
    for name, r in results.items():
        print(f"  {name:30s} median {r['median_us']:8.1f} us   p90 {r['p90_us']:8.1f} us")


if __name__ == "__main__":
    main()
