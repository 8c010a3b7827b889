"""How well the racing ego's wall barriers predict themselves, and how often they end an RL step
negative (run by hand): `python benchmarks/bench_barrier_prediction.py [--steps 600]
[--tracks general,General1,all] [--variants frozen,track_s] [--json]`.

The CBF-QP enforces h_next >= (1 - gamma) h with h_next predicted by the filter model over one
control period. With the built-in controller at gamma 0.5 and two opponents (racing_2opp),
per track and variant:

- the wall rows' prediction miss |h measured after the step - h predicted| at the applied
  input, on the straightest and the most curved quarter of the control steps;
- the share of RL steps that end with a wall row h < 0 (and with any active row, opponents
  included) among the RL steps whose QPs were all feasible without slack (and over all).

Variants: ``track_s`` is the shipped scenario (the track heading advanced along s from the
context's knot, in the model and the wall rows); ``frozen`` rewrites the car model and the wall
rows to the frozen heading and widths they had before (held over the step). Tracks:
`general`, and with `all` every circuit of `../shared/tracks` beside the repository (F1TENTH
ones as they are, full-scale TUM ones at scale 0.2, so the narrowest width is ~2 m as on the
F1TENTH circuits), imported at run time into a temporary folder; `General1` is the paper's.
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
from pathlib import Path

import numpy as np

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController
from asrl_cli.model.dynamics import LIBRARY
from asrl_cli.scenario.registry import shipped_dir
from asrl_cli.worlds.circuits import find_circuits
from asrl_cli.worlds.track_io import import_centerline, save_track_yaml

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "tracks"
WALL_ROWS = slice(0, 2)  # wall_left, wall_right come first in the shipped racing scenarios
ADVANCED = {  # the wall rows' context terms -> the frozen form they had before
    "track_heading + track_curvature * (ego.s - track_s)": "track_heading",
    "width_left + width_left_rate * (ego.s - track_s)": "width_left",
    "width_right + width_right_rate * (ego.s - track_s)": "width_right",
}
# h rides at 0 where the raceline (margin 0.35 m) touches the wall rows' boundary (margin
# 0.35 m), and the filter's SQP accepts rows met within 1e-6 (SQP_TOL): a count of h < 0 also
# counts that; these count h below -1 um, -10 um and -1 mm.
TOLERANCES = (1e-6, 1e-5, 1e-3)
ADVANCED_MODEL = "(track_heading + track_curvature * (s - track_s))"


def frozen_scenario(folder: Path) -> Path:
    """racing_2opp with the frozen-heading car model and wall rows (the code before track_s)."""
    model = (LIBRARY / "kinematic_bicycle_frenet.yaml").read_text()
    assert model.count(ADVANCED_MODEL) == 2, "the car model no longer advances the heading"
    (folder / "frozen_car.yaml").write_text(model.replace(ADVANCED_MODEL, "track_heading"))
    base = (shipped_dir("scenarios") / "base" / "racing.yaml").read_text()
    for advanced, frozen in ADVANCED.items():
        assert base.count(advanced) >= 1, f"the wall rows no longer use {advanced!r}"
        base = base.replace(advanced, frozen)
    base = re.sub(r"model: kinematic_bicycle_frenet", f"model: {folder / 'frozen_car.yaml'}", base)
    base = base.replace("name: racing_base", "name: racing_frozen_heading")
    path = folder / "racing_frozen.yaml"
    path.write_text(base)
    return path


def track_files(folder: Path, which: list[str]) -> dict[str, str]:
    """Track name -> file (shipped names as they are, circuits imported into folder)."""
    out: dict[str, str] = {}
    circuits = {c.name if c.layout != "tum" else f"{c.name}_tum": c for c in find_circuits(SHARED)}
    for name in which:
        if name == "all":
            for label in sorted(circuits):
                out.update(track_files(folder, [label]))
        elif name in circuits:
            c = circuits[name]
            track = import_centerline(c.centerline, scale=c.racing_scale)
            out[name] = str(save_track_yaml(track, folder / f"{name}.yaml"))
        else:
            out[name] = name
    return out


def measure(scenario: str, track: str, steps: int) -> dict[str, float]:
    over = ["safety.class_k.gamma=fixed", "safety.class_k.value=0.5", f"world.track={track}"]
    env = env_from_compiled(compile_file(scenario, over))
    inner, controller = env.unwrapped, BuiltinController(env)
    ego_filter = inner._filter
    pending: list[tuple[int, np.ndarray]] = []  # (control step, its prediction)
    # The rows' h_next is the tightened condition's left side: the margin is added back.
    margins = np.array([b.robust_margin for b in inner.compiled.ego_plan.barriers[WALL_ROWS]])
    misses, curvature = [], []

    def predicting_filter(u_nom, gamma):
        # Called after the track context of the state is written, once a control step (if a
        # step calls it again, its last call is the prediction that counts).
        step = inner.race.steps
        if pending and pending[0][0] != step:
            h_now = inner._barrier_rows(u_nom)[0][WALL_ROWS]  # h does not depend on u
            misses.append(h_now - pending.pop()[1])
            curvature.append(abs(inner._t_curv[inner._idx(inner._track_s()[0])]))
        res = ego_filter(u_nom, gamma)
        predicted = inner._barrier_rows(res.u)[1][WALL_ROWS] + margins  # at the applied input
        pending[:] = [(step, predicted)]
        return res

    inner._filter = predicting_filter
    feasible = wall_neg = any_neg = wall_neg_all = any_neg_all = 0
    below = dict.fromkeys(TOLERANCES, 0)  # wall h < -tol, slack-free steps
    obs, _ = env.reset(seed=0)
    episode = 0
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(controller.act(obs))
        if info["steps"] % inner.control_per_rl != 0 or terminated:
            pending.clear()  # a cut-short step: its prediction was not followed by a step
        wall = bool(np.any(info["h"][WALL_ROWS] < 0))
        wall_neg_all += wall
        any_neg_all += info["h_min"] < 0
        if info["qp_infeasible"] == 0:
            feasible += 1
            wall_neg += wall
            any_neg += info["h_min"] < 0
            for tol in TOLERANCES:
                below[tol] += bool(np.any(info["h"][WALL_ROWS] < -tol))
        if terminated or truncated:
            pending.clear()
            episode += 1
            obs, _ = env.reset(seed=episode)
    miss, kappa = np.abs(np.array(misses)), np.array(curvature)
    low, high = np.percentile(kappa, [25, 75])
    return {
        "rl_steps": steps,
        "episodes": episode,
        "feasible_steps": feasible,
        "wall_h_negative_rate": wall_neg / max(feasible, 1),
        "any_h_negative_rate": any_neg / max(feasible, 1),
        "wall_h_negative_rate_all_steps": wall_neg_all / steps,
        "any_h_negative_rate_all_steps": any_neg_all / steps,
        **{f"wall_h_below_-{tol:g}_rate": below[tol] / max(feasible, 1) for tol in TOLERANCES},
        "miss_straight": float(miss[kappa <= low].mean()),
        "miss_curved": float(miss[kappa >= high].mean()),
        "kappa_curved": float(high),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--tracks", default="general")
    parser.add_argument("--variants", default="frozen,track_s")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        scenarios = {"frozen": str(frozen_scenario(folder)), "track_s": "racing_2opp"}
        for name, path in track_files(folder, args.tracks.split(",")).items():
            for variant in args.variants.split(","):
                row = {"track": name, "variant": variant}
                row.update(measure(scenarios[variant], path, args.steps))
                rows.append(row)
                print(
                    f"{name:>16} {variant:>8}: wall h<0 {row['wall_h_negative_rate']:.3f}"
                    f" (< -1um {row['wall_h_below_-1e-06_rate']:.3f}, < -10um"
                    f" {row['wall_h_below_-1e-05_rate']:.3f}, < -1mm"
                    f" {row['wall_h_below_-0.001_rate']:.3f}; all rows"
                    f" {row['any_h_negative_rate']:.3f}) of {row['feasible_steps']} slack-free"
                    f" RL steps; all steps {row['wall_h_negative_rate_all_steps']:.3f};"
                    f" miss straight {row['miss_straight']:.4f}, curved"
                    f" (|kappa| >= {row['kappa_curved']:.3f}) {row['miss_curved']:.4f}",
                    flush=True,
                )
    if args.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
