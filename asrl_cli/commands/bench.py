"""`asrl bench`: the env's speed per robot count."""

from __future__ import annotations

import json
import sys
from typing import Annotated

import typer
from rich.table import Table

from asrl_cli.commands._common import SetOption, console, user_errors


@user_errors
def bench(
    scenario: str,
    agents: Annotated[str, typer.Option(help="Comma-separated robot counts.")] = "3,5,7,10",
    steps: Annotated[int, typer.Option(min=10, help="RL steps per robot count.")] = 300,
    gamma: float = 0.5,
    od_cbf: Annotated[
        bool, typer.Option("--od-cbf", help="OD-CBF with --gamma as its nominal value.")
    ] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print machine-readable figures.")
    ] = False,
    set_: SetOption = None,
) -> None:
    """Measure env speed: RL step and env step time, ego QP solve time, per robot count."""
    from asrl_cli.evaluation.bench import bench_scenario

    counts = [int(a) for a in agents.split(",") if a.strip()]
    rows = bench_scenario(scenario, counts, steps, gamma, set_ or [], od_cbf)
    if as_json:
        main_row = next((r for r in rows if r["n_agents"] == 5), rows[0])
        sys.stdout.write(json.dumps({**main_row, "per_agent_count": rows}, indent=2) + "\n")
        return
    label = f"OD-CBF, nominal gamma {gamma}" if od_cbf else f"gamma {gamma}"
    t = Table(title=f"asrl bench {scenario} ({label})")
    # Short headers, so that the table fits 80 columns; --json has the full key names.
    for col in (
        "agents",
        "RL step ms",
        "p95",
        "env step ms",
        "QP µs",
        "QP p95",
        "no QP",
        "RL steps/s",
        "h<0",
    ):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(
            str(r["n_agents"]),
            f"{r['rl_step_ms_median']:.3f}",
            f"{r['rl_step_ms_p95']:.3f}",
            f"{r['env_step_ms_median']:.3f}",
            f"{r['qp_solve_us_median']:.1f}",
            f"{r['qp_solve_us_p95']:.1f}",
            f"{r['qp_skip_rate']:.2f}",
            f"{r['rl_steps_per_s']:.0f}",
            f"{r['h_negative_rate']:.2f}",
        )
    console.print(t)
    console.print(
        "median and p95 per RL step; env step: one simulation (navigation) or control "
        "(racing) step; QP: the ego's solves, 'no QP' the share of filter calls whose nominal "
        "input was safe; h<0: share of RL steps ending with a negative ego barrier"
    )
