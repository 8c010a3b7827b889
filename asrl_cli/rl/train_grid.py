"""`asrl train-grid`: algorithms x seeds x scenarios as resumable training cells.

A cell is one training run: a scenario (name or path, with the grid's ``--set`` overrides), an
algorithm (``training.algorithm.name``) and a seed. Its run directory is
``OUT/<scenario name>/<algorithm>/s<seed>/``, a normal run directory (config.json,
progress.csv, training_episodes.csv, checkpoints/, scenario.yaml), so `asrl plot`, `asrl
report`, `asrl eval --policy` and `asrl train --resume` all work on it.

Resumable, like `asrl grid`: a finished cell (``done.json``) is never rerun; a cell with a
``checkpoints/resume.pt`` continues from it (a killed grid loses at most the update in flight of
each running cell); a cell with neither starts over. A cell directory that holds a run of a
different scenario text (other overrides, an edited file) is refused, so results are not mixed.
A cell's directory is held while it trains (`asrl_cli.outputs.claim_dir`, as `asrl train` holds
its run): two grids on one ``--out`` can share the work of a long grid, each training the cells
the other is not, and ``--status`` tells a cell that trains now from one that was killed.

Each cell runs in its own process (``spawn``, one per run, on the local pool or as a Ray task
of one CPU), with ``training.rollout_workers=0`` unless the grid's overrides set it: the grid
is the parallelism, and a run's results then do not depend on how many cells run at once.
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import multiprocessing.connection
import os
import signal
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TYPE_CHECKING, Any

from asrl_cli import outputs
from asrl_cli.child_process import die_with_parent, init_pool_worker
from asrl_cli.rl.checkpoint import atomic_write_text

if TYPE_CHECKING:
    from asrl_cli.scenario.registry import LoadedScenario

DONE = "done.json"
ERROR = "error.txt"
BUSY = "busy: "
"""How the failure text of a cell held by another command begins: it gets no error.txt (it
is not failed, it is training elsewhere)."""


@dataclass
class TrainCell:
    """One training run of the grid.

    :param scenario: scenario file or shipped name.
    :param algorithm: ``training.algorithm.name``.
    :param seed: ``training.seed``.
    :param overrides: the grid's ``--set`` overrides (applied before the algorithm and seed).
    :param steps: ``training.total_steps``, or None for the scenario's.
    """

    scenario: str
    algorithm: str
    seed: int
    overrides: list[str] = field(default_factory=list)
    steps: int | None = None

    def all_overrides(self) -> list[str]:
        out = list(self.overrides)
        if not any(o.split("=", 1)[0].strip() == "training.rollout_workers" for o in out):
            out.append("training.rollout_workers=0")
        out += [f"training.algorithm.name={self.algorithm}", f"training.seed={self.seed}"]
        if self.steps is not None:
            out.append(f"training.total_steps={self.steps}")
        return out


@dataclass
class TrainCellResult:
    cell: TrainCell
    run_dir: Path
    ran: bool  # False: finished in an earlier call
    done: dict[str, Any]


def cell_run_dir(out: Path, cell: TrainCell, scenario_name: str) -> Path:
    return Path(out) / scenario_name / cell.algorithm / f"s{cell.seed}"


def run_training_cell(cell: TrainCell, run_dir: str, parent_pid: int | None = None) -> str | None:
    """Bring one cell up to date in this process; its failure as text (None: done), also
    written to the cell's ``error.txt``. A cell that another command is training now fails
    with text that starts with ``BUSY`` and gets no error.txt."""
    if parent_pid is not None:
        die_with_parent(parent_pid)
    try:
        _run_cell(cell, Path(run_dir))
    except outputs.OutputBusy as exc:
        return f"{BUSY}{exc}"
    except Exception as exc:
        text = f"{type(exc).__name__}: {exc}\n\n{traceback.format_exc()}"
        record_failure(Path(run_dir), text)
        return text
    return None


def record_failure(run: Path, text: str) -> None:
    """``error.txt`` of a failed cell (what ``--status`` shows until a later call ends it);
    a disk too full for it must not hide the failure itself."""
    try:
        run.mkdir(parents=True, exist_ok=True)
        outputs.write_text(run / ERROR, text)
    except OSError:
        pass


def _run_cell(cell: TrainCell, run: Path) -> None:
    from asrl_cli.envs.factory import compile_file
    from asrl_cli.rl import session
    from asrl_cli.rl.trainer import train

    if (run / DONE).is_file():
        return
    compiled = compile_file(cell.scenario, cell.all_overrides())
    # held from here to done.json, as `asrl train` holds its run: a second grid on the same
    # --out, or `asrl train --resume` of this cell, is refused instead of writing beside it
    with outputs.claim_dir(
        run, command="asrl train-grid", need_bytes=session.RUN_SPACE_BYTES, label="cell"
    ):
        if (run / DONE).is_file():  # finished by the holder before us
            return
        resolved = run / session.RESOLVED
        _check_same_scenario(run, compiled.loaded)
        atomic_write_text(compiled.loaded.standalone_text(), resolved)
        resume = (run / "checkpoints" / "resume.pt").is_file()
        config = None if resume else compiled.spec.training
        if not resume and (run / "config.json").exists():
            (run / "config.json").unlink()  # killed before its first update: start over
        result = train(
            session.ScenarioEnvs(resolved),
            config,
            run,
            scenario_text=compiled.loaded.record_text,
            resume=resume,
            progress=False,
        )
        done = {
            "cell": asdict(cell),
            "updates": result.updates,
            "steps": result.global_step,
            "wall_s": result.wall_s,
            "final_lambda": result.final_lambda,
            "best_eval": result.best_eval,
            "last_eval": result.last_eval,
        }
        outputs.write_json(run / DONE, done)
        (run / ERROR).unlink(missing_ok=True)  # an earlier call's failure is over


class TrainCellsFailed(RuntimeError):
    """Some cells raised (or are trained by another command); the rest are saved, and
    ``results`` holds those that are done. Each traceback is in ``<run dir>/error.txt``."""

    def __init__(self, failures: list[tuple[Path, str]], results: list[TrainCellResult]):
        self.failures, self.results = failures, results
        first, text = failures[0]
        super().__init__(
            f"{len(failures)} cell(s) failed; the first, {first}: {text.splitlines()[0]}"
        )


def build_cells(
    scenarios: Sequence[str],
    algorithms: Sequence[str],
    seeds: Sequence[int],
    overrides: Sequence[str] = (),
    steps: int | None = None,
) -> list[TrainCell]:
    """Every (scenario, algorithm, seed), in that nesting order; checks the names first."""
    from asrl_cli.scenario.algorithms import ALGORITHM_NAMES

    unknown = [a for a in algorithms if a not in ALGORITHM_NAMES]
    if unknown:
        raise ValueError(
            f"unknown algorithm(s) {', '.join(unknown)}; known: {', '.join(ALGORITHM_NAMES)}"
        )
    if not algorithms or not seeds or not scenarios:
        raise ValueError("give at least one scenario, algorithm and seed")
    return [
        TrainCell(s, a, int(seed), list(overrides), steps)
        for s in scenarios
        for a in algorithms
        for seed in seeds
    ]


def run_train_grid(
    cells: Sequence[TrainCell],
    out: Path,
    workers: int = 1,
    backend: str = "local",
    on_cell: Callable[[TrainCellResult], None] | None = None,
) -> list[TrainCellResult]:
    """Run every unfinished cell (see the module docstring); results in cell order.

    :param cells: from ``build_cells``.
    :param out: the grid directory.
    :param workers: cells at once (local processes, or the CPUs of a local Ray instance).
    :param backend: ``local`` or ``ray`` (``RAY_ADDRESS`` for a cluster).
    :param on_cell: called as each cell finishes (or is found finished).
    :raises TrainCellsFailed: after the others finished, if some cells raised.
    """
    from asrl_cli.evaluation.backends import Backend
    from asrl_cli.scenario.registry import load_scenario

    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    out = Path(out)
    dirs: list[Path] = []
    for cell in cells:  # every scenario and override checked before anything runs
        loaded = load_scenario(cell.scenario, cell.all_overrides())
        run = cell_run_dir(out, cell, loaded.spec.name)
        _check_same_scenario(run, loaded)
        dirs.append(run)
    out.mkdir(parents=True, exist_ok=True)
    _add_to_manifest(out, cells, dirs)
    todo = [i for i, d in enumerate(dirs) if not (d / DONE).is_file()]
    ran = set(todo)
    results: dict[int, TrainCellResult] = {}
    failures: list[tuple[Path, str]] = []

    def finished(i: int, error: str | None, crashed: bool = False) -> None:
        if error is not None:
            failures.append((dirs[i], error))
            if crashed:  # its process died (or its Ray task failed): it wrote nothing
                record_failure(dirs[i], error)
            return
        result = TrainCellResult(cells[i], dirs[i], i in ran, _read_done(dirs[i]))
        results[i] = result
        if on_cell is not None:
            on_cell(result)

    for i in range(len(dirs)):
        if i not in ran:
            finished(i, None)
    if Backend(backend) is Backend.ray and todo:
        from asrl_cli.evaluation.backends import run_tasks

        calls = [(cells[i], str(dirs[i].absolute()), None) for i in todo]

        def done(k: int, value: Any, error: BaseException | None) -> None:
            if error is not None:
                finished(todo[k], f"{type(error).__name__}: {error}", crashed=True)
            else:
                finished(todo[k], value)

        run_tasks(run_training_cell, calls, workers, done)
    elif workers == 1 and todo:
        # in this process, as `asrl train` runs (its own process is the one per run)
        for i in todo:
            finished(i, run_training_cell(cells[i], str(dirs[i])))
    elif todo:
        _run_pool(cells, dirs, todo, workers, finished)
    if failures:
        raise TrainCellsFailed(failures, [results[i] for i in sorted(results)])
    return [results[i] for i in range(len(cells))]


def _run_pool(cells, dirs, todo, workers, finished) -> None:
    """At most ``workers`` cells at once, each in a process of its own (spawned: torch and
    casadi state of one run never reach the next). A process that dies -- an OOM kill, a
    crash inside a solver -- fails its own cell only; the others train on."""
    ctx = multiprocessing.get_context("spawn")
    queue = deque(todo)
    running: dict[Connection, tuple[int, BaseProcess]] = {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                i = queue.popleft()
                receive, send = ctx.Pipe(duplex=False)
                process = ctx.Process(
                    target=_cell_process,
                    args=(cells[i], str(dirs[i]), os.getpid(), send),
                    name=f"train-grid {dirs[i].name}",
                )
                process.start()
                send.close()  # the child's end: EOF here once the child is gone
                running[receive] = (i, process)
            for receive in multiprocessing.connection.wait(list(running)):
                i, process = running.pop(receive)
                try:
                    error, crashed = receive.recv(), False
                except EOFError:  # died before it could answer
                    error, crashed = None, True
                receive.close()
                process.join()
                if crashed:
                    error = _death(process)
                finished(i, error, crashed=crashed)
    except BaseException:  # Ctrl-C: end the running cells now; their last updates are saved
        for _, process in running.values():
            process.terminate()
        for _, process in running.values():
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
        raise


def _cell_process(cell: TrainCell, run_dir: str, parent_pid: int, send: Connection) -> None:
    init_pool_worker(parent_pid)  # dies with the grid; Ctrl-C is the grid's to handle
    send.send(run_training_cell(cell, run_dir))
    send.close()


def _death(process: BaseProcess) -> str:
    code = process.exitcode
    if code is not None and code < 0:
        name = signal.Signals(-code).name if -code in signal.valid_signals() else str(-code)
        why = " (out of memory, or killed by hand?)" if -code == signal.SIGKILL else ""
        return f"CellProcessDied: the cell's process was killed by signal {name}{why}"
    return f"CellProcessDied: the cell's process exited with code {code} without a result"


def _add_to_manifest(out: Path, cells: Sequence[TrainCell], dirs: Sequence[Path]) -> None:
    """``train_grid.json`` lists every cell that any call trained in ``out`` (what `asrl
    report OUT` reads): two grids sharing one --out, or a rerun of some cells, keep the
    others listed."""
    manifest = out / "train_grid.json"
    with outputs.claim_file(manifest, command="asrl train-grid"):
        listed: dict[str, dict[str, Any]] = {}
        if manifest.is_file():
            try:
                listed = {c["run_dir"]: c for c in json.loads(manifest.read_text())["cells"]}
            except (ValueError, KeyError, TypeError):
                listed = {}  # unreadable: rebuilt from this call's cells
        for cell, run in zip(cells, dirs, strict=True):
            rel = str(run.relative_to(out))
            listed[rel] = {**asdict(cell), "run_dir": rel}
        outputs.write_json(manifest, {"cells": list(listed.values())})


def _check_same_scenario(run: Path, loaded: LoadedScenario) -> None:
    """Refuse a cell directory that holds a run of another scenario text (where the files sit,
    `files_relative_to`, does not count: a grid copied to another checkout resumes)."""
    from asrl_cli.rl.session import RESOLVED
    from asrl_cli.scenario.loader import load_document
    from asrl_cli.scenario.registry import record_text

    resolved = run / RESOLVED
    if not resolved.is_file():
        return
    if record_text(load_document(resolved).data) != loaded.record_text:
        raise ValueError(
            f"{run} holds a run of another scenario text (other --set overrides or an edited "
            "scenario); give train-grid another --out or remove that directory"
        )


@dataclass
class CellStatus:
    """Where one cell stands, read from its run directory without training.

    :param state: ``running`` (a live command holds its directory), ``done``
        (``done.json``), ``failed`` (``error.txt`` of the last call; it resumes from ``steps``
        if that is above 0), ``resumable`` (``checkpoints/resume.pt``) or ``new``.
    :param steps: env steps reached (0: none saved).
    :param total_steps: the cell's budget.
    :param wall_s: training wall time so far.
    :param recent: mean return and violation probability of the last (up to) 100 training
        episodes, the paper's measure; None before the first episode.
    :param error: the first line of ``error.txt`` for a failed cell.
    :param holder: for a running cell, the command that trains it (command, pid, since).
    """

    cell: TrainCell
    run_dir: Path
    state: str
    steps: int
    total_steps: int
    wall_s: float
    recent: tuple[float, float] | None = None
    error: str | None = None
    holder: str | None = None


def grid_status(cells: Sequence[TrainCell], out: Path) -> list[CellStatus]:
    """What `run_train_grid` would find in ``out``, cell by cell; writes nothing. A cell
    directory of another scenario text is refused as it would be by a run."""
    from asrl_cli.scenario.registry import load_scenario

    found = []
    for cell in cells:
        loaded = load_scenario(cell.scenario, cell.all_overrides())
        run = cell_run_dir(Path(out), cell, loaded.spec.name)
        _check_same_scenario(run, loaded)
        steps, wall_s = _last_progress(run)
        error = run / ERROR
        holder = outputs.holder_of(run)
        if holder is not None:
            state = "running"
        elif (run / DONE).is_file():
            done = _read_done(run)
            state, steps, wall_s = "done", int(done.get("steps", steps)), done.get("wall_s", wall_s)
        elif error.is_file():
            state = "failed"
        elif (run / "checkpoints" / "resume.pt").is_file():
            state = "resumable"
        else:
            state, steps, wall_s = "new", 0, 0.0
        found.append(
            CellStatus(
                cell=cell,
                run_dir=run,
                state=state,
                steps=steps,
                total_steps=loaded.spec.training.total_steps,
                wall_s=float(wall_s),
                recent=_recent_episodes(run) if state != "new" else None,
                error=_first_line(error) if state == "failed" else None,
                holder=holder,
            )
        )
    return found


def _first_line(path: Path) -> str:
    lines = path.read_text().splitlines()
    return lines[0] if lines else f"{path.name} is empty"


def _last_progress(run: Path) -> tuple[int, float]:
    """(env steps, wall seconds) of the last update in ``progress.csv``; (0, 0) if none."""
    progress = run / "progress.csv"
    if not progress.is_file():
        return 0, 0.0
    with open(progress, newline="") as f:
        tail = deque(csv.DictReader(f), maxlen=1)
    if not tail:
        return 0, 0.0
    last = tail[0]
    return int(float(last["steps"])), float(last["wall_s"])


def _recent_episodes(run: Path, window: int = 100) -> tuple[float, float] | None:
    """(mean return, violation probability) of the last ``window`` training episodes."""
    episodes = run / "training_episodes.csv"
    if not episodes.is_file():
        return None
    with open(episodes, newline="") as f:
        tail = deque(csv.DictReader(f), maxlen=window)
    if not tail:
        return None
    returns = [float(r["return"]) for r in tail]
    violations = [float(r["cost"]) > 0 for r in tail]
    return sum(returns) / len(tail), sum(violations) / len(tail)


def _read_done(run: Path) -> dict[str, Any]:
    return json.loads((run / DONE).read_text())


__all__ = [
    "DONE",
    "CellStatus",
    "TrainCell",
    "TrainCellResult",
    "TrainCellsFailed",
    "build_cells",
    "cell_run_dir",
    "grid_status",
    "run_train_grid",
    "run_training_cell",
]
