"""What every command file shares: the consoles, the error policy (bad input is a message and
exit code 2, never a traceback), the `Annotated` options used by more than one command, and
the progress bar and summary table."""

from __future__ import annotations

import errno
import functools
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from asrl_cli import outputs
from asrl_cli.evaluation.backends import Backend, RayUnavailable
from asrl_cli.scenario.errors import ScenarioError

console = Console()
err_console = Console(stderr=True)

SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set", help="Override a scenario key, e.g. --set world.n_agents=5 (repeatable)."
    ),
]


def report(text: str) -> None:
    """Error text goes to stderr unwrapped: one `file:line:col: path: message` per line."""
    sys.stderr.write(text.rstrip("\n") + "\n")


# Errors of the file system that are the user's to fix (a full disk, a read-only directory),
# not bugs: a message and exit code 2.
USER_OS_ERRNOS = frozenset(
    {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR}
)


def user_errors(fn):
    """Bad input is a message and exit code 2, never a traceback; Ctrl-C is exit code 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except ScenarioError as exc:
            report(str(exc))
            raise typer.Exit(2) from None
        except (ValueError, FileNotFoundError, FileExistsError, RayUnavailable) as exc:
            # ValueError includes refused policy files and mismatched spaces.
            report(f"error: {exc}")
            raise typer.Exit(2) from None
        except outputs.OutputError as exc:  # --out unusable, busy, or the disk full
            report(f"error: {exc}")
            raise typer.Exit(2) from None
        except OSError as exc:
            if exc.errno not in USER_OS_ERRNOS:
                raise
            if outputs.is_no_space(exc):
                exc = outputs.no_space(Path(exc.filename or "."), exc)
            report(f"error: {exc}")
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            report("interrupted")
            raise typer.Exit(130) from None

    return wrapper


def invocation(name: str) -> str:
    """What holds an output, for the message of a second command on it."""
    return f"asrl {name}"


PolicyOption = Annotated[Path | None, typer.Option(help="A trained policy file (.pt).")]
GammaOption = Annotated[float | None, typer.Option(help="Fixed gamma (S-CBF).")]
OdOption = Annotated[float | None, typer.Option("--od-cbf", help="OD-CBF with this nominal gamma.")]
NominalOption = Annotated[
    str | None,
    typer.Option(help="Racing: the ego's built-in low level, local_plan or lattice (ablation)."),
]
BackendOption = Annotated[
    Backend,
    typer.Option(
        help="Where the work runs: local worker processes, or Ray tasks (the cluster at "
        "RAY_ADDRESS, else a local Ray of --workers CPUs; pip install 'asrl\\[ray]'). "
        "The results do not depend on it."
    ),
]


def check_backend(backend: Backend) -> None:
    """Refuse `--backend ray` without Ray before anything runs (exit 2)."""
    if backend is Backend.ray:
        from asrl_cli.evaluation.backends import require_ray

        require_ray()


def progress_bar() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
    )


def print_summary(summary: dict, title: str) -> None:
    t = Table(title=title)
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_column("95% CI", justify="right")
    for key, value in summary.items():
        if key.endswith("_ci95") or key in ("controller", "scenario_sha256", "versions"):
            continue
        ci = summary.get(f"{key}_ci95")
        ci_text = f"[{ci[0]:.3f}, {ci[1]:.3f}]" if ci else ""
        t.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value), ci_text)
    console.print(t)


VaryOption = Annotated[
    list[str] | None,
    typer.Option(
        "--vary",
        help="Vary a scenario key: KEY=V1,V2,... or a range KEY=A..B (integers) or "
        "KEY=A..B:STEP. Repeatable: the values are crossed.",
    ),
]
WorkersOption = Annotated[
    int,
    typer.Option(min=1, help="Worker processes (1: this process); results do not depend on it."),
]
CellsRecordOption = Annotated[
    int,
    typer.Option(
        min=0,
        help="GIFs of the first N episodes of each cell, with the gamma trace, in "
        "OUT/cells/<cell_id>/videos/ (replayed from their seeds: the numbers do not change; "
        "complete cells only record their missing videos).",
    ),
]
CellsOutOption = Annotated[
    Path, typer.Option(help="Output directory; running the same command again resumes it.")
]
