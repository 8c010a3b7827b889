"""The docs tell the truth: the DSL reference is generated from the schema, and the tutorial's
scenario validates, compiles and runs, with the error message it quotes."""

from __future__ import annotations

import json
import re
from pathlib import Path

from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.scenario.docgen import generate

DOCS = Path(__file__).resolve().parents[1] / "docs"
runner = CliRunner()


def test_dsl_reference_is_up_to_date():
    assert (DOCS / "dsl.md").read_text() == generate(), "run `asrl docs` to regenerate"


def tutorial_scenario() -> str:
    blocks = re.findall(r"```yaml\n(.*?)```", (DOCS / "tutorial.md").read_text(), re.S)
    (full,) = [b for b in blocks if b.startswith("# tutorial_hovercraft.yaml")]
    return full


def test_tutorial_scenario_runs(tmp_path):
    path = tmp_path / "tutorial_hovercraft.yaml"
    path.write_text(tutorial_scenario())
    for args in (["validate", str(path)], ["compile", str(path)]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    for flag in ("--gamma", "--od-cbf"):
        out = tmp_path / flag.strip("-")
        result = runner.invoke(
            app,
            ["eval", "--scenario", str(path), flag, "0.3", "--episodes", "2", "--out", str(out)],
        )
        assert result.exit_code == 0, result.output
        assert json.loads((out / "summary.json").read_text())["episodes"] == 2


def test_tutorial_quotes_the_real_error(tmp_path):
    text = tutorial_scenario()
    h_line = 'h: "dist - D_s - closing^2 / (2 * a_brake)"'
    path = tmp_path / "tutorial_hovercraft.yaml"
    path.write_text(text.replace(h_line, h_line.replace("D_s", "D_z")))
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    quoted = re.search(
        r"tutorial_hovercraft\.yaml:(\d+:\d+: [^\n(]*)", (DOCS / "tutorial.md").read_text()
    ).group(1)
    assert quoted in result.output, result.output


def test_docs_replaces_an_existing_reference(tmp_path):
    """`asrl docs` rewrites the file it is pointed at (an existing file is an output to replace,
    not a directory in the way)."""
    out = tmp_path / "dsl.md"
    out.write_text("stale\n")
    result = CliRunner().invoke(app, ["docs", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_text() == generate()
