"""Higher-order barriers (issue 12, part 7): the distance barrier |p_e - p_o|^2 - r^2 on a double
integrator with euler, which the input reaches only after two steps, is refused as an order-1
barrier with the fix named, and as `order: 2` (the discrete high-order CBF) keeps h >= 0 on
feasible steps against model-exact neighbours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.envs.factory import compile_file
from asrl_cli.safety.filter import SafetyFilter

runner = CliRunner()

SCENARIO = """\
asrl: 1
name: distance
world: {kind: navigation, n_agents: {uniform_int: [3, 5]}}
dynamics:
  robot: {model: double_integrator}
agents:
  ego:
    dynamics: robot
    safety: {barriers: [distance]}
  others:
    dynamics: robot
    safety: {barriers: [distance], gamma: 0.8}
safety:
  barriers:
    - name: distance
      for_each: other
      where:
        dp: "ego.p - other.p"
      h: "dot(dp, dp) - r^2"
      params: {r: 5.0}
      gamma: agents
      order: 2
  class_k: {gamma: fixed, value: 0.5}
"""


def _write(tmp_path: Path, text: str = SCENARIO) -> Path:
    path = tmp_path / "distance.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("inner_gamma", [1.0, 0.3])
def test_order_2_distance_barrier_keeps_h_nonnegative_on_feasible_steps(tmp_path, inner_gamma):
    """Neighbours move exactly as the filter predicts (zero input), the nominal input drives
    the ego at them. From states where h >= 0 and psi_1 >= 0, as long as every step so far met
    the QP without slack, h and psi_1 stay >= 0 (the discrete high-order CBF's invariance)."""
    inner = f"safety.barriers.0.inner=[{{gamma: {inner_gamma}}}]"
    compiled = compile_file(str(_write(tmp_path)), [inner])
    model, b = compiled.model, compiled.ego_plan.barriers[0]
    assert b.order == 2 and not b.affine_in_u  # quadratic in u: linearised (convex: a bound)
    k = 3
    filt = SafetyFilter.for_barriers(
        compiled.spec.safety, model.nu, [b], [k], compiled.gamma_groups, forms=compiled.forms
    )
    theta = model.param_defaults
    _, _, u_lo, u_hi = model.bounds(theta)
    filt.set_input_bounds(u_lo, u_hi)
    tb, th = np.tile(b.param_defaults, (k, 1)), np.tile(theta, (k, 1))
    rng = np.random.default_rng(5)
    zero = np.zeros((k, 2))
    checked = closest = 0
    min_h = np.inf
    episodes = 0
    while checked < 2000:
        ego = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)])
        others = np.column_stack([rng.uniform(-20, 20, (k, 2)), rng.uniform(-2, 2, (k, 2))])
        others[:, :2] += ego[:2]
        egos = np.tile(ego, (k, 1))
        psi, _, _ = b.rows_batch(egos, zero, others, tb, th, th)
        if np.any(b.values_batch(egos, others, tb) < 0) or np.any(psi < 0):
            continue  # outside the high-order safe set {h >= 0, psi_1 >= 0}
        episodes += 1
        for _ in range(60):
            target = others[rng.integers(k), :2]
            u_nom = 8.0 * (target - ego[:2]) / max(np.linalg.norm(target - ego[:2]), 1e-9)
            psi, hn, g = b.rows_batch(
                np.tile(ego, (k, 1)), np.tile(u_nom, (k, 1)), others, tb, th, th
            )
            res = filt.solve(u_nom, psi, hn, g, np.ones(k, bool), np.array([0.5]))
            if res.infeasible:
                break  # the guarantee needs every step so far feasible
            ego = model.step_batch(ego[None], res.u[None], theta[None])[0]
            others = model.step_batch(others, zero, th)
            egos = np.tile(ego, (k, 1))
            h_new = b.values_batch(egos, others, tb)
            psi_new, _, _ = b.rows_batch(egos, zero, others, tb, th, th)
            assert np.all(psi_new >= 0.5 * psi - 1e-6), (psi, psi_new)
            assert np.all(h_new >= -1e-6), h_new
            min_h = min(min_h, float(h_new.min()))
            closest += bool(h_new.min() < 5.0)
            checked += 1
    assert episodes > 30
    assert closest > 100, closest  # many steps near the boundary, where the filter acts
    assert min_h < 1.0


def test_the_order_1_distance_barrier_is_refused_with_the_fix_named(tmp_path):
    path = _write(tmp_path, SCENARIO.replace("      order: 2\n", ""))
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    line = SCENARIO.splitlines().index('      h: "dot(dp, dp) - r^2"') + 1
    where = f"distance.yaml:{line}:10: safety.barriers[0].h: "
    assert where + "h(x+) does not depend on the input after one euler" in result.output
    assert "Declare order: 2 (the discrete high-order CBF)" in result.output
    assert "integrator: rk4 or sub-steps" in result.output


def test_an_order_above_the_relative_degree_is_refused(tmp_path):
    result = runner.invoke(
        app, ["validate", str(_write(tmp_path, SCENARIO.replace("order: 2", "order: 3")))]
    )
    assert result.exit_code == 2
    assert "safety.barriers[0].order: the input reaches h within 2 steps" in result.output
    assert "declare order: 2" in result.output


def test_rk4_or_sub_steps_let_the_input_reach_the_order_1_barrier(tmp_path):
    """The two fixes the message names: rk4 puts dt^2/2 a into p+, and two euler sub-steps
    put dt^2/4 a into it; either makes the order-1 row depend on the input."""
    order_1 = SCENARIO.replace("      order: 2\n", "")
    inline = """  robot:
    state: {p: 2, v: 2}
    input: {a: 2}
    params: {a_max: 4.0}
    ode: {p: "v", v: "a"}
    bounds: {a: ["-a_max", "a_max"]}
    integrator: INTEGRATOR
    SUBSTEP
"""
    for integrator, substep in (("rk4", ""), ("euler", "dt_s: 0.05")):
        text = order_1.replace(
            "  robot: {model: double_integrator}\n",
            inline.replace("INTEGRATOR", integrator).replace("SUBSTEP", substep),
        )
        result = runner.invoke(app, ["validate", str(_write(tmp_path, text))])
        assert result.exit_code == 0, result.output


def test_inner_terms_are_class_k_forms_checked_at_their_gamma(tmp_path):
    path = _write(tmp_path)
    bad = ['safety.barriers.0.inner=[{form: expression, alpha: "2 * h", gamma: 0.5}]']
    result = runner.invoke(app, ["validate", str(path), "--set", bad[0]])
    assert result.exit_code == 2
    assert "safety.barriers[0].inner[0].alpha: not a class-K form" in result.output
    too_many = "safety.barriers.0.inner=[{gamma: 0.5}, {gamma: 0.5}]"
    result = runner.invoke(app, ["validate", str(path), "--set", too_many])
    assert result.exit_code == 2 and "2 inner class-K terms for order: 2" in result.output
    ok = "safety.barriers.0.inner=[{form: exponential, rate: 0.1, gamma: 0.5}]"
    assert runner.invoke(app, ["validate", str(path), "--set", ok]).exit_code == 0


def test_a_triple_integrator_needs_order_3(tmp_path):
    """Position under p' = v, v' = w, w' = a with euler: the input reaches it after 3 steps."""
    triple = """  robot:
    state: {p: 2, v: 2, w: 2}
    input: {a: 2}
    ode: {p: "v", v: "w", w: "a"}
    bounds: {a: [-4, 4]}
"""
    text = SCENARIO.replace("  robot: {model: double_integrator}\n", triple)
    result = runner.invoke(app, ["validate", str(_write(tmp_path, text))])
    assert result.exit_code == 2
    assert "safety.barriers[0].order: h does not depend on the input after 2 euler steps" in (
        result.output
    )
    assert "Declare order: 3" in result.output
    text = text.replace("order: 2", "order: 3")
    result = runner.invoke(app, ["validate", str(_write(tmp_path, text))])
    assert result.exit_code == 0, result.output
