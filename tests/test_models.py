"""User-declared dynamics: integration sub-steps, and SQP refinement for barriers whose
one-step prediction is not affine in the input."""

from __future__ import annotations

import numpy as np
import pytest

import asrl_cli
from asrl_cli.envs.factory import compile_file
from asrl_cli.scenario.errors import ScenarioError
from asrl_cli.scenario.registry import shipped_dir

BASE = (shipped_dir("scenarios") / "base" / "navigation.yaml").resolve()

POINT_MODEL = """
asrl: 1
extends: {base}
name: point
agents:
  ego: {{dynamics: point, params: {{}}, safety: {{filter_model: {{}}}}}}
  others: {{dynamics: point, params: {{}}}}
dynamics:
  point:
    state: {{p: 2, v: 2}}
    input: {{a: 2}}
    params: {{a_max: 4.0, v_max: 6.0, kd: 0.0, ka: 0.0}}
    ode: {{p: "v", v: "a - 0.5 * v"}}
    bounds: {{a: ["-a_max", "a_max"], v: ["-v_max", "v_max"]}}
    integrator: euler
    dt_s: {dt}
"""


def test_model_substeps_integrate_within_the_world_step(tmp_path):
    path = tmp_path / "point.yaml"
    path.write_text(POINT_MODEL.format(base=BASE, dt=0.05))
    model = compile_file(str(path)).model
    x = np.array([[1.0, 2.0, 3.0, -1.0]])
    u = np.array([[0.5, 1.0]])
    theta = model.param_defaults[None]
    expected = x[0].copy()
    for _ in range(2):  # two explicit Euler steps of 0.05 s
        p, v = expected[:2], expected[2:]
        expected = np.concatenate([p + 0.05 * v, v + 0.05 * (u[0] - 0.5 * v)])
    np.testing.assert_allclose(model.step_batch(x, u, theta)[0], expected, rtol=1e-12)


def test_model_step_that_does_not_divide_the_world_step_is_refused(tmp_path):
    path = tmp_path / "point.yaml"
    path.write_text(POINT_MODEL.format(base=BASE, dt=0.03))
    with pytest.raises(ScenarioError) as err:
        compile_file(str(path))
    assert "dt_s: must divide the world step" in str(err.value)
    assert f"{path}:16:11:" in str(err.value)


UNICYCLE = {
    "dynamics.robot.model": "unicycle",
    "agents.ego.params": "{}",
    "agents.others.params": "{}",
    "agents.ego.safety.filter_model": "{}",
    "agents.ego.nominal.state_weights": "[10, 10, 0, 1]",
    "agents.others.nominal.state_weights": "[10, 10, 0, 1]",
    "safety.barriers.0.h": "dist - D_s",
    "safety.barriers.0.where": '{dist: "max(norm(ego.p - other.p), 1e-6)"}',
    "safety.class_k.gamma": "fixed",
    "safety.class_k.value": "0.3",
    "world.collision_distance_m": "2.0",
    "agents.others.safety": "{barriers: []}",
}


def test_sqp_refinement_reduces_the_linearisation_error():
    """Re-linearising at the solution makes the exact one-step condition hold more tightly."""
    errors = {}
    for sqp in (0, 3):
        env = asrl_cli.make(
            "navigation", **UNICYCLE, **{"safety.solver.sqp_iterations": sqp, "world.frame_skip": 1}
        )
        inner = env.unwrapped
        b = inner.compiled.ego_plan.barriers[0]
        assert not b.affine_in_u  # RK4 on a unicycle: h(x+) depends nonlinearly on u
        miss = []
        for seed in range(3):
            env.reset(seed=seed, options={"n_agents": 4})
            for _ in range(100):
                x = inner.ep.x.copy()
                _, _, term, trunc, _ = env.step(np.zeros(0, dtype=np.float32))
                res = inner.last_filter
                if not res.infeasible:
                    # Exact h(x+) at the applied input against the CBF condition.
                    k = inner.ep.n - 1
                    h, h_exact, _ = b.rows_batch(
                        x[0],
                        res.u,
                        x[1:],
                        inner.work.ego_params[b.name],
                        inner.ep.theta_filter,
                        inner.ep.theta[1:],
                    )
                    miss.append(np.max(np.maximum((1 - 0.3) * h[:k] - h_exact[:k], 0.0)))
                if term or trunc:
                    break
        errors[sqp] = float(np.sum(miss))
    assert errors[0] > 0  # the plain linearisation does miss
    assert errors[3] < 0.5 * errors[0]
