"""Racing on long tracks stays fast (run by hand): `python benchmarks/bench_racing_tracks.py`.

On the shipped `general` track (165 m), the paper's General1 (163 m) and the longest full-scale
TUM circuit (YasMarina, 5.5 km, 12 m wide), all read from `../shared/tracks` beside the
repository at run time: the import (smoothing fit + track), the minimum-curvature raceline, one
Frenet projection of 3 cars with their last s as hint, one width/heading/curvature lookup, and
the racing RL step with 3 cars and the built-in controller at gamma 0.5 (median and p95 of
300 steps, `asrl bench` style). Lookups and the step should not grow with the track length.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from asrl_cli.evaluation.bench import bench_scenario
from asrl_cli.worlds.circuits import find_circuits
from asrl_cli.worlds.raceline import min_curvature_raceline
from asrl_cli.worlds.track_files import read_track
from asrl_cli.worlds.track_io import import_centerline, save_track_yaml

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "tracks"


def timed(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of one call, microseconds."""
    for _ in range(20):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e6)
    return statistics.median(samples)


def tracks(folder: Path) -> dict[str, Path]:
    """general, General1 and the longest TUM circuit as track files (imported into folder)."""
    circuits = {c.label: c for c in find_circuits(SHARED)}
    tum = [c for c in circuits.values() if c.layout == "tum"]
    longest = max(tum, key=lambda c: import_centerline(c.centerline).length)
    out = {"general": ROOT / "tracks" / "general.yaml"}
    for label, circuit in (("General1", circuits["asrl_paper/General1"]), (longest.label, longest)):
        t0 = time.perf_counter()
        track = import_centerline(circuit.centerline, raceline=circuit.raceline)
        print(f"{label}: import {time.perf_counter() - t0:.2f} s, {track.length:.0f} m")
        out[label] = save_track_yaml(track, folder / f"{circuit.name}.yaml")
    return out


def measure(path: Path, steps: int) -> dict[str, float | str]:
    """The figures of one track file."""
    t0 = time.perf_counter()
    track = read_track(path)
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    line = min_curvature_raceline(track, 0.35 * track.size_factor)
    raceline_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    s = rng.uniform(0, track.length, 3)
    xy = track.to_cartesian(s + 0.3, rng.uniform(-0.5, 0.5, 3))
    step = bench_scenario("racing_2opp", [3], steps, 0.5, overrides=[f"world.track={path}"])[0]
    return {
        "length_m": track.length,
        "load_s": load_s,
        "raceline_s": raceline_s,
        "raceline_status": line.info["status"],
        "frenet_3_cars_us": timed(lambda: track.to_frenet(xy, s_hint=s), 2000),
        "lookups_3_cars_us": timed(
            lambda: (track.widths(s), track.heading(s), track.curvature(s)), 2000
        ),
        "rl_step_ms_median": step["rl_step_ms_median"],
        "rl_step_ms_p95": step["rl_step_ms_p95"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = {label: measure(path, args.steps) for label, path in tracks(Path(tmp)).items()}
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        f"\n{'track':>20} {'length m':>9} {'load s':>7} {'raceline s':>10} {'frenet us':>9}"
        f" {'lookup us':>9} {'RL step ms':>10} {'p95':>6}"
    )
    for label, r in rows.items():
        print(
            f"{label:>20} {r['length_m']:>9.0f} {r['load_s']:>7.2f} {r['raceline_s']:>10.2f}"
            f" {r['frenet_3_cars_us']:>9.1f} {r['lookups_3_cars_us']:>9.1f}"
            f" {r['rl_step_ms_median']:>10.2f} {r['rl_step_ms_p95']:>6.2f}"
        )


if __name__ == "__main__":
    main()
