"""Importing real circuits (run by hand): `python benchmarks/bench_circuit_import.py [--json F]`.

For every circuit of `../shared/tracks` beside the repository, twice: as the file is (TUM
circuits at full scale, 2-5 km and 12 m wide) and at the scale it is raced at
(`Circuit.racing_scale`). Reports the smoothing fit (its noise estimate and the largest
distance of an input point from the fitted curve, against its tolerance), the widths narrowed
where a boundary would fold back, the import time, and the minimum-curvature raceline: solve
time, how it was found (`solved`, `iterate`, or the centreline fallback), its bending energy
against the centreline's, its smallest boundary clearance (the margin is 0.1 m at racing scale,
the racing scenarios' default) and its largest curvature against the centreline's.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from asrl_cli.worlds.circuits import find_circuits
from asrl_cli.worlds.raceline import min_curvature_raceline
from asrl_cli.worlds.track_io import import_centerline

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "tracks"
MARGIN_M = 0.1  # scenarios/base/racing.yaml world.raceline_margin_m, at racing scale


def measure(circuit, scale: float) -> dict[str, float | str]:
    """The figures of one circuit at one scale."""
    t0 = time.perf_counter()
    track = import_centerline(circuit.centerline, scale=scale)
    import_s = time.perf_counter() - t0
    fit = track.meta["fit"]
    margin = MARGIN_M * scale / circuit.racing_scale
    t0 = time.perf_counter()
    line = min_curvature_raceline(track, margin)
    raceline_s = time.perf_counter() - t0
    kappa_center = np.abs(track.curvature(track.table_s)).max()
    wl, wr = track.widths(line.s_track)
    clearance = float(np.min(np.minimum(wl - line.ey, wr + line.ey)))
    return {
        "circuit": circuit.label,
        "scale": scale,
        "length_m": track.length,
        "noise_m": fit["noise_m"],
        "max_deviation_m": fit["max_deviation_m"],
        "tolerance_m": fit["tolerance_m"],
        "narrowed_m": fit["narrowed_length_m"],
        "import_s": import_s,
        "raceline_s": raceline_s,
        "status": str(line.info["status"]),
        "energy_ratio": line.info["bending_energy"] / line.info["centerline_bending_energy"],
        "clearance_min_m": clearance,
        "margin_m": margin,
        "kappa_max_center": float(kappa_center),
        "kappa_max_raceline": float(np.abs(line.curvature).max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="also write the rows to this file")
    args = parser.parse_args()
    logging.disable(logging.WARNING)  # the importer's notes on narrowed widths, per circuit
    rows = []
    for circuit in find_circuits(SHARED):
        scales = sorted({1.0, circuit.racing_scale}, reverse=True)
        rows += [measure(circuit, scale) for scale in scales]
    print(
        f"{'circuit':<22} {'scale':>5} {'length m':>8} {'noise mm':>8} {'max dev mm':>10} "
        f"{'tol mm':>6} {'import s':>8} {'raceline s':>10} {'status':>8} {'energy':>6} "
        f"{'clear mm':>8} {'margin mm':>9} {'k max c':>7} {'k max r':>7}"
    )
    for r in rows:
        print(
            f"{r['circuit']:<22} {r['scale']:>5g} {r['length_m']:>8.0f} "
            f"{1e3 * r['noise_m']:>8.1f} {1e3 * r['max_deviation_m']:>10.1f} "
            f"{1e3 * r['tolerance_m']:>6.0f} {r['import_s']:>8.2f} {r['raceline_s']:>10.2f} "
            f"{r['status']:>8} {r['energy_ratio']:>6.3f} {1e3 * r['clearance_min_m']:>8.1f} "
            f"{1e3 * r['margin_m']:>9.0f} {r['kappa_max_center']:>7.3f} "
            f"{r['kappa_max_raceline']:>7.3f}"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
