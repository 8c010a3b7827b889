"""The racing opponent barrier in both forms (issue 14, part 3): the paper's (racing_2opp) and
the authors' code's (racing_2opp_authors_opponent, DSL only)."""

from __future__ import annotations

import numpy as np
import pytest

from asrl_cli.envs.factory import compile_file
from asrl_cli.scenario.registry import load_scenario


def test_the_variant_changes_only_the_opponent_barrier():
    """`extends` replaces lists whole, so the variant restates the walls: they must stay the
    racing_2opp walls, whatever those become."""
    ours = {b.name: b for b in load_scenario("racing_2opp").spec.safety.barriers}
    theirs = {b.name: b for b in load_scenario("racing_2opp_authors_opponent").spec.safety.barriers}
    assert ours.keys() == theirs.keys()
    for name in ("wall_left", "wall_right"):
        assert theirs[name] == ours[name], name
    assert theirs["opponent"] != ours["opponent"]


@pytest.mark.parametrize("v, gap, closing", [(7.2, 7.28, 7.2), (3.0, 4.0, 2.0), (0.5, 2.0, 0.5)])
def test_both_forms_equal_their_equations(v, gap, closing):
    """Ego at speed v, an opponent `gap` m straight ahead, `closing` m/s slower."""
    ego = np.array([0.0, 0.0, 0.0, v, 0.0, 0.0])  # p, psi, v, s, ey
    opp = np.array([gap, 0.0, 0.0, v - closing, gap, 0.0])
    r, r_dot = gap, -closing
    paper = r_dot + np.sqrt(9.51 * max(1 - v / 8, 0) * max(r - 0.78, 0))
    authors = r - min(r_dot, 0) ** 2 / (2 * max(1 - v / 8, 0.01)) - 0.78
    for scenario, expected in (("racing_2opp", paper), ("racing_2opp_authors_opponent", authors)):
        b = next(b for b in compile_file(scenario).ego_plan.barriers if b.name == "opponent")
        assert b.values_batch(ego, opp, b.param_defaults)[0] == pytest.approx(expected, rel=1e-12)
