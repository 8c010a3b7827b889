"""Speed figures of a scenario's env: what `asrl bench` and benchmarks/ report."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from asrl_cli.envs.domains import domain_of
from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController
from asrl_cli.scenario.loader import OptionOverride


def bench_scenario(
    scenario: str,
    counts: Sequence[int],
    steps: int,
    gamma: float,
    overrides: Sequence[str] = (),
    od_cbf: bool = False,
) -> list[dict]:
    """Time `steps` RL steps per robot count with a fixed-gamma controller (S-CBF, or OD-CBF
    with `gamma` as its nominal value).

    The scenario keeps its own max_agents (QP rows, observation size) where the count fits,
    and is widened to the count where it does not. Also counts how often the ego's barrier is
    negative: the other robots do not move as the filter predicts (zero input)."""
    mode = "optimal_decay" if od_cbf else "fixed"
    over = [
        *overrides,
        OptionOverride(f"safety.class_k.gamma={mode}", f"--gamma {gamma}"),
        OptionOverride(f"safety.class_k.value={gamma}", f"--gamma {gamma}"),
    ]
    base = compile_file(scenario, over)
    knobs = domain_of(base.spec.world.kind).bench
    rows = []
    for n in counts:
        if n <= knobs.capacity(base):
            compiled = base
        else:
            widen = [OptionOverride(o, f"--agents {n}") for o in knobs.widen(n)]
            compiled = compile_file(scenario, [*over, *widen])
        env = env_from_compiled(compiled)
        controller = BuiltinController(env)
        rl_times, sim_steps, negative, decisions = [], 0, 0, 0
        env.qp_log.clear()
        seed = 0
        options = knobs.reset_options(n)
        obs, _ = env.reset(seed=seed, options=options)
        for _ in range(3):  # warm-up: first calls build cached maps
            obs, *_ = env.step(controller.act(obs))
        env.qp_log.clear()
        while decisions < steps:
            t0 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(controller.act(obs))
            rl_times.append(time.perf_counter() - t0)
            sim_steps += info["qp_solves"]
            negative += info["h_min"] < 0
            decisions += 1
            if terminated or truncated:
                seed += 1
                obs, _ = env.reset(seed=seed, options=options)
        rl = np.array(rl_times) * 1e3
        qp = np.array(env.qp_log.solve_us) if env.qp_log.solve_us else np.full(1, np.nan)
        calls = len(env.qp_log.solve_us) + env.qp_log.skipped
        per_sim = rl.sum() / sim_steps
        rows.append(
            {
                "n_agents": n,
                "class_k": mode,
                "rl_step_ms_median": float(np.median(rl)),
                "rl_step_ms_p95": float(np.percentile(rl, 95)),
                # navigation: one simulation step; racing: one control step (2 simulation steps)
                "env_step_ms_median": float(np.median(rl) / env.describe().decisions_per_step),
                "env_step_ms_mean": float(per_sim),
                "qp_solve_us_median": float(np.median(qp)),
                "qp_solve_us_p95": float(np.percentile(qp, 95)),
                # share of filter calls where the nominal input was already safe (no QP)
                "qp_skip_rate": env.qp_log.skipped / max(calls, 1),
                "rl_steps_per_s": float(1e3 / rl.mean()),
                "h_negative_rate": negative / decisions,
                "rl_steps": decisions,
                "capacity_agents": knobs.capacity(compiled),
            }
        )
    return rows
