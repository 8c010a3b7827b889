"""`asrl report`: one markdown page over grid, sweep, evaluation and training directories.

Each grid/sweep directory becomes a section with its table (summary.md / sweep.md, headings
moved one level down) and its figure; the CSVs and PNGs are copied into `OUT/<section>/` so the
report is self-contained. Training run directories share one learning-curve figure (seeds of a
scenario as mean and band, `plots.plot_runs`). An `asrl eval --out` directory adds its summary.
"""

from __future__ import annotations

import json
from pathlib import Path

from asrl_cli import outputs
from asrl_cli.evaluation.tables import fmt, headline_metrics, markdown_table, title

KINDS = {
    "grid": ("summary.md", "results.csv", "ablation.png"),
    "sweep": ("sweep.md", "sweep.csv", "generalization.png"),
}


def detect(directory: Path) -> str:
    """grid, sweep, run (training) or eval; raises FileNotFoundError for anything else, and
    ValueError for a directory whose last run did not finish (its results are not current)."""
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: no such directory")
    marker = directory / outputs.INCOMPLETE
    if marker.is_file():
        first = marker.read_text(errors="replace").strip().splitlines()[:1]
        raise ValueError(
            f"{directory} is marked incomplete ({marker}: {first[0] if first else 'no details'}"
            "); the results there are not those of its last command: run that again"
        )
    for kind, (table, csv_name, _) in KINDS.items():
        if (directory / table).is_file() and (directory / csv_name).is_file():
            return kind
    if (directory / "progress.csv").is_file():
        return "run"
    if (directory / "summary.json").is_file():
        return "eval"
    raise FileNotFoundError(
        f"{directory}: not a grid (results.csv), sweep (sweep.csv), training run (progress.csv) "
        "or evaluation (summary.json) directory"
    )


def _demote(markdown: str) -> list[str]:
    return [f"#{line}" if line.startswith("#") else line for line in markdown.splitlines()]


def _slug(directory: Path, taken: set[str]) -> str:
    base = directory.resolve().name or "dir"
    slug, n = base, 2
    while slug in taken:
        slug, n = f"{base}-{n}", n + 1
    taken.add(slug)
    return slug


def _results_section(directory: Path, kind: str, out: Path, slug: str) -> list[str]:
    table, csv_name, figure = KINDS[kind]
    target = out / slug
    target.mkdir(parents=True, exist_ok=True)
    lines = _demote((directory / table).read_text())
    for name in (csv_name, figure, table):
        if (directory / name).is_file():
            outputs.copy_file(directory / name, target / name)
    if (target / figure).is_file():
        lines += ["", f"![{kind} {slug}]({slug}/{figure})"]
    lines += ["", f"Data: [{csv_name}]({slug}/{csv_name}), source `{directory}`.", ""]
    return lines


def _eval_section(directory: Path) -> list[str]:
    summary = json.loads((directory / "summary.json").read_text())
    metrics = headline_metrics(summary)
    row = [summary.get("controller", "?"), *(fmt(m, summary.get(m)) for m in metrics)]
    return [
        f"## Evaluation: {directory.name}",
        "",
        *markdown_table(["controller", *(title(m) for m in metrics)], [row]),
        "",
        f"{summary.get('episodes', '?')} episodes, seed {summary.get('seed', '?')}, "
        f"source `{directory}`.",
        "",
    ]


def build_report(directories: list[Path], out: Path) -> Path:
    """Write OUT/index.md (and the copied tables and figures); return its path."""
    from asrl_cli.evaluation.plots import plot_runs

    kinds = [(d, detect(d)) for d in directories]  # every directory checked before writing
    out.mkdir(parents=True, exist_ok=True)
    taken: set[str] = set()
    lines = ["# asrl report", "", "Sources: " + ", ".join(f"`{d}`" for d in directories), ""]
    runs = [d for d, k in kinds if k == "run"]
    for directory, kind in kinds:
        if kind in KINDS:
            lines += _results_section(directory, kind, out, _slug(directory, taken))
        elif kind == "eval":
            lines += _eval_section(directory)
    if runs:
        curves = plot_runs(runs, out / "learning_curves.png")
        lines += [
            "## Learning curves",
            "",
            "Return, cost against the cost limit, the Lagrange multiplier and gamma; seeds of "
            "one scenario as their mean with a min-max band.",
            "",
            f"![learning curves]({curves.name})",
            "",
            "Runs: " + ", ".join(f"`{r}`" for r in runs),
            "",
        ]
    return outputs.write_text(out / "index.md", "\n".join(lines))
