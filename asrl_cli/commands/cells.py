"""`asrl grid`, `asrl sweep`, `asrl report`: many evaluation cells (resumable) and the report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from asrl_cli import outputs
from asrl_cli.commands._common import (
    BackendOption,
    CellsOutOption,
    CellsRecordOption,
    NominalOption,
    PolicyOption,
    SetOption,
    VaryOption,
    WorkersOption,
    check_backend,
    console,
    invocation,
    progress_bar,
    report,
    user_errors,
)
from asrl_cli.evaluation.backends import Backend


def _run_cells_with_progress(run, out: Path):
    """Run cells under a progress bar; failed cells are a message and exit code 1 (2 for a
    full disk: the user's to fix). OUT stays marked incomplete either way."""
    import time

    from asrl_cli.evaluation.cells import CellsFailed

    start = time.perf_counter()
    marked = f"{out} is marked incomplete ({out / outputs.INCOMPLETE})"
    try:
        with progress_bar() as progress:
            results = run(progress)
    except CellsFailed as exc:
        if exc.no_space is not None:
            report(
                f"error: {exc.no_space}\n{marked}; the finished cells are kept: run the same "
                "command again to finish"
            )
            raise typer.Exit(2) from None
        report(
            f"error: {exc}\n(tracebacks in {out / 'cells'}/<cell_id>.error.txt; {marked}; the "
            "finished cells are kept: run the same command again to retry the others)"
        )
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        report(
            f"interrupted: {marked}; the finished cells are kept in {out / 'cells'}: run the "
            "same command again to resume"
        )
        raise typer.Exit(130) from None
    once = list({r.cell_id: r for r in results}.values())
    ran = sum(r.ran for r in once)
    videos = sum(len(r.videos) for r in once)
    shown = f"; {videos} videos in {out / 'cells'}/<cell_id>/videos" if videos else ""
    console.print(
        f"{len(once)} cells: {ran} run, {len(once) - ran} reused from {out / 'cells'}{shown} "
        f"({time.perf_counter() - start:.1f} s)"
    )
    return results


@user_errors
def grid(
    scenario: Annotated[str, typer.Argument(help="Scenario file or shipped name.")],
    out: CellsOutOption,
    gammas: Annotated[int, typer.Option(min=1, help="Gammas per fixed-gamma family.")] = 10,
    gamma_range: Annotated[
        str | None,
        typer.Option("--range", help="LOW,HIGH of the gammas (default: the scenario's range)."),
    ] = None,
    vary: VaryOption = None,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per cell.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of every cell (the same episodes).")] = 0,
    policy: PolicyOption = None,
    nominal: NominalOption = None,
    workers: WorkersOption = 1,
    backend: BackendOption = Backend.local,
    record: CellsRecordOption = 0,
    set_: SetOption = None,
) -> None:
    """The gamma ablation: S-CBF and OD-CBF at evenly spaced gammas, per --vary setting, next
    to the adaptive policy; OUT/results.csv, summary.md, ablation.png."""
    from asrl_cli.evaluation import grid as grid_lib

    check_backend(backend)
    request = grid_lib.GridRequest(
        scenario, gammas, gamma_range, tuple(vary or ()), episodes, seed, policy, nominal,
        tuple(set_ or ()),
    )  # fmt: skip
    _, rows = _run_planned(
        out, "grid", episodes, record,
        lambda: grid_lib.plan_grid(request),
        lambda entries, bar: grid_lib.run_grid(entries, out, workers, bar, record, backend),
        grid_lib.finish_grid,
    )  # fmt: skip
    _print_grid(scenario, rows)


@user_errors
def sweep(
    policy: Annotated[Path, typer.Option(help="The trained policy (.pt).")],
    scenario: Annotated[str, typer.Option(help="Scenario file or shipped name.")],
    vary: Annotated[
        str, typer.Option(help="The swept key: KEY=V1,V2,... or KEY=A..B or KEY=A..B:STEP.")
    ],
    out: CellsOutOption,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per cell.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of every cell (the same episodes).")] = 0,
    gamma: Annotated[
        list[float] | None,
        typer.Option("--gamma", help="Also a fixed-gamma S-CBF baseline (repeatable)."),
    ] = None,
    nominal: NominalOption = None,
    workers: WorkersOption = 1,
    backend: BackendOption = Backend.local,
    record: CellsRecordOption = 0,
    set_: SetOption = None,
) -> None:
    """Generalisation: the policy (and fixed-gamma baselines) over the values of one scenario
    key; OUT/sweep.csv, sweep.md, generalization.png."""
    from asrl_cli.evaluation import sweep as sweep_lib

    check_backend(backend)
    request = sweep_lib.SweepRequest(
        policy, scenario, vary, episodes, seed, tuple(gamma or ()), nominal, tuple(set_ or ())
    )
    sweep_lib.check_gammas(request.gammas)  # before OUT is touched
    plan, rows = _run_planned(
        out, "sweep", episodes, record,
        lambda: sweep_lib.plan_sweep(request),
        lambda entries, bar: sweep_lib.run_sweep(entries, out, workers, bar, record, backend),
        sweep_lib.finish_sweep,
    )  # fmt: skip
    _print_sweep(plan.varied.key, scenario, rows)


def _run_planned(out: Path, name: str, episodes: int, record: int, plan, run, finish):
    """A grid's or sweep's life: hold OUT, plan its cells (a bad request leaves OUT untouched),
    run the missing ones under a progress bar, write its pages. Returns (plan, rows)."""
    with _claim_cells(out, name, episodes, record) as target:
        planned = plan()
        _begin_cells(target, planned.cells)
        results = _run_cells_with_progress(lambda bar: run(planned.entries, bar), out)
        rows, paths = finish(out, planned, results)
        target.finish()
    console.print("wrote " + ", ".join(str(p) for p in paths.values()))
    return planned, rows


def _print_grid(scenario: str, rows: list[dict]) -> None:
    """The grid's summary tables on the console, one per setting."""
    from asrl_cli.evaluation.grid import grid_metrics, summary_tables
    from asrl_cli.evaluation.tables import title

    metrics = grid_metrics(rows)
    for setting, lines in summary_tables(rows, metrics).items():
        t = Table(title=f"{scenario}: {setting}")
        t.add_column("method")
        for m in metrics:
            t.add_column(title(m), justify="right")
        for line in lines:
            t.add_row(*line)
        console.print(t)


def _print_sweep(key: str, scenario: str, rows: list[dict]) -> None:
    """The sweep's table on the console: one row per value and controller."""
    from asrl_cli.evaluation.tables import fmt, headline_metrics, title

    metrics = headline_metrics(rows[0], rank=True)
    t = Table(title=f"sweep {key} on {scenario}")
    for col in (key, "controller", *(title(m) for m in metrics)):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(r["value"], r["controller"], *(fmt(m, r.get(m)) for m in metrics))
    console.print(t)


def _claim_cells(out: Path, name: str, episodes: int, record: int):
    """Hold a grid's or sweep's OUT; the first write asked of its disk is one cell."""
    from asrl_cli.evaluation.record import VIDEO_BYTES
    from asrl_cli.evaluation.runner import RESULT_BYTES_PER_EPISODE

    need = RESULT_BYTES_PER_EPISODE * episodes + VIDEO_BYTES * record
    return outputs.claim_dir(out, command=invocation(name), need_bytes=need)


def _begin_cells(target: outputs.Claim, cells) -> None:
    """Mark OUT incomplete once every cell's scenario and policy loaded (a typo in an override
    or a damaged policy leaves OUT untouched)."""
    from asrl_cli.evaluation.cells import cell_ids

    cell_ids(cells)
    target.begin(
        "The cells under cells/ are complete (each is written whole); the tables and figures "
        "here, if any, are from an earlier run."
    )


@user_errors
def report_cmd(
    dirs: Annotated[
        list[Path], typer.Argument(help="Grid, sweep, eval or training run directories.")
    ],
    out: Annotated[Path, typer.Option(help="Report directory.")] = Path("report"),
) -> None:
    """One markdown report (OUT/index.md) with the tables and figures of grids and sweeps and
    the learning curves of training runs."""
    from asrl_cli.evaluation.report import build_report, detect

    with outputs.claim_dir(out, command=invocation("report")) as target:
        for directory in dirs:
            detect(directory)  # bad inputs leave OUT untouched
        target.begin("The report's pages and figures here may be partly old, partly new.")
        index = build_report(dirs, out)
        target.finish()
    console.print(f"wrote {index}")
