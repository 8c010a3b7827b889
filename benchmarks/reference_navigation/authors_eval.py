"""The authors' S-CBF navigation ego (config particle-env-auto-simple-v1) at a fixed gamma with
n robots, with one part swapped in memory at a time (run with the authors' venv):

  --ego-unconstrained     ego nominal: the same MPC cost and linearisation without bounds, its
                          first input saturated (asrl's Riccati MPC)
  --others-unconstrained  the same for the other robots
  --objective-input       the ego QP tracks the MPC's first input: x_nom,1 := A_err x0 + B_err u0,
                          so its objective is b^2 |u - u0|^2 (asrl's nominal_input objective)
  --clip-others           the other robots' CBF-QP output clipped to their input bound

Episode e uses seed `--seed + e`. Prints the outcome rates as JSON.
"""

import argparse
import json
import pathlib
import sys
import warnings

import numpy as np

warnings.filterwarnings("ignore")
REF = pathlib.Path(__file__).resolve().parents[3] / "shared/reference-code"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--ref", default=str(REF), help="the exported reference-code folder")
    p.add_argument("--n", type=int, default=7)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--gamma", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=42)
    for flag in ("ego-unconstrained", "others-unconstrained", "objective-input", "clip-others"):
        p.add_argument(f"--{flag}", action="store_true")
    args = p.parse_args()
    tree = pathlib.Path(args.ref)
    sys.path[:0] = [str(tree / "learning_adaptive_safety"), str(tree / "tools")]
    import harness_ref
    from gym_envs.particle_env import particle_env as env_mod
    from gym_envs.particle_env.common import gp_controller as ego_mod

    if args.clip_others:
        filter_others = env_mod.filter_output_primal

        def clipped(idx, agents, x_nom, *a, **k):
            u, x = filter_others(idx, agents, x_nom, *a, **k)
            bound = agents[idx].max_acceleration
            return np.clip(u, -bound, bound), x

        env_mod.filter_output_primal = clipped
    if args.others_unconstrained:
        env_mod.get_trajectory = unconstrained_trajectory
    if args.ego_unconstrained:
        ego_mod.get_trajectory = unconstrained_trajectory
    if args.objective_input:
        plan = ego_mod.CBFCar.plan

        def plan_tracking_the_input(self, *a, **k):
            trajectory = ego_mod.get_trajectory

            def first_input_target(agent, *ta, **tk):
                u0, x_path, x0 = trajectory(agent, *ta, **tk)
                a_err, b_err = agent.update_linearization_err()
                x_path = x_path.copy()
                x_path[:, 1] = a_err @ x0 + b_err @ u0
                return u0, x_path, x0

            ego_mod.get_trajectory = first_input_target
            try:
                return plan(self, *a, **k)
            finally:
                ego_mod.get_trajectory = trajectory

        ego_mod.CBFCar.plan = plan_tracking_the_input

    env = harness_ref.build_env(tree / "learning_adaptive_safety", "particle-env-auto-simple-v1")
    action = np.array([2.0 * (args.gamma - 0.01) / 0.99 - 1.0], dtype=np.float32)
    ends, lengths = {"success": 0, "collision": 0, "timeout": 0}, []
    for e in range(args.episodes):
        env.reset(seed=args.seed + e, options={"n_agents": args.n})
        done, steps = False, 0
        while not done:
            _, _, terminated, truncated, info = env.step(action)
            steps += 1
            done = terminated or truncated
        ends["success" if info["success"] else "collision" if info["collision"] else "timeout"] += 1
        lengths.append(steps)
    out = {k: v / args.episodes for k, v in ends.items()}
    print(json.dumps({**out, "mean_length": float(np.mean(lengths)), "args": vars(args)}))


def unconstrained_trajectory(agent, goal=None, N=12, agents=None, agent_idx=None):
    """The authors' MPC cost and linearisation without its bounds (least squares over the
    stacked inputs); the first input saturated at +-max_acceleration."""
    a, b = (m.copy() for m in agent.update_linearization())
    x0 = agent.state.copy()
    target = np.array([*(agent.goal if goal is None else goal), 0.0, 0.0])
    q = np.sqrt(np.array([10.0, 10.0, 1.0, 1.0]))
    rows, rhs = [], []
    for k in range(1, N + 1):
        m = np.zeros((4, 2 * N))
        for j in range(k):
            m[:, 2 * j : 2 * j + 2] = np.linalg.matrix_power(a, k - 1 - j) @ b
        rows.append(q[:, None] * m)
        rhs.append(q * (target - np.linalg.matrix_power(a, k) @ x0))
    rows.append(np.sqrt(0.02) * np.eye(2 * N))
    rhs.append(np.zeros(2 * N))
    u = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    u0 = np.clip(u[:2], -agent.max_acceleration, agent.max_acceleration)
    x_path = np.zeros((4, N))
    x_path[:, 0] = x0
    x = a @ x0 + b @ u0
    for k in range(1, N):
        x_path[:, k] = x
        x = a @ x + b @ u[2 * k : 2 * k + 2]
    return u0, x_path, x0


if __name__ == "__main__":
    main()
