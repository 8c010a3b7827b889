"""The `asrl` app: one file per command group (this package), composed here in the order
`asrl --help` lists them."""

from __future__ import annotations

import warnings

import typer

from asrl_cli.commands import bench, cells, evaluate, scenario, track, train
from asrl_cli.commands._common import report

app = typer.Typer(
    help="Adaptive safe multi-agent RL with adaptive control barrier functions.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command()(scenario.validate)
app.add_typer(track.track_app, name="track")
app.command()(scenario.schema)
app.command()(scenario.docs)
app.command(name="compile")(scenario.compile_cmd)
app.command(name="eval")(evaluate.eval_cmd)
app.command()(evaluate.render)
app.command()(train.train)
app.command(name="train-grid")(train.train_grid)
app.command()(train.ship)
app.command()(train.plot)
app.command()(bench.bench)
app.command()(cells.grid)
app.command()(cells.sweep)
app.command(name="report")(cells.report_cmd)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """asrl's own warnings are messages for people: `warning: ...` on stderr."""
    from asrl_cli.rl.checkpoint import UnsealedFileWarning

    if issubclass(category, UnsealedFileWarning):
        report(f"warning: {message}")
    else:
        _default_show_warning(message, category, filename, lineno, file, line)


_default_show_warning = warnings.showwarning


def main() -> None:
    warnings.showwarning = _show_warning
    app()
