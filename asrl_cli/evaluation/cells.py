"""Cells: the unit of work of `asrl grid` and `asrl sweep`, and a resumable pool that runs them.

A cell is one scenario setting (name or path plus `--set` overrides), one controller (S-CBF with
a fixed gamma, OD-CBF with a nominal gamma, or a trained policy), an optional racing nominal,
and a number of episodes whose seeds come from the cell seed (`episode_seeds`). A cell's result
depends on nothing else, so it is the same whichever worker runs it and in whichever order.

Results live in `OUT/cells/<cell_id>/episodes.csv` and `summary.json`. The id hashes the cell's
content - the validated scenario after every override without its `training:` block, the
controller, the policy file's payload (its bytes without the checksum seal), the episode count
and seed - not the spelling of the scenario path, so `navigation` and
`scenarios/navigation.yaml` share results, and editing a training hyperparameter or a comment
keeps them. A track file is named, not hashed: edit a track and give the grid a new OUT. A cell
directory appears complete or not at all (written aside, then renamed; a failed write leaves
nothing), and complete cells are never run again: an interrupted grid reruns only its missing
cells.

With `record=N`, a cell also keeps GIFs of its first N episodes in `videos/episode_<i>.gif`,
replayed from the evaluated seeds after the results are written (see `record.record_episodes`):
the results do not depend on recording, the cell id does not either, and a complete cell
without its videos only records them.

The cells run in this process, in a pool of spawned worker processes (`backend="local"`), or as
Ray tasks (`backend="ray"`, see `backends.py`); every backend calls the same `execute_cell`.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import queue as queue_mod
import shutil
import signal
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rich.progress import Progress

from asrl_cli.child_process import die_with_parent, stop_pool
from asrl_cli.envs.contract import summary_metrics_of
from asrl_cli.evaluation.backends import Backend
from asrl_cli.evaluation.controllers import nominal_override
from asrl_cli.evaluation.runner import (
    EpisodeRecord,
    episode_seeds,
    read_episodes,
    summarize,
    write_results,
)

CONTROLLER_KINDS = ("fixed", "od_cbf", "policy")
START_METHOD = "spawn"  # see run_cells: no fork of a process holding torch/casadi state
ID_LENGTH = 12


@dataclass
class Cell:
    """One scenario setting x one controller x `episodes` seeded episodes.

    :param scenario: scenario file or shipped name.
    :param controller: `{"kind": "fixed" | "od_cbf", "gamma": g}` or
        `{"kind": "policy", "path": "policy.pt"}`.
    :param episodes: number of episodes.
    :param seed: cell seed; episode i runs with `episode_seeds(seed, episodes)[i]`.
    :param overrides: `--set KEY=VALUE` overrides of the scenario.
    :param nominal: racing: the ego's built-in low level (`agents.ego.nominal.kind`).
    """

    scenario: str
    controller: dict[str, Any]
    episodes: int
    seed: int = 0
    overrides: list[str] = field(default_factory=list)
    nominal: str | None = None

    def __post_init__(self) -> None:
        kind = self.controller.get("kind")
        if kind not in CONTROLLER_KINDS:
            raise ValueError(f"controller kind must be one of {CONTROLLER_KINDS}, got {kind!r}")
        if kind == "policy":
            if "path" not in self.controller:
                raise ValueError("a policy controller needs a 'path'")
        elif not 0 < float(self.controller.get("gamma", -1)) <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.controller.get('gamma')!r}")
        if self.episodes < 1:
            raise ValueError(f"a cell needs at least one episode, got {self.episodes}")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def command_line(name: str, *parts: tuple[str, object]) -> str:
    """The `asrl NAME ...` line that reproduces a grid or sweep, for its pages: each part is
    (flag, value or list of values); None and False are left out, True is the bare flag, an
    empty flag puts the value alone (a positional argument)."""
    import shlex

    words = ["asrl", name]
    for flag, value in parts:
        for v in value if isinstance(value, list | tuple) else [value]:
            if v is None or v is False:
                continue
            words += [flag] if flag else []
            words += [] if v is True else [str(v)]
    return shlex.join(words)


def controller_overrides(controller: dict[str, Any]) -> list[str]:
    """The class-K overrides of a fixed-gamma (S-CBF) or OD-CBF controller; none for a policy."""
    kind = controller["kind"]
    if kind == "fixed":
        return ["safety.class_k.gamma=fixed", f"safety.class_k.value={controller['gamma']!r}"]
    if kind == "od_cbf":
        return [
            "safety.class_k.gamma=optimal_decay",
            f"safety.class_k.value={controller['gamma']!r}",
        ]
    return []


def setting_overrides(cell: Cell) -> list[str]:
    """The scenario setting's overrides: the cell's own, then the racing nominal."""
    extra = [nominal_override(cell.nominal)] if cell.nominal else []
    return [*cell.overrides, *extra]


def cell_overrides(cell: Cell) -> list[str]:
    """Every override the cell's scenario is loaded with, in the order they apply."""
    return [*setting_overrides(cell), *controller_overrides(cell.controller)]


def controller_label(controller: dict[str, Any]) -> str:
    kind = controller["kind"]
    if kind == "fixed":
        return f"S-CBF gamma={controller['gamma']:g}"
    if kind == "od_cbf":
        return f"OD-CBF gamma={controller['gamma']:g}"
    return f"policy {controller['path']}"


def episode_sha256(scenario: str, overrides: Sequence[str] = ()) -> str:
    """sha256 of what decides the scenario's episodes after the overrides (see
    `LoadedScenario.episode_sha256`), without compiling. Raises ScenarioError."""
    from asrl_cli.scenario.registry import load_scenario

    return load_scenario(scenario, overrides).episode_sha256


def cell_id(cell: Cell, _memo: dict[tuple, str] | None = None) -> str:
    """A short stable hash of what determines the cell's results (see the module docstring).

    :param _memo: shared by `cell_ids` so a grid loads each scenario and hashes each policy once.
    """
    memo = {} if _memo is None else _memo
    controller = dict(cell.controller)
    if controller["kind"] == "policy":
        path = Path(controller.pop("path"))
        if not path.is_file():
            raise FileNotFoundError(f"no policy file {path}")
        key = ("policy", str(path))
        if key not in memo:
            from asrl_cli.rl.checkpoint import load_policy_file, payload_sha256

            # A corrupted, truncated or unsafe policy is refused here, before any cell runs.
            # The key is the payload's: sealing a file (seal_file) keeps its cells' ids.
            load_policy_file(path)
            memo[key] = payload_sha256(path)
        controller["sha256"] = memo[key]
    # The setting's text (the controller is hashed on its own): one load per grid setting.
    setting = setting_overrides(cell)
    key = ("scenario", cell.scenario, *setting)
    if key not in memo:
        memo[key] = episode_sha256(cell.scenario, setting)
    payload = {
        "episode_sha256": memo[key],
        "overrides": list(cell.overrides),
        "nominal": cell.nominal,
        "controller": controller,
        "episodes": cell.episodes,
        "seed": cell.seed,
    }
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:ID_LENGTH]


def cell_ids(cells: Sequence[Cell]) -> list[str]:
    memo: dict[tuple, str] = {}
    return [cell_id(c, memo) for c in cells]


# ------------------------------------------------------------------------------ one cell


@contextmanager
def cell_controller(cell: Cell, render_mode: str | None = None) -> Iterator[tuple[Any, Any, Any]]:
    """(compiled scenario, env, controller) of the cell; the env is closed on the way out.

    :param render_mode: "rgb_array" for recording.
    """
    from asrl_cli.envs.factory import compile_file, env_from_compiled
    from asrl_cli.evaluation.runner import BuiltinController, attach_policy

    compiled = compile_file(cell.scenario, cell_overrides(cell))
    env = env_from_compiled(compiled, render_mode=render_mode)
    threads = None
    try:
        if cell.controller["kind"] == "policy":
            import torch

            env, controller = attach_policy(env, cell.controller["path"])
            # One thread: the same arithmetic in every worker, and no oversubscription of cores.
            threads = torch.get_num_threads()
            torch.set_num_threads(1)
        else:
            controller = BuiltinController(env)
        yield compiled, env, controller
    finally:
        if threads is not None:
            torch.set_num_threads(threads)
        env.close()


def run_cell(
    cell: Cell, on_episode: Callable[[EpisodeRecord], None] | None = None
) -> tuple[list[EpisodeRecord], dict]:
    """Run the cell's episodes in this process: (per-episode records, summary)."""
    from asrl_cli.evaluation.runner import run_episodes

    with cell_controller(cell) as (compiled, env, controller):
        records = run_episodes(
            env, controller, episode_seeds(cell.seed, cell.episodes), on_episode=on_episode
        )
        domain_metrics = summary_metrics_of(env)
    summary = summarize(
        records,
        seed=cell.seed,
        scenario_sha256=compiled.loaded.sha256,
        controller=controller_label(cell.controller),
        domain_metrics=domain_metrics,
    )
    return records, summary


def cell_dir(out_dir: Path, cid: str) -> Path:
    return Path(out_dir) / "cells" / cid


def is_complete(directory: Path) -> bool:
    return (directory / "episodes.csv").is_file() and (directory / "summary.json").is_file()


def read_summary(directory: Path) -> dict:
    return json.loads((directory / "summary.json").read_text())


def videos_dir(directory: Path) -> Path:
    from asrl_cli.evaluation.record import VIDEOS

    return Path(directory) / VIDEOS


def wanted_videos(cell: Cell, record: int) -> range:
    """Indices of the episodes whose videos `record=N` asks for: the first N."""
    return range(min(max(record, 0), cell.episodes))


def missing_videos(cell: Cell, directory: Path, record: int) -> list[int]:
    """The wanted videos not in the cell directory yet (each GIF is written atomically, so a
    file that is there is whole)."""
    from asrl_cli.evaluation.record import video_file

    folder = videos_dir(directory)
    return [i for i in wanted_videos(cell, record) if not video_file(folder, i).is_file()]


def record_cell(
    cell: Cell, directory: Path, record: int, on_video: Callable[[Path], None] | None = None
) -> list[Path]:
    """Record the missing videos of the cell's first `record` episodes into `videos/`.

    The episodes are replayed from their seeds on a rendering env and checked against the
    cell's episodes.csv (length and return), so a video shows the episode that was counted.
    """
    from asrl_cli.evaluation.record import record_episodes

    missing = missing_videos(cell, directory, record)
    if not missing:
        return []
    rows = read_episodes(Path(directory) / "episodes.csv")
    expected = {
        i: (int(rows[i]["length_steps"]), float(rows[i]["episode_return"])) for i in missing
    }
    seeds = episode_seeds(cell.seed, cell.episodes)
    with cell_controller(cell, render_mode="rgb_array") as (_, env, controller):
        done = record_episodes(
            env,
            controller,
            [(i, seeds[i]) for i in missing],
            videos_dir(directory),
            expected=expected,
            on_video=on_video,
        )
    return [Path(d["path"]) for d in done]


def execute_cell(
    cell: Cell,
    cid: str,
    directory: Path,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    record: int = 0,
    on_video: Callable[[Path], None] | None = None,
) -> None:
    """Bring the cell's directory up to date: if it is not complete, run the cell and write the
    directory atomically (aside first, then renamed into place); then record the videos of
    its first `record` episodes that are missing.
    """
    directory = Path(directory)
    if not is_complete(directory):
        records, summary = run_cell(cell, on_episode)
        summary = {"cell_id": cid, **summary, "cell": cell.to_json()}
        tmp = directory.parent / f".tmp-{directory.name}"
        if tmp.exists():
            shutil.rmtree(tmp)  # left by a killed run
        try:
            write_results(tmp, records, summary)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)  # a full disk leaves no half-written cell
            raise
        if directory.exists():
            shutil.rmtree(directory)  # incomplete: files deleted by hand or a foreign layout
        os.replace(tmp, directory)
    if record:
        record_cell(cell, directory, record, on_video)
    directory.with_suffix(".error.txt").unlink(missing_ok=True)


# ------------------------------------------------------------------------------ the pool

_episode_queue: Any = None  # the worker's end of the progress queue: "episodes" | "videos"


def _init_worker(episode_queue: Any, parent_pid: int | None) -> None:
    global _episode_queue
    die_with_parent(parent_pid)  # a killed grid leaves no worker running its cells
    _episode_queue = episode_queue
    # Ctrl-C is the parent's to handle: it stops the workers (see _stop), so a worker never
    # half-handles an interrupt and then takes the next cell from the queue.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _tick(bar: str) -> None:
    if _episode_queue is not None:  # None in a Ray task: progress there is per cell
        _episode_queue.put(bar)


class CellError(RuntimeError):
    """A cell's failure as plain text (a worker's exceptions need not survive pickling);
    `no_space`: it was a full disk, which is the user's to fix, not a bug."""

    def __init__(self, message: str, details: str = "", no_space: bool = False):
        super().__init__(message, details, no_space)
        self.message, self.details, self.no_space = message, details, no_space

    def __str__(self) -> str:
        return self.message

    @classmethod
    def wrap(cls, exc: BaseException) -> CellError:
        from asrl_cli.outputs import is_no_space

        no_space = is_no_space(exc)
        message = str(exc) if no_space else f"{type(exc).__name__}: {exc}"
        return cls(message, traceback.format_exc(), no_space)


def _execute_in_worker(cell: Cell, cid: str, directory: str, record: int = 0) -> CellError | None:
    """A pool worker's or a Ray task's cell: its failure is returned, as plain text."""
    try:
        execute_cell(
            cell,
            cid,
            Path(directory),
            lambda _: _tick("episodes"),
            record,
            lambda _: _tick("videos"),
        )
    except Exception as exc:
        return CellError.wrap(exc)
    return None


@dataclass
class CellResult:
    """A cell with its id, its directory and its summary (read back from summary.json)."""

    cell: Cell
    cell_id: str
    directory: Path
    summary: dict
    ran: bool  # False: complete from an earlier run, skipped
    videos: list[Path] = field(default_factory=list)  # the first `record` episodes' GIFs


class CellsFailed(RuntimeError):
    """Some cells raised; the others are saved, so a rerun resumes with the failed ones.
    Each failure's traceback is in `OUT/cells/<cell_id>.error.txt`."""

    def __init__(self, failures: list[tuple[str, CellError]]):
        self.failures = failures
        first_id, first = failures[0]
        super().__init__(f"{len(failures)} cell(s) failed; the first, {first_id}: {first}")

    @property
    def no_space(self) -> CellError | None:
        """The first failure that was a full disk, if any."""
        return next((e for _, e in self.failures if e.no_space), None)


def _record_failure(out_dir: Path, cid: str, exc: BaseException) -> tuple[str, CellError]:
    error = exc if isinstance(exc, CellError) else CellError(f"{type(exc).__name__}: {exc}")
    path = cell_dir(out_dir, cid).with_suffix(".error.txt")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"{error.message}\n\n{error.details}")
    except OSError:
        path.unlink(missing_ok=True)  # a full disk: the message still reaches the user
    return cid, error


def run_cells(
    cells: Sequence[Cell],
    workers: int = 1,
    out_dir: Path = Path("."),
    progress: Progress | None = None,
    description: str = "cells",
    start_method: str = START_METHOD,
    record: int = 0,
    backend: Backend | str = Backend.local,
) -> list[CellResult]:
    """Run every cell whose results are not in `out_dir/cells/` yet; results in input order.

    :param cells: the cells (a cell listed twice runs once).
    :param workers: processes (local: 1 runs the cells in this process; ray: the CPUs of the
        local Ray instance, unless `RAY_ADDRESS` names a cluster).
    :param out_dir: where `cells/<cell_id>/` directories go.
    :param progress: a rich Progress to add a cells bar and an episodes bar (and a videos bar)
        to.
    :param description: the cells bar's label.
    :param start_method: "spawn" (default) or "forkserver": fresh interpreters, never a fork
        of this process with its torch threads and loaded native libraries.
    :param record: GIFs of each cell's first `record` episodes in `cells/<cell_id>/videos/`;
        complete cells missing some are visited only to record them.
    :param backend: "local" (processes of this machine) or "ray" (Ray tasks).
    :raises CellsFailed: after the other cells finished, if some cells raised.
    :raises RayUnavailable: backend "ray" without Ray installed.
    """
    backend = Backend(backend)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if record < 0:
        raise ValueError(f"record must be at least 0, got {record}")
    if backend is Backend.ray:
        from asrl_cli.evaluation.backends import require_ray

        require_ray()  # before anything runs
    ids = cell_ids(cells)  # loads every scenario: bad overrides fail here, early
    unique: dict[str, Cell] = {}
    for cid, cell in zip(ids, cells, strict=True):
        unique.setdefault(cid, cell)
    # Per cell still to visit: (needs its results, videos to record). A cell run afresh
    # records all its wanted videos (an incomplete directory is replaced whole).
    work: dict[str, tuple[bool, int]] = {}
    for cid, cell in unique.items():
        directory = cell_dir(out_dir, cid)
        if not is_complete(directory):
            work[cid] = (True, len(wanted_videos(cell, record)))
        elif record and (missing := missing_videos(cell, directory, record)):
            work[cid] = (False, len(missing))
    todo = {cid: unique[cid] for cid in work}
    tasks: dict[str, Any] = {}
    if progress is not None:
        tasks["cells"] = progress.add_task(
            description, total=len(unique), completed=len(unique) - len(todo)
        )
        tasks["episodes"] = progress.add_task(
            "  episodes", total=sum(todo[c].episodes for c, (run, _) in work.items() if run)
        )
        if any(videos for _, videos in work.values()):
            tasks["videos"] = progress.add_task(
                "  videos", total=sum(videos for _, videos in work.values())
            )

    def advance(bar: str, amount: int = 1) -> None:
        if progress is not None and bar in tasks and amount:
            progress.advance(tasks[bar], amount)

    failures: list[tuple[str, CellError]] = []
    if backend is Backend.ray and todo:
        failures = _run_ray(todo, work, workers, out_dir, record, advance)
    elif workers == 1 or len(todo) <= 1:
        for cid, cell in todo.items():
            try:
                execute_cell(
                    cell,
                    cid,
                    cell_dir(out_dir, cid),
                    lambda _: advance("episodes"),
                    record,
                    lambda _: advance("videos"),
                )
            except Exception as exc:  # reported together below
                failures.append(_record_failure(out_dir, cid, CellError.wrap(exc)))
            advance("cells")
    elif todo:
        failures = _run_pool(todo, workers, out_dir, start_method, record, advance)
    if failures:
        raise CellsFailed(failures)
    results = []
    for cid, cell in zip(ids, cells, strict=True):
        directory = cell_dir(out_dir, cid)
        if record:
            from asrl_cli.evaluation.record import video_file

            videos = [video_file(videos_dir(directory), i) for i in wanted_videos(cell, record)]
        else:
            videos = []
        results.append(
            CellResult(
                cell=cell,
                cell_id=cid,
                directory=directory,
                summary=read_summary(directory),
                ran=work.get(cid, (False, 0))[0],
                videos=videos,
            )
        )
    return results


def _run_pool(
    todo: dict[str, Cell],
    workers: int,
    out_dir: Path,
    start_method: str,
    record: int,
    advance: Callable[..., None],
) -> list[tuple[str, CellError]]:
    ctx = multiprocessing.get_context(start_method)
    episode_queue = ctx.Queue()

    def drain() -> None:
        while True:
            try:
                advance(episode_queue.get_nowait())
            except queue_mod.Empty:
                return

    failures: list[tuple[str, CellError]] = []
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(todo)),
        mp_context=ctx,
        initializer=_init_worker,
        # a forkserver's children are its own, not ours: they die with it (it dies with us)
        initargs=(episode_queue, None if start_method == "forkserver" else os.getpid()),
    )
    try:
        futures: dict[Future, str] = {
            pool.submit(_execute_in_worker, cell, cid, str(cell_dir(out_dir, cid)), record): cid
            for cid, cell in todo.items()
        }
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            drain()
            for future in done:
                error = future.exception() or future.result()
                if error is not None:
                    failures.append(_record_failure(out_dir, futures[future], error))
                advance("cells")
        drain()
    except BaseException:  # Ctrl-C above all: stop now, keep the finished cells
        _stop(pool)
        raise
    pool.shutdown(wait=True)
    episode_queue.close()
    return failures


def _run_ray(
    todo: dict[str, Cell],
    work: dict[str, tuple[bool, int]],
    workers: int,
    out_dir: Path,
    record: int,
    advance: Callable[..., None],
) -> list[tuple[str, CellError]]:
    """The cells as Ray tasks of `_execute_in_worker`, as the pool runs them; the bars advance
    per finished cell. Ctrl-C cancels the unfinished tasks and keeps the finished cells."""
    from asrl_cli.evaluation.backends import run_tasks

    order = list(todo.items())
    failures: list[tuple[str, CellError]] = []

    def done(index: int, value: CellError | None, error: BaseException | None) -> None:
        cid, cell = order[index]
        failure = error if error is not None else value
        if failure is not None:
            failures.append(_record_failure(out_dir, cid, failure))
        needs_results, videos = work[cid]
        advance("episodes", cell.episodes if needs_results else 0)
        advance("videos", videos)
        advance("cells")

    calls = [(cell, cid, str(cell_dir(out_dir, cid).absolute()), record) for cid, cell in order]
    run_tasks(_execute_in_worker, calls, workers, done)
    return failures


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel the queued cells and end the running ones at once (their directories are
    written aside, so an unfinished cell leaves nothing that counts as complete)."""
    stop_pool(pool)
