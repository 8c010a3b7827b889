"""Racing speed figures (run by hand): `python benchmarks/bench_racing.py`.

Per car count: the RL step (0.1 s of racing: 5 control steps of planners and the ego's CBF-QP,
10 simulation steps of every car), the control step, and the ego's QP solve time, for the
end-to-end scenario and the lattice ablation, next to the authors' figure on this machine kind
(reference: 72.4 ms per RL step with 3 cars and the CBF on). The QP time is that of the call
that produced the applied input: on the exact path a compiled SQP stage, which evaluates the
barrier rows too (`safety/sqp_stage.py`); calls where the nominal input was safe are not timed.
"""

from __future__ import annotations

import json
import sys

from asrl_cli.evaluation.bench import bench_scenario

REFERENCE_MS = {3: 72.4}


def main() -> None:
    out = {}
    for scenario in ("racing_2opp", "racing_2opp_lattice"):
        rows = bench_scenario(scenario, [3, 5, 9], steps=300, gamma=0.5)
        out[scenario] = rows
        print(f"\n{scenario}")
        print(
            f"{'cars':>5} {'RL step ms':>10} {'p95':>7} {'control ms':>10} {'QP us':>7} "
            f"{'QP p95':>7} {'authors ms':>10} {'speed-up':>8}"
        )
        for r in rows:
            ref = REFERENCE_MS.get(r["n_agents"])
            speed = f"{ref / r['rl_step_ms_median']:.0f}x" if ref else "-"
            print(
                f"{r['n_agents']:>5} {r['rl_step_ms_median']:>10.3f} {r['rl_step_ms_p95']:>7.3f} "
                f"{r['env_step_ms_median']:>10.3f} {r['qp_solve_us_median']:>7.1f} "
                f"{r['qp_solve_us_p95']:>7.1f} {ref or '-':>10} {speed:>8}"
            )
    if "--json" in sys.argv:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
