"""The behaviour seam: a behaviour registered from this file alone drives the opponents of a
shipped scenario; it sees the agents read-only; unknown or wrong-world names are refused with
their position; the planners' vehicle limits are the cars' params (and the shipped car's are
exactly the F1TENTH constant, so the shipped episodes did not move)."""

from __future__ import annotations

import numpy as np
import pytest

import asrl_cli
from asrl_cli.behaviours import registry
from asrl_cli.behaviours.vehicle_control import F1TENTH, VehicleLimits
from asrl_cli.envs.factory import compile_file
from asrl_cli.scenario.errors import ScenarioError
from asrl_cli.scenario.registry import load_scenario, shipped_scenarios

FIXED = {"safety.class_k.gamma": "fixed", "safety.class_k.value": "0.5"}


class StandStill(registry.Behaviour):
    """Test-only toy: every opponent keeps its speed (zero at the start) with wheels straight."""

    seen: list = []

    def reset(self, seed, view):
        StandStill.seen.append(view)

    def inputs(self, view):
        return np.zeros((len(range(view.n)[view.driven]), view.u_lo.shape[1]))


@pytest.fixture
def stand_still():
    registry.register("stand_still", StandStill, world="racing", description="test toy")
    yield
    registry.unregister("stand_still")
    StandStill.seen.clear()


def test_a_behaviour_registered_in_a_test_file_drives_the_opponents(stand_still):
    env = asrl_cli.make(
        "racing_2opp", **FIXED, **{"agents.opponents.behaviour.planner": "stand_still"}
    )
    inner = env.unwrapped
    env.reset(seed=0)
    start = inner.race.x[1:, inner._p].copy()
    for _ in range(10):  # 1 s: standing cars stay where they are
        env.step(np.zeros(env.action_space.shape, np.float32))
    np.testing.assert_allclose(inner.race.x[1:, inner._p], start, atol=1e-9)
    np.testing.assert_array_equal(inner.race.x[1:, inner._v], 0.0)
    view = StandStill.seen[-1]
    assert view.driven == slice(1, 3)
    with pytest.raises(ValueError, match="read-only"):
        view.x[0, 0] = 1.0  # a behaviour cannot move the cars
    with pytest.raises(ValueError, match="read-only"):
        view.world["kinematics"][1, 3] = 5.0


def test_an_unknown_behaviour_is_refused_with_its_position():
    with pytest.raises(ScenarioError) as err:
        asrl_cli.make("racing_2opp", **{"agents.opponents.behaviour.planner": "teleport"})
    text = str(err.value)
    assert "no racing behaviour 'teleport'" in text and "pure_pursuit" in text
    assert "agents.opponents.behaviour.planner" in text


def test_a_behaviour_of_another_world_is_refused():
    with pytest.raises(ScenarioError, match="'pure_pursuit' \\(it drives racing agents\\)"):
        asrl_cli.make("navigation", **{"agents.others.behaviour.planner": "pure_pursuit"})


RACING = [s for s in shipped_scenarios() if load_scenario(s).spec.world.kind == "racing"]


@pytest.mark.parametrize("name", RACING)
def test_every_shipped_car_has_the_f1tenth_limits(name):
    """The planners took F1TENTH before they took the cars' params: equal for every shipped
    scenario, so its episodes are the ones recorded before."""
    compiled = compile_file(name)
    spec = compiled.spec.agents
    assert VehicleLimits.of_model(compiled.model, spec.ego.params) == F1TENTH
    assert VehicleLimits.of_model(compiled.opponent_model, spec.opponents.params) == F1TENTH


def test_the_opponents_params_set_the_planners_limits():
    env = asrl_cli.make("racing_2opp", **FIXED, **{"agents.opponents.params.lr": "0.2"})
    limits = env.unwrapped.opponents.setup.limits
    assert limits.lr == 0.2 and limits.lf == F1TENTH.lf
    assert env.unwrapped.opponents.pursuit.wheelbase_m == pytest.approx(F1TENTH.lf + 0.2)
    assert env.unwrapped.ego_limits == F1TENTH  # the ego's car is unchanged


def test_a_sampled_limit_param_is_refused():
    with pytest.raises(ScenarioError, match="give a_max a number"):
        asrl_cli.make("racing_2opp", **{"agents.opponents.params.a_max": "{uniform: [8, 9]}"})
