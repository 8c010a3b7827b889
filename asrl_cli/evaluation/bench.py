"""Speed figures of a scenario's env: what `asrl bench` and benchmarks/ report."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController


def bench_scenario(
    scenario: str, counts: Sequence[int], steps: int, gamma: float, overrides: Sequence[str] = ()
) -> list[dict]:
    """Time `steps` RL steps per robot count with a fixed-gamma controller.

    The scenario keeps its own max_agents (QP rows, observation size) where the count fits,
    and is widened to the count where it does not. Also counts how often the ego's barrier is
    negative: the other robots do not move as the filter predicts (zero input)."""
    over = [*overrides, "safety.class_k.gamma=fixed", f"safety.class_k.value={gamma}"]
    base = compile_file(scenario, over)
    rows = []
    for n in counts:
        if n > base.max_agents:
            compiled = compile_file(
                scenario, [*over, f"world.n_agents={n}", f"world.max_agents={n}"]
            )
        else:
            compiled = base
        env = env_from_compiled(compiled)
        controller = BuiltinController(env)
        rl_times, sim_steps, negative, decisions = [], 0, 0, 0
        env.qp_solve_us.clear()
        seed = 0
        obs, _ = env.reset(seed=seed, options={"n_agents": n})
        for _ in range(3):  # warm-up: first calls build cached maps
            obs, *_ = env.step(controller.act(obs))
        env.qp_solve_us.clear()
        while decisions < steps:
            t0 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(controller.act(obs))
            rl_times.append(time.perf_counter() - t0)
            sim_steps += info["qp_solves"]
            negative += info["h_min"] < 0
            decisions += 1
            if terminated or truncated:
                seed += 1
                obs, _ = env.reset(seed=seed, options={"n_agents": n})
        rl = np.array(rl_times) * 1e3
        qp = np.array(env.qp_solve_us)
        per_sim = rl.sum() / sim_steps
        rows.append(
            {
                "n_agents": n,
                "rl_step_ms_median": float(np.median(rl)),
                "rl_step_ms_p95": float(np.percentile(rl, 95)),
                "env_step_ms_median": float(np.median(rl) / env.world.frame_skip),
                "env_step_ms_mean": float(per_sim),
                "qp_solve_us_median": float(np.median(qp)),
                "qp_solve_us_p95": float(np.percentile(qp, 95)),
                "rl_steps_per_s": float(1e3 / rl.mean()),
                "h_negative_rate": negative / decisions,
                "rl_steps": decisions,
                "max_agents": compiled.max_agents,
            }
        )
    return rows
