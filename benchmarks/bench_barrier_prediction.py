"""How well the racing ego's wall barriers predict themselves one control step ahead (run by
hand): `python benchmarks/bench_barrier_prediction.py [--steps 600]`.

The CBF-QP enforces h_next >= (1 - gamma) h with h_next predicted by the filter model over one
control period. Here, with the built-in controller at gamma 0.5, the predicted h_next of the
two wall rows at the applied input is compared with the h measured after the step, split by
the track curvature at the car: the model freezes the track heading over a step, so the miss
should grow with curvature.
"""

from __future__ import annotations

import argparse

import numpy as np

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController

WALL_ROWS = slice(0, 2)  # wall_left, wall_right come first in the shipped racing scenarios


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=600)
    steps = parser.parse_args().steps
    over = ["safety.class_k.gamma=fixed", "safety.class_k.value=0.5"]
    env = env_from_compiled(compile_file("racing_2opp", over))
    inner, controller = env.unwrapped, BuiltinController(env)
    ego_filter = inner._filter
    pending: list[np.ndarray] = []  # the last step's prediction
    misses, curvature = [], []

    def predicting_filter(u_nom, gamma):
        # Called each control step after the track context of the new state is written.
        if pending:
            h_now = inner._barrier_rows(u_nom)[0][WALL_ROWS]  # h does not depend on u
            misses.append(h_now - pending.pop())
            curvature.append(abs(inner._t_curv[inner._idx(inner._track_s()[0])]))
        res = ego_filter(u_nom, gamma)
        pending.append(inner._barrier_rows(res.u)[1][WALL_ROWS].copy())  # at the applied input
        return res

    inner._filter = predicting_filter
    obs, _ = env.reset(seed=0)
    for k in range(steps):
        obs, _, terminated, truncated, _ = env.step(controller.act(obs))
        if terminated or truncated:
            pending.clear()
            obs, _ = env.reset(seed=k + 1)
    miss, kappa = np.abs(np.array(misses)), np.array(curvature)
    low, high = np.percentile(kappa, [25, 75])
    print(f"{len(miss)} control steps; |h measured - h predicted| of the wall rows:")
    print(f"  straightest quarter (|kappa| <= {low:.3f}): mean {miss[kappa <= low].mean():.4f}")
    print(f"  most curved quarter (|kappa| >= {high:.3f}): mean {miss[kappa >= high].mean():.4f}")


if __name__ == "__main__":
    main()
