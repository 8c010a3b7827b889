"""State bounds in the ego's safety filter (issue 14, part 1).

The simulator clips every state to its model's bounds after each step. These property tests
hold the ego at or near its bounds and check, on every step whose QP was met without slack,
that the CBF condition h(x+) >= (1 - gamma) h(x) holds at the *clipped* next state: for the
navigation robot (at the state the simulator reached), the racing car and a user-declared
model with bounded velocity and position.
"""

from __future__ import annotations

import numpy as np
import pytest

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController
from asrl_cli.scenario.registry import shipped_dir

TOL = 1e-6  # the SQP's tolerance on a row (exact rows meet it to rounding)
BASE = (shipped_dir("scenarios") / "base" / "navigation.yaml").resolve()

BOUNDED_ROBOT = """
asrl: 1
extends: {base}
name: bounded_robot
world: {{n_agents: 5, action_noise: 0.0, frame_skip: 1}}
dynamics:
  bounded:
    state: {{p: 2, v: 2}}
    input: {{a: 2}}
    params: {{c: 0.3, v_fwd: 3.0, v_back: 1.5, a_max: 4.0, wall: 32.0}}
    ode: {{p: "v", v: "{accel} - c * v"}}
    bounds: {{p: ["-2", "wall"], v: ["-v_back", "v_fwd"], a: ["-a_max", "a_max"]}}
    integrator: euler
agents:
  ego: {{dynamics: bounded, params: {{}}}}
  others: {{dynamics: bounded, params: {{}}}}
"""


def _condition_rows(barriers, x_ego, x_others, x_ego_next, x_others_next, params, keep):
    """(h_next - keep * h) of every barrier row, from the barriers' value functions alone."""
    margins = []
    for b, k in zip(barriers, keep, strict=True):
        if b.pairwise:
            now = b.values_batch(np.tile(x_ego, (len(x_others), 1)), x_others, params[b.name])
            nxt = b.values_batch(
                np.tile(x_ego_next, (len(x_others), 1)), x_others_next, params[b.name]
            )
        else:
            now = b.values_batch(x_ego[None], x_ego[None], params[b.name])
            nxt = b.values_batch(x_ego_next[None], x_ego_next[None], params[b.name])
        margins.append(nxt - k * now)
    return np.concatenate(margins)


def _gamma_keep(env, res):
    """1 - gamma per barrier (its group's gamma in this result)."""
    groups = env.compiled.gamma_groups
    return [1.0 - res.gamma[groups.index(b.group)] for b in env.compiled.ego_plan.barriers]


def _navigation_property(env, rng, steps_wanted: int, push_position: bool = False):
    """Run the env with the ego's velocity (and position) pushed to its bounds; check every
    feasible step at the state the simulator reached. Returns (checked, clip_mattered)."""
    inner = env.unwrapped
    model = inner.model
    sl = model.state.slices()
    checked = clip_mattered = 0
    seed = 0
    while checked < steps_wanted:
        env.reset(seed=seed)
        seed += 1
        ep = inner.ep
        lo, hi = ep.x_lo[0], ep.x_hi[0]
        for _ in range(60):
            x0 = ep.x[0]
            # Push the ego's velocity to (or just inside) a bound, towards its nearest neighbour.
            near = 1 + np.argmin(np.linalg.norm(ep.x[1:, sl["p"]] - x0[sl["p"]], axis=1))
            heading = np.sign(ep.x[near, sl["p"]] - x0[sl["p"]] + 1e-9)
            v = np.where(heading > 0, hi[sl["v"]], lo[sl["v"]]) * rng.uniform(0.9, 1.0, 2)
            x0[sl["v"]] = v
            if push_position and rng.uniform() < 0.5:
                i = rng.integers(2)
                x0[i] = hi[i] - rng.uniform(0, 0.3) if v[i] > 0 else lo[i] + rng.uniform(0, 0.3)
            before, theta = ep.x.copy(), ep.theta.copy()
            params = {k: rows[0] for k, rows in ep.barrier_params.items()}
            action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            _, _, term, trunc, _ = env.step(action)
            res = inner.last_filter
            if not (res.infeasible or res.fallback):
                # The neighbours as the filter predicts them (zero input, clipped).
                zero = np.zeros((len(before) - 1, model.nu))
                others = np.clip(
                    model.step_batch(before[1:], zero, theta[1:]), ep.x_lo[1:], ep.x_hi[1:]
                )
                margin = _condition_rows(
                    inner.compiled.ego_plan.barriers,
                    before[0],
                    before[1:],
                    ep.x[0],  # where the simulator put the ego: stepped, then clipped
                    others,
                    params,
                    _gamma_keep(inner, res),
                )
                assert np.all(margin >= -TOL), (before[0], res.u, margin.min())
                unclipped = model.step_batch(before[:1], res.u[None], theta[:1])[0]
                nominal = model.step_batch(before[:1], inner.work.u_nom[:1], theta[:1])[0]
                clip_mattered += bool(np.any((nominal > hi) | (nominal < lo)))
                # The input keeps the actuated states inside: the clip changes only positions.
                np.testing.assert_allclose(ep.x[0, sl["v"]], unclipped[sl["v"]], atol=1e-9)
                checked += 1
            if term or trunc:
                break
    return checked, clip_mattered


def test_navigation_robot_meets_the_condition_at_the_clipped_state():
    overrides = [
        "world.frame_skip=1",
        "world.action_noise=0.0",
        "world.n_agents=7",
        "agents.ego.safety.filter_model.kd=0.06",  # filter model == true model: the
        "agents.ego.safety.filter_model.ka=0.08",  # simulator reaches the predicted state
    ]
    env = env_from_compiled(compile_file("navigation", overrides))
    bounds = env.unwrapped.compiled.state_bounds
    assert bounds.labels == [
        "v[0] >= lower bound",
        "v[0] <= upper bound",
        "v[1] >= lower bound",
        "v[1] <= upper bound",
    ]
    checked, clip_mattered = _navigation_property(env, np.random.default_rng(0), 2000)
    assert checked >= 2000
    assert clip_mattered >= 500  # the nominal input would have left the bounds this often


@pytest.mark.parametrize(
    "accel, folds",
    [
        ("a", True),  # each velocity moved by one input: that step's input bounds
        ("[a[0] + 0.3 * a[1], a[1] - 0.3 * a[0]]", False),  # coupled: QP rows
    ],
)
def test_user_model_with_bounded_velocity_and_position(tmp_path, accel, folds):
    path = tmp_path / "bounded_robot.yaml"
    path.write_text(BOUNDED_ROBOT.format(base=BASE, accel=accel))
    # `{}` replaces the base's filter_model (kd, ka): the filter predicts with the true model.
    env = env_from_compiled(compile_file(str(path), ["agents.ego.safety.filter_model={}"]))
    compiled = env.unwrapped.compiled
    assert compiled.state_bounds.folds_into_box == folds
    assert env.unwrapped.filter.n_barrier == env.unwrapped.filter.nr - (0 if folds else 4)
    # Velocity is moved by the input within a step (rows); position is not (clipped in the
    # barriers' prediction instead).
    assert [label.split(" ")[0] for label in compiled.state_bounds.labels] == [
        "v[0]",
        "v[0]",
        "v[1]",
        "v[1]",
    ]
    checked, clip_mattered = _navigation_property(
        env, np.random.default_rng(1), 2000, push_position=True
    )
    assert checked >= 2000 and clip_mattered >= 500


def test_racing_car_meets_the_condition_at_the_clipped_state():
    """Ego speed bounded to [0, 6] m/s (the nominal asks for up to 7.2, and brakes to 0 behind
    opponents); one control step per env step. The filter predicts one control period with its
    model; the check clips that prediction as the simulator clips the state."""
    overrides = [
        "agents.ego.params.v_min=0.0",
        "agents.ego.params.v_max=6.0",
        "world.rl_step_s=0.02",
        "safety.class_k.gamma=fixed",
        "safety.class_k.value=0.3",
    ]
    env = env_from_compiled(compile_file("racing_2opp", overrides))
    inner = env.unwrapped
    compiled = inner.compiled
    model = compiled.filter_model  # the car over one control period (opponents' model too)
    controller = BuiltinController(env)
    nominal = []
    filter_call = inner._filter

    def recording(u_nom, gamma):
        nominal.append(u_nom.copy())
        return filter_call(u_nom, gamma)

    inner._filter = recording
    rng = np.random.default_rng(2)
    checked = clip_mattered = seed = 0
    v = model.state.slices()["v"].start
    while checked < 2000:
        obs, _ = env.reset(seed=seed)
        seed += 1
        race = inner.race
        lo, hi = race.x_lo[0], race.x_hi[0]
        for _ in range(400):
            if rng.uniform() < 0.3:  # at the bounds: stopped, or at top speed
                race.x[0, v] = rng.choice([rng.uniform(0, 0.15), rng.uniform(5.85, 6.0)])
            before = race.x.copy()
            obs, _, term, trunc, _ = env.step(controller.act(obs))
            res = inner.last_filter
            if not (res.infeasible or res.fallback):
                free = model.step_batch(before[:1], res.u[None], race.theta_filter[None])[0]
                zero = np.zeros((len(before) - 1, model.nu))
                opponents = model.step_batch(before[1:], zero, race.theta[1:])
                margin = _condition_rows(
                    compiled.ego_plan.barriers,
                    before[0],
                    before[1:],
                    np.clip(free, lo, hi),
                    np.clip(opponents, race.x_lo[1:], race.x_hi[1:]),
                    race.barrier_params,
                    _gamma_keep(inner, res),
                )
                assert np.all(margin >= -TOL), (before[0], res.u, res.status, margin.min())
                v_nominal = before[0, v] + model.dt_s * nominal[-1][0]
                clip_mattered += bool(v_nominal > hi[v] or v_nominal < lo[v])
                checked += 1
            if term or trunc:
                break
    assert checked >= 2000
    assert clip_mattered >= 200
