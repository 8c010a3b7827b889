"""The racing wall rows predict themselves exactly on arcs: the h_next the CBF-QP constrains
equals the h measured after the simulated step, with the track context written anew there."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import asrl_cli

RADIUS = 8.0
CIRCLE = f"""asrl_track: 1
name: circle
width_m: {{left: 1.1, right: 1.1}}
start: {{x_m: 0.0, y_m: {-RADIUS}, heading_deg: 0.0}}
closure: strict
segments:
  - arc: {{radius_m: {RADIUS}, angle_deg: 360.0, direction: left}}
"""
WALLS = slice(0, 2)  # wall_left, wall_right


def _predicted(inner, u: np.ndarray) -> np.ndarray:
    """The wall rows' predicted h at the next step: the rows' h_next carries the barriers'
    robust margin subtracted (the tightened condition's left side), added back here."""
    margins = [b.robust_margin for b in inner.compiled.ego_plan.barriers[WALLS]]
    return inner._barrier_rows(u)[1][WALLS] + np.array(margins)


def _exact_frenet(xy: np.ndarray) -> tuple[float, float]:
    """s and ey of a point on the counter-clockwise circle (s = 0 at its lowest point)."""
    angle = math.atan2(xy[1], xy[0]) + math.pi / 2
    return RADIUS * (angle % (2 * math.pi)), RADIUS - float(np.hypot(*xy))


def _place(inner, s: float, ey: float, epsi: float, v: float) -> None:
    """Put the ego at (s, ey) with heading error epsi and speed v; context written there."""
    race = inner.race
    angle = s / RADIUS - math.pi / 2
    r = RADIUS - ey
    race.x[0, inner._p] = [r * math.cos(angle), r * math.sin(angle)]
    race.x[0, inner._psi] = angle + math.pi / 2 + epsi
    race.x[0, inner._v] = v
    race.x[0, inner._s], race.x[0, inner._ey] = s, ey
    inner._write_context()


def _one_step(inner, u: np.ndarray) -> None:
    """Simulate one control period with input u and reproject exactly onto the circle."""
    race = inner.race
    x = race.x[:1].copy()
    for _ in range(inner.sim_per_control):
        x = inner.model.step_batch(x, u[None, :], race.theta[:1])
    s_old = race.x[0, inner._s]
    s_new, ey_new = _exact_frenet(x[0, inner._p])
    x[0, inner._s] = s_old + ((s_new - s_old + math.pi * RADIUS) % (2 * math.pi * RADIUS))
    x[0, inner._s] -= math.pi * RADIUS
    x[0, inner._ey] = ey_new
    race.x[:1] = x
    inner._write_context()


@pytest.fixture(scope="module")
def circle_env(tmp_path_factory: pytest.TempPathFactory):
    path: Path = tmp_path_factory.mktemp("circle") / "circle.yaml"
    path.write_text(CIRCLE)
    env = asrl_cli.make(
        "racing_2opp",
        **{
            "world.track": str(path),
            "agents.opponents.count": "0",
            "safety.class_k.gamma": "fixed",
            "safety.class_k.value": "0.5",
        },
    )
    env.reset(seed=0)
    return env.unwrapped


@pytest.mark.parametrize(
    ("s", "ey", "epsi", "v", "u"),
    [
        (3.0, 0.2, 0.08, 5.0, (0.0, 0.05)),  # heading towards the left wall
        (20.0, -0.4, -0.1, 7.0, (-2.0, -0.1)),  # towards the right wall, braking
        (49.9, 0.0, 0.03, 3.0, (3.0, 0.2)),  # across the start line, full slip
    ],
)
def test_wall_prediction_is_exact_on_an_arc(circle_env, s, ey, epsi, v, u) -> None:
    inner = circle_env
    u = np.array(u, dtype=float)
    _place(inner, s, ey, epsi, v)
    h_now, h_pred = inner._barrier_rows(u)[0][WALLS].copy(), _predicted(inner, u)
    assert np.any(np.abs(h_pred - h_now) > 1e-3)  # the step changes h: a real test
    _one_step(inner, u)
    h_measured = inner._barrier_rows(u)[0][WALLS]
    np.testing.assert_allclose(h_measured, h_pred, atol=1e-6)


def test_frozen_heading_misses_on_the_arc(circle_env) -> None:
    """The same step with the heading held over it (track_curvature 0 in the wall rows, the
    paper's model) misses by ~kappa v dt: what the track_s context removes."""
    inner = circle_env
    u = np.zeros(2)
    _place(inner, 3.0, 0.2, 0.08, 5.0)
    for b in inner.compiled.ego_plan.barriers[:2]:
        inner.race.barrier_params[b.name][b.param_names.index("track_curvature")] = 0.0
    h_pred = _predicted(inner, u)
    _one_step(inner, u)
    miss = np.abs(inner._barrier_rows(u)[0][WALLS] - h_pred)
    assert miss.max() > 1e-3
