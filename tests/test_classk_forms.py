"""Class-K forms (issue 12, part 6): every form keeps the safe set invariant on feasible steps,
a function that is not class-K in discrete time is refused at its position, OD-CBF refuses a
form it cannot keep linear, and the policy's gamma head sets the form's coefficient."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import asrl_cli
from asrl_cli.cli import app
from asrl_cli.envs.factory import compile_file
from asrl_cli.safety.classk import gamma_from_action
from asrl_cli.safety.filter import SafetyFilter

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
runner = CliRunner()

# Forms that are class-K in discrete time for every gamma in (0, 1] on their h_max (the other
# robots' fixed gamma 0.8 shares the group, so the check covers it too).
FORMS = {
    "linear": ["safety.class_k.form=linear"],
    "power": ["safety.class_k.form=power", "safety.class_k.exponent=2", "safety.class_k.h_max=1"],
    "exponential": ["safety.class_k.form=exponential", "safety.class_k.rate=0.5"],
    "expression": [
        "safety.class_k.form=expression",
        "safety.class_k.alpha=gamma * h * abs(h) / (1 + abs(h))",
        "safety.class_k.h_max=100",
    ],
}


def _invariance_run(overrides: list[str], mode: str, seed: int, checks: int) -> int:
    """The braking barrier against 3 neighbours that move exactly as the filter predicts, the
    nominal input driving the ego at them: on every step the QP meets without slack,
    h(x+) >= h - alpha(h) and h(x+) >= 0 must hold. Returns the steps checked."""
    compiled = compile_file("navigation", overrides)
    model, b = compiled.model, compiled.ego_plan.barriers[0]
    k = 3
    filt = SafetyFilter.for_barriers(
        compiled.spec.safety, model.nu, [b], [k], compiled.gamma_groups, forms=compiled.forms
    )
    assert (filt.decay is None) == ("safety.class_k.form=linear" in overrides)
    theta = model.params({"kd": 0.04, "ka": 0.1})  # the filter's model is the true one here
    _, _, u_lo, u_hi = model.bounds(theta)
    filt.set_input_bounds(u_lo, u_hi)
    tb, th = np.tile(b.param_defaults, (k, 1)), np.tile(theta, (k, 1))
    lo, hi = compiled.spec.safety.class_k.range
    rng = np.random.default_rng(seed)
    checked = infeasible = 0
    while checked < checks:
        ego = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)])
        others = np.column_stack([rng.uniform(-25, 25, (k, 2)), rng.uniform(-2, 2, (k, 2))])
        others[:, :2] += ego[:2]
        if np.any(b.values_batch(np.tile(ego, (k, 1)), others, tb) < 0):
            continue
        gamma = np.array([rng.uniform(lo, hi)])  # fixed: the value; OD-CBF: the nominal one
        for _ in range(40):
            target = others[rng.integers(k), :2]
            u_nom = 8.0 * (target - ego[:2]) / max(np.linalg.norm(target - ego[:2]), 1e-9)
            h, hn, g = b.rows_batch(
                np.tile(ego, (k, 1)), np.tile(u_nom, (k, 1)), others, tb, th, th
            )
            res = filt.solve(u_nom, h, hn, g, np.ones(k, bool), gamma)
            ego = model.step_batch(ego[None], res.u[None], theta[None])[0]
            others = model.step_batch(others, np.zeros((k, 2)), th)
            h_new = b.values_batch(np.tile(ego, (k, 1)), others, tb)
            if res.infeasible:
                infeasible += 1
            else:
                # the condition with the gamma the QP used (OD-CBF: its optimum)
                kept = filt._condition(h, res.gamma, np.ones(k, bool))[0]
                assert np.all(h_new >= kept - 1e-6), (h, h_new, res)
                assert np.all(h_new >= -1e-6), (h, h_new, res)
                checked += 1
            if np.any(h_new < 0):
                break
    assert infeasible < checked  # the run mostly exercised feasible, constrained steps
    return checked


@pytest.mark.parametrize("form", list(FORMS))
@pytest.mark.parametrize("mode", ["fixed", "optimal_decay"])
def test_every_form_keeps_the_barrier_nonnegative_on_feasible_steps(form, mode):
    overrides = list(FORMS[form])
    if mode == "optimal_decay":  # a soft penalty, so the QP's gamma moves off the nominal one
        overrides += [
            "safety.class_k.gamma=optimal_decay",
            "safety.class_k.value=0.5",
            "safety.class_k.decay_penalty=1.0",
        ]
    assert _invariance_run(overrides, mode, seed=7, checks=1500) >= 1500


def test_a_nonlinear_form_changes_the_filter_and_linear_keeps_it():
    """The same QP data under the linear form and under gamma * h * |h| / (1 + |h|) give
    different right-hand sides; the linear form reproduces the paper's (1 - gamma) h."""
    linear = compile_file("navigation", FORMS["linear"])
    other = compile_file("navigation", FORMS["expression"])
    h = np.array([0.5, 2.0, 7.0])
    gamma = np.array([0.4])
    filters = [
        SafetyFilter.for_barriers(
            c.spec.safety, 2, c.ego_plan.barriers, [3], c.gamma_groups, forms=c.forms
        )
        for c in (linear, other)
    ]
    on = np.ones(3, bool)
    np.testing.assert_array_equal(filters[0]._condition(h, gamma, on)[0], (1 - 0.4) * h)
    np.testing.assert_allclose(filters[1]._condition(h, gamma, on)[0], h - 0.4 * h * h / (1 + h))


def _scenario_with(tmp_path: Path, class_k: str) -> tuple[Path, str]:
    text = (
        "asrl: 1\n"
        f"extends: {SCENARIOS / 'navigation.yaml'}\n"
        "name: forms\n"
        "safety:\n"
        f"  class_k: {class_k}\n"
    )
    path = tmp_path / "forms.yaml"
    path.write_text(text)
    return path, text


@pytest.mark.parametrize(
    "alpha, reason",
    [
        ("-h", "alpha must be positive for h > 0"),
        ("gamma", "a class-K function is 0 at h = 0"),
        ("2*h", "in discrete time alpha(h) <= h"),
        ("gamma * h^2", "alpha must be negative for h < 0"),
        ("gamma * sqrt(h)", "in discrete time alpha(h) <= h"),
    ],
)
def test_a_function_that_is_not_class_k_is_refused_at_its_position(tmp_path, alpha, reason):
    path, text = _scenario_with(tmp_path, f'{{form: expression, alpha: "{alpha}"}}')
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2, result.output
    line = text.splitlines().index(f'  class_k: {{form: expression, alpha: "{alpha}"}}') + 1
    col = text.splitlines()[line - 1].index('"') + 1
    assert f"forms.yaml:{line}:{col}: safety.class_k.alpha: not a class-K form" in result.output
    assert reason in result.output
    assert "Traceback" not in result.output


def test_power_form_is_checked_over_the_gammas_it_takes(tmp_path):
    """gamma h^3 <= h needs gamma h_max^2 <= 1: refused with gamma up to 1 on h_max 2, accepted
    on h_max 1 (the other robots' gamma 0.8 is among the gammas checked)."""
    path, _ = _scenario_with(tmp_path, "{form: power, exponent: 3, h_max: 2}")
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    assert re.search(
        r"forms\.yaml:5:\d+: safety\.class_k\.exponent: .* > h at gamma", result.output
    )
    path, _ = _scenario_with(tmp_path, "{form: power, exponent: 3, h_max: 1}")
    assert runner.invoke(app, ["validate", str(path)]).exit_code == 0


def test_od_cbf_refuses_a_form_not_linear_in_gamma(tmp_path):
    form = '{form: expression, alpha: "h * (1 - exp(-gamma))", gamma: optimal_decay, value: 0.5}'
    path, _ = _scenario_with(tmp_path, form)
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    assert "forms.yaml:5:" in result.output and "must enter alpha linearly" in result.output
    fixed = form.replace("optimal_decay", "fixed")
    path, _ = _scenario_with(tmp_path, fixed)
    assert runner.invoke(app, ["validate", str(path)]).exit_code == 0


def test_form_keys_are_checked_against_the_form(tmp_path):
    for class_k, message in (
        ("{form: power}", "form: power needs `exponent`"),
        ('{alpha: "h"}', "`alpha` belongs to form: expression"),
        ("{groups: {walls: {form: linear}}}", "no barrier in use is in gamma group 'walls'"),
    ):
        path, _ = _scenario_with(tmp_path, class_k)
        result = runner.invoke(app, ["validate", str(path)])
        assert result.exit_code == 2 and message in result.output, result.output


def test_a_group_gets_its_own_form():
    compiled = compile_file(
        "racing_2opp",
        ["safety.class_k.groups.walls.form=exponential", "safety.class_k.groups.walls.rate=2"],
    )
    assert compiled.forms["walls"].kind == "exponential"
    assert compiled.forms["opponents"].kind == "linear"


@pytest.mark.parametrize("form", ["power", "exponential", "expression"])
def test_the_policy_sets_the_coefficient_of_every_form(form):
    """adaptive: the gamma head in [-1, 1] is mapped onto the range and is the coefficient the
    filter used; episodes run with rows from the form."""
    env = asrl_cli.make("navigation", **dict(o.split("=", 1) for o in FORMS[form]))
    env.reset(seed=2)
    base = env.unwrapped
    assert base.filter.decay is not None and base.filter.stage is None
    for t in range(8):
        action = np.array([np.sin(t)], dtype=np.float32)
        _, _, term, trunc, info = env.step(action)
        expected = gamma_from_action(action, tuple(base.class_k.range))
        np.testing.assert_array_equal(info["gamma"], expected)
        if term or trunc:
            break


@pytest.mark.parametrize("mode", ["fixed", "optimal_decay"])
def test_state_bound_rows_read_h_next_nonnegative_under_a_nonlinear_form(mode):
    """A filter's state-bound rows (h = 0 by construction, after the barrier rows) keep the
    condition h_next >= 0 and carry no gamma term under a non-linear form too, while the
    barrier rows take the form's decrease."""
    overrides = list(FORMS["expression"])
    if mode == "optimal_decay":
        overrides += ["safety.class_k.gamma=optimal_decay", "safety.class_k.value=0.5"]
    c = compile_file("navigation", overrides)
    filt = SafetyFilter.for_barriers(
        c.spec.safety, 2, c.ego_plan.barriers, [3], c.gamma_groups, bound_rows=2, forms=c.forms
    )
    assert filt.decay is not None and filt.n_barrier == 3
    h = np.array([0.5, 2.0, 7.0, 0.0, 0.0])
    gamma, on = np.array([0.4]), np.ones(5, bool)
    kept, lo, hi = filt._condition(h, gamma, on)
    np.testing.assert_allclose(kept[:3], h[:3] - 0.4 * h[:3] ** 2 / (1 + h[:3]))
    np.testing.assert_array_equal(kept[3:], 0.0)
    if mode == "optimal_decay":
        _, slope, _, _ = filt.decay.od_rows(h, gamma, on, filt.gamma_range)
        assert np.all(slope[:3] > 0)
        np.testing.assert_array_equal(slope[3:], 0.0)
