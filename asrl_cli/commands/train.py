"""`asrl train`, `asrl train-grid`, `asrl ship`, `asrl plot`: training runs and their policies."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from asrl_cli import outputs
from asrl_cli.commands._common import (
    BackendOption,
    SetOption,
    check_backend,
    console,
    invocation,
    report,
    user_errors,
)
from asrl_cli.evaluation.backends import Backend


@user_errors
def train(
    scenario: Annotated[str | None, typer.Argument(help="Scenario file or shipped name.")] = None,
    steps: Annotated[int | None, typer.Option(help="training.total_steps (env steps).")] = None,
    seed: Annotated[int | None, typer.Option(help="training.seed.")] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the run in this directory.")] = None,
    runs: Annotated[Path, typer.Option(help="Where new run directories go.")] = Path("runs"),
    progress: Annotated[bool, typer.Option(help="Live progress display.")] = True,
    set_: SetOption = None,
) -> None:
    """Train a policy with the scenario's `training:` block: ASRL (PPO + PID-Lagrangian) by
    default, a safe-RL baseline with --set training.algorithm.name=ppo_lag (cppo_pid, ipo,
    ppo_saute, cpo, ddpg_lag, td3_lag)."""
    from asrl_cli.rl import session
    from asrl_cli.scenario.loader import OptionOverride

    try:
        if resume is not None:
            if scenario is not None or set_:
                raise ValueError(
                    "--resume continues a run with its own scenario: give no other one"
                )
            result = session.resume(resume, total_steps=steps, progress=progress)
        else:
            if scenario is None:
                raise ValueError("give a scenario to train, or --resume RUN_DIR")
            overrides = list(set_ or [])
            if steps is not None:
                overrides.append(
                    OptionOverride(f"training.total_steps={steps}", f"--steps {steps}")
                )
            if seed is not None:
                overrides.append(OptionOverride(f"training.seed={seed}", f"--seed {seed}"))
            result = session.start(scenario, overrides, runs, progress=progress)
    except session.TrainingStopped as stop:
        _report_stopped_training(stop)
        raise typer.Exit(130 if stop.interrupted else 2) from None
    best = result.best_eval or {}
    ret, cost = best.get("return_mean", float("nan")), best.get("cost_mean", float("nan"))
    console.print(
        f"run {result.run_dir}: {result.global_step} steps in {result.wall_s:.0f} s, "
        f"lambda {result.final_lambda:.3g}; best evaluation return {ret:.3f}, cost {cost:.3f}"
    )
    console.print(f"policy: {result.best_checkpoint or result.last_checkpoint}")


def _report_stopped_training(stop) -> None:
    """Where a stopped training's checkpoint is, and the command that continues it."""
    resume = shlex.join(["asrl", "train", "--resume", str(stop.run_dir)])
    checkpoint = stop.checkpoint()
    if checkpoint is None:
        where = (
            f"no checkpoint yet in {stop.run_dir} (the first update had not finished); "
            "resuming starts the run again in the same directory"
        )
    else:
        path, update, steps = checkpoint
        where = (
            f"the last checkpoint is {path} (update {update}, {steps:,} steps; policy "
            f"{path.with_name('last.pt')}); at most the update in progress is lost"
        )
    prefix = "interrupted" if stop.interrupted else f"error: {stop.reason}"
    report(f"{prefix}: {where}\nresume with:\n  {resume}")


@user_errors
def train_grid(
    scenarios: Annotated[list[str], typer.Argument(help="Scenario files or shipped names.")],
    algorithms: Annotated[
        str, typer.Option(help="Comma-separated training.algorithm.name values.")
    ] = "asrl",
    seeds: Annotated[str, typer.Option(help="Comma-separated seeds.")] = "0",
    out: Annotated[
        Path, typer.Option(help="Grid directory (OUT/<scenario>/<algo>/s<seed>).")
    ] = Path("runs/train_grid"),
    steps: Annotated[int | None, typer.Option(help="training.total_steps of every run.")] = None,
    workers: Annotated[int, typer.Option(min=1, help="Runs at once (one process each).")] = 1,
    backend: BackendOption = Backend.local,
    set_: SetOption = None,
    status: Annotated[
        bool,
        typer.Option(
            "--status",
            help="Show where each cell stands (running, done, resumable at N steps, failed, "
            "new) and exit; trains nothing.",
        ),
    ] = False,
) -> None:
    """Train algorithms x seeds x scenarios as resumable cells: a finished run is not rerun,
    an interrupted one resumes from its checkpoint."""
    from asrl_cli.rl.train_grid import BUSY, TrainCellsFailed, build_cells, run_train_grid

    check_backend(backend)
    names = [a.strip() for a in algorithms.split(",") if a.strip()]
    try:
        seed_list = [int(x) for x in seeds.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--seeds {seeds!r}: expected integers, e.g. 0,1,2") from None
    cells = build_cells(scenarios, names, seed_list, list(set_ or []), steps)
    if status:
        _print_grid_status(cells, out)
        return

    def on_cell(result) -> None:
        state = "trained" if result.ran else "already done"
        console.print(f"{state}: {result.run_dir} ({result.done.get('steps')} steps)")

    try:
        results = run_train_grid(cells, out, workers, backend.value, on_cell)
    except KeyboardInterrupt:
        report("interrupted: run the same command again to resume the cells from their last update")
        raise typer.Exit(130) from None
    except TrainCellsFailed as exc:
        if exc.results:
            console.print(_grid_table(out, exc.results))
        for path, text in exc.failures:
            if text.startswith(BUSY):  # trained by another command: not failed, not done here
                report(f"skipped: {text.removeprefix(BUSY)}")
            else:
                report(f"error: {path}: {text.splitlines()[0]}")
        raise typer.Exit(1) from None
    console.print(_grid_table(out, results))


def _grid_table(out: Path, results) -> Table:
    table = Table(title=f"train-grid {out}")
    for col in ("scenario", "algorithm", "seed", "steps", "best return", "best cost", "run"):
        table.add_column(col, justify="right" if col in ("seed", "steps") else "left")
    for r in results:
        best = r.done.get("best_eval") or {}
        table.add_row(
            r.cell.scenario,
            r.cell.algorithm,
            str(r.cell.seed),
            str(r.done.get("steps")),
            f"{best.get('return_mean', float('nan')):.3f}",
            f"{best.get('cost_mean', float('nan')):.3f}",
            str(r.run_dir),
        )
    return table


def _print_grid_status(cells, out: Path) -> None:
    from asrl_cli.rl.train_grid import grid_status

    found = grid_status(cells, out)
    table = Table(title=f"train-grid {out}: status")
    table.add_column("cell", no_wrap=True)  # <scenario>/<algorithm>/s<seed>
    table.add_column("state")
    table.add_column("env steps", justify="right", no_wrap=True)
    table.add_column("wall", justify="right")
    table.add_column("return", justify="right")  # the last 100 training episodes
    table.add_column("cost", justify="right")
    for s in found:
        wall = f"{s.wall_s / 60:.1f} min" if s.wall_s > 0 else "-"
        cell = str(s.run_dir.relative_to(out))
        recent = ("-", "-") if s.recent is None else (f"{s.recent[0]:.3f}", f"{s.recent[1]:.2f}")
        table.add_row(cell, s.state, f"{s.steps:,} / {s.total_steps:,}", wall, *recent)
    console.print(table)
    console.print("return, cost: the last 100 training episodes (cost: share with a violation)")
    for s in found:
        if s.holder is not None:
            console.print(f"running: {s.run_dir.relative_to(out)}: {s.holder}")
        if s.error is not None:  # the next train-grid call reruns it, resuming if it can
            console.print(f"failed: {s.run_dir.relative_to(out)}: {s.error}")
    states = ("running", "done", "resumable", "failed", "new")
    counts = {state: sum(s.state == state for s in found) for state in states}
    left = sum(max(s.total_steps - s.steps, 0) for s in found if s.state != "done")
    summary = ", ".join(f"{n} {state}" for state, n in counts.items() if n)
    console.print(f"{summary}; {left:,} env steps left")


@user_errors
def ship(
    run: Annotated[Path, typer.Argument(help="Training run directory.")],
    name: Annotated[str, typer.Option(help="File name in policies/.")],
    scenario: Annotated[str, typer.Option(help="Scenario to evaluate on.")],
    gammas: Annotated[
        str, typer.Option(help="Fixed gammas to compare with.")
    ] = "0.1,0.3,0.5,0.7,0.9",
    episodes: int = 100,
    seed: int = 0,
    command: Annotated[str, typer.Option(help="The training command, for the card.")] = "",
) -> None:
    """Copy a run's best policy to policies/ with its card, curves and a fixed-gamma comparison."""
    from asrl_cli.evaluation.ship import ship as ship_policy

    values = [float(g) for g in gammas.split(",") if g.strip()]
    dest = Path("policies")
    need = sum(p.stat().st_size for p in run.glob("checkpoints/*.pt") if p.is_file())
    with outputs.claim_file(
        dest / f"{name}.pt", command=invocation("ship"), need_bytes=need, label="--name"
    ):
        target = ship_policy(
            run, name, scenario, values, episodes, seed, command or f"asrl train {scenario}", dest
        )
    console.print(f"wrote {target} and its card {target.with_suffix('.md')}")


@user_errors
def plot(
    runs: Annotated[list[Path], typer.Argument(help="Training run directories.")],
    out: Annotated[Path, typer.Option(help="PNG to write.")] = Path("curves.png"),
) -> None:
    """Learning curves (return, cost with the limit, lambda, gamma) of training runs."""
    from asrl_cli.evaluation.plots import plot_runs

    with outputs.claim_file(out, command=invocation("plot")):
        console.print(f"wrote {plot_runs(runs, out)}")
