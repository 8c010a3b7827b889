"""Navigation speed figures (run by hand): `python benchmarks/bench_navigation.py`.

Reports, per robot count, the RL step (all robots' controllers, filters and dynamics for
frame_skip env steps), the env step, and the ego's CBF-QP solve time, next to the authors'
figures measured on this machine kind (reference notes: 14.8 / 26.0 / 38.7 ms per RL step with
3 / 5 / 7 robots). Also times the QP alone with 6 neighbours, outside the env.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.bench import bench_scenario

REFERENCE_MS = {3: 14.8, 5: 26.0, 7: 38.7}


def qp_alone(repeats: int = 3000) -> dict:
    """Solve the ego QP on recorded rows from 7-robot episodes: the solver cost only."""
    env = env_from_compiled(
        compile_file("navigation_n7", ["safety.class_k.gamma=fixed", "safety.class_k.value=0.5"])
    )
    recorded = []
    env.reset(seed=0)
    while len(recorded) < 300:
        _, _, term, trunc, _ = env.step(np.zeros(0, dtype=np.float32))
        w = env.work
        recorded.append(
            (w.u_nom0.copy(), w.h.copy(), w.h_next.copy(), w.grad.copy(), w.active.copy())
        )
        if term or trunc:
            env.reset()
    times = []
    for i in range(repeats):
        u, h, hn, g, a = recorded[i % len(recorded)]
        t0 = time.perf_counter()
        env.filter.solve(u, h, hn, g, a, np.array([0.5]))
        times.append((time.perf_counter() - t0) * 1e6)
    return {
        "filter_solve_call_us_median": float(np.median(times)),
        "filter_solve_call_us_p95": float(np.percentile(times, 95)),
    }


def main() -> None:
    rows = bench_scenario("navigation", [3, 5, 7, 10], steps=2000, gamma=0.5)
    print(
        f"{'robots':>6} {'RL step ms':>10} {'p95':>7} {'env step ms':>11} {'QP us':>7} "
        f"{'QP p95':>7} {'authors ms':>10} {'speed-up':>8} {'h<0 steps':>9}"
    )
    for r in rows:
        ref = REFERENCE_MS.get(r["n_agents"])
        speed = f"{ref / r['rl_step_ms_median']:.0f}x" if ref else "-"
        print(
            f"{r['n_agents']:>6} {r['rl_step_ms_median']:>10.3f} {r['rl_step_ms_p95']:>7.3f} "
            f"{r['env_step_ms_median']:>11.3f} {r['qp_solve_us_median']:>7.1f} "
            f"{r['qp_solve_us_p95']:>7.1f} {ref or '-':>10} {speed:>8} "
            f"{r['h_negative_rate']:>9.3f}"
        )
    qp = qp_alone()
    print(json.dumps(qp, indent=2))
    if "--json" in sys.argv:
        print(json.dumps({"per_agent_count": rows, **qp}, indent=2))


if __name__ == "__main__":
    main()
