"""Which solver decides the racing ego's CBF-QP, and what it costs in safety (run by hand):
`python benchmarks/bench_filter_solvers.py [--episodes 30]`.

Seeded races with the built-in controller, the same seeds for every row:
- S-CBF gamma 0.5 on the default path (compiled SQP stages: exact enumeration, osqp where no
  input meets the rows);
- the same with osqp alone (the enumeration switched off: osqp's hard solve, then slacks);
- OD-CBF with nominal gamma 0.5 (always osqp).
Per row: collisions, steps where the filter needed slacks (infeasible), osqp's share of
filter calls, and the median / p95 time of the solves.
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController, episode_seeds, run_episodes


def race(mode: str, osqp_only: bool, episodes: int) -> dict:
    over = [f"safety.class_k.gamma={mode}", "safety.class_k.value=0.5"]
    env = env_from_compiled(compile_file("racing_2opp", over))
    filt = env.unwrapped.filter
    if osqp_only:
        filt._exact, filt.stage = None, None
    statuses: collections.Counter = collections.Counter()
    solve = filt.solve_sqp

    def counted(*args, **kwargs):
        res = solve(*args, **kwargs)
        statuses[res.status] += 1
        return res

    filt.solve_sqp = counted
    records = run_episodes(env, BuiltinController(env), episode_seeds(0, episodes))
    times = np.array(env.unwrapped.qp_log.solve_us or [np.nan])
    calls = sum(statuses.values())
    by_osqp = sum(v for k, v in statuses.items() if k not in ("nominal safe", "solved exact"))
    return {
        "collisions": sum(r.collision for r in records),
        "infeasible steps": sum(r.qp_infeasible for r in records),
        "osqp share": by_osqp / max(calls, 1),
        "solve us median": float(np.median(times)),
        "solve us p95": float(np.percentile(times, 95)),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=30)
    n = parser.parse_args().episodes
    rows = {
        "S-CBF 0.5, default path": race("fixed", False, n),
        "S-CBF 0.5, osqp alone": race("fixed", True, n),
        "OD-CBF 0.5 (osqp)": race("optimal_decay", False, n),
    }
    print(f"racing_2opp, built-in controller, {n} seeded races")
    print(f"{'':26} {'collisions':>10} {'infeasible':>10} {'osqp':>6} {'us med':>7} {'us p95':>7}")
    for name, r in rows.items():
        print(
            f"{name:26} {r['collisions']:>10} {r['infeasible steps']:>10} "
            f"{r['osqp share']:>6.2f} {r['solve us median']:>7.1f} {r['solve us p95']:>7.1f}"
        )


if __name__ == "__main__":
    main()
