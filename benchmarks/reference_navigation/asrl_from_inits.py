"""asrl episodes (S-CBF, gamma 0.5, built-in controller) from the authors' initial conditions
(authors_inits.py): the same starts, goals and D_s. Usage: asrl_from_inits.py INITS SCENARIO
[--set key=value ...]."""

from __future__ import annotations

import argparse
import json

import numpy as np

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("inits")
    p.add_argument("scenario")
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--gamma", type=float, default=0.5)
    args = p.parse_args()
    over = ["safety.class_k.gamma=fixed", f"safety.class_k.value={args.gamma}", *args.set]
    env = env_from_compiled(compile_file(args.scenario, over))
    inner, controller = env.unwrapped, BuiltinController(env)
    barrier = inner.compiled.others_plan.barriers[0]
    outcomes = []
    for k, line in enumerate(open(args.inits)):
        r = json.loads(line)
        env.reset(seed=k, options={"n_agents": len(r["states"])})
        ep = inner.ep  # overwrite the drawn episode with the authors' one
        d_s = np.array(r["Ds"][1:])
        ep.barrier_params[barrier.name][1:, barrier.param_names.index("D_s")] = d_s
        ep.reactive[:] = False
        ep.reactive[1:] = d_s > 0
        ep.owners = np.flatnonzero(ep.reactive)
        ep.x[:] = r["states"]
        ep.goals[:] = r["goals"]
        ep.target[:] = 0.0
        ep.target[:, :2] = ep.goals
        ep.start_distance = float(np.linalg.norm(ep.goals[0] - ep.x[0, :2]))
        ep.min_distance = float(np.min(np.linalg.norm(ep.x[1:, :2] - ep.x[0, :2], axis=1)))
        inner.work = inner._workspace(ep)
        if inner._constrained is not None:
            inner._constrained.reset(ep.x_lo[:1], ep.x_hi[:1], ep.u_lo[:1], ep.u_hi[:1])
        inner._start_others(k)  # the other robots see the replaced episode
        obs, done, steps = inner._observe(), False, 0
        while not done:
            obs, _, terminated, truncated, info = env.step(controller.act(obs))
            done, steps = terminated or truncated, steps + 1
        outcomes.append((info["success"], info["collision"], steps))
    rates = np.mean(np.array(outcomes, float), axis=0)
    print(
        f"{len(outcomes)} episodes: success {rates[0]:.2f}, collision {rates[1]:.2f}, "
        f"length {rates[2]:.2f} decisions"
    )


if __name__ == "__main__":
    main()
