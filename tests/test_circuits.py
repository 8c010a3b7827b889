"""Every real circuit of `../shared/tracks` (beside the repository: F1TENTH, TUM, and the paper's
General1) imports, gets its raceline, races two episodes and draws to a PNG.

The data is read from there at run time and never copied into the repository. Full-scale TUM
circuits are raced at their `racing_scale` (0.2, F1TENTH-like widths).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

import asrl_cli
from asrl_cli.envs.racing import OUTCOMES
from asrl_cli.evaluation.runner import BuiltinController, run_episodes, summarize
from asrl_cli.worlds.circuits import Circuit, find_circuits
from asrl_cli.worlds.raceline import bending_energy, min_curvature_raceline
from asrl_cli.worlds.track import Track
from asrl_cli.worlds.track_commands import show_track
from asrl_cli.worlds.track_files import read_track
from asrl_cli.worlds.track_io import import_centerline, save_track_yaml

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "tracks"
CIRCUITS = {c.label: c for c in find_circuits(SHARED)}
MARGIN_M = 0.35  # the racing scenarios' raceline margin


def test_the_shared_circuits_are_there() -> None:
    assert SHARED.is_dir(), f"{SHARED} is missing: CI checks out the track data beside the repo"
    assert "asrl_paper/General1" in CIRCUITS and len(CIRCUITS) >= 14
    assert {c.layout for c in CIRCUITS.values()} == {"f1tenth", "tum"}


@cache
def imported(label: str, folder: str) -> tuple[Track, Path, Path]:
    """The imported circuit, and as track files without and with its own raceline (if any)."""
    circuit: Circuit = CIRCUITS[label]
    name = label.replace("/", "_")
    track = import_centerline(
        circuit.centerline, scale=circuit.racing_scale, raceline=circuit.raceline
    )
    given = save_track_yaml(track, Path(folder) / f"{name}_given.yaml")
    track.raceline, raceline = None, track.raceline
    plain = save_track_yaml(track, Path(folder) / f"{name}.yaml")
    track.raceline = raceline
    return track, plain, given


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(tmp_path_factory.mktemp("circuits"))


@pytest.mark.parametrize("label", sorted(CIRCUITS))
def test_circuit_imports_within_its_tolerance(label: str, folder: str) -> None:
    fit, plain, given = imported(label, folder)
    report = fit.meta["fit"]
    assert report["max_deviation_m"] <= report["tolerance_m"] + 1e-9
    track = read_track(plain)
    assert track.length == pytest.approx(fit.length, rel=1e-4)  # the file keeps the fit
    assert track.raceline is None
    with_raceline = read_track(given)
    assert (with_raceline.raceline is not None) == (CIRCUITS[label].raceline is not None)


@pytest.mark.parametrize("label", sorted(CIRCUITS))
def test_circuit_raceline_bends_less_and_keeps_its_margin(label: str, folder: str) -> None:
    track = read_track(imported(label, folder)[1])
    margin = MARGIN_M * track.size_factor
    line = min_curvature_raceline(track, margin)
    assert line.info["status"] == "solved"
    center = track.position(np.arange(0, track.length, 0.2 * track.size_factor))
    assert bending_energy(line.xy) < 0.9 * bending_energy(center)
    s = np.linspace(0, track.length, 20000, endpoint=False)
    assert np.percentile(np.abs(line.curvature), 95) < np.percentile(np.abs(track.curvature(s)), 95)
    s_line, ey = track.to_frenet(line.xy)
    wl, wr = track.widths(s_line)
    tol = 1e-3 * track.size_factor  # a mm (at F1TENTH scale): the bounds hold between nodes too
    assert np.all(ey <= wl - margin + tol) and np.all(ey >= -(wr - margin) - tol)


@pytest.mark.parametrize("label", sorted(CIRCUITS))
def test_circuit_races_two_episodes(label: str, folder: str) -> None:
    env = asrl_cli.make(
        "racing_2opp",
        **{
            "world.track": str(imported(label, folder)[1]),
            "world.timeout_s": "6.0",  # CI-sized: 60 decisions an episode at most
            "safety.class_k.gamma": "fixed",
            "safety.class_k.value": "0.5",
        },
    )
    records = run_episodes(env, BuiltinController(env), [0, 1])
    for rec in records:
        assert sum(rec.extras[o] for o in OUTCOMES) == 1.0, rec.extras  # exactly one outcome
        assert rec.length_steps > 0 and 1 <= rec.extras["rank"] <= 3
    summary = summarize(
        records,
        seed=0,
        scenario_sha256="",
        controller="S-CBF",
        domain_metrics=env.unwrapped.metrics.summary,
    )
    assert sum(summary[f"{o}_rate"] for o in OUTCOMES) == pytest.approx(1.0)


@pytest.mark.parametrize("label", sorted(CIRCUITS))
def test_circuit_draws_to_png(label: str, folder: str, tmp_path: Path) -> None:
    out = show_track(imported(label, folder)[2], tmp_path / "circuit.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
