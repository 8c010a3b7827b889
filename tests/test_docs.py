"""The docs tell the truth: the DSL reference is generated from the schema, and the tutorial's
scenario validates, compiles and runs, with the error message it quotes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from asrl_cli.cli import app
from asrl_cli.scenario.docgen import generate

DOCS = Path(__file__).resolve().parents[1] / "docs"
runner = CliRunner()


def test_dsl_reference_is_up_to_date():
    assert (DOCS / "dsl.md").read_text() == generate(), "run `asrl docs` to regenerate"


def tutorial_scenario(name: str = "tutorial_hovercraft.yaml") -> str:
    blocks = re.findall(r"```yaml\n(.*?)```", (DOCS / "tutorial.md").read_text(), re.S)
    (full,) = [b for b in blocks if b.startswith(f"# {name}\n")]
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


def test_tutorial_class_k_form_runs_and_its_refusal_is_quoted(tmp_path):
    """Section 6: the exponential form extends the tutorial's scenario and runs under S-CBF and
    OD-CBF; the gamma * h^2 form is refused with the message the tutorial quotes."""
    (tmp_path / "tutorial_hovercraft.yaml").write_text(tutorial_scenario())
    text = tutorial_scenario("tutorial_hovercraft_exp.yaml")
    path = tmp_path / "tutorial_hovercraft_exp.yaml"
    path.write_text(text)
    for flag in ("--gamma", "--od-cbf"):
        out = tmp_path / flag.strip("-")
        result = runner.invoke(
            app,
            ["eval", "--scenario", str(path), flag, "0.3", "--episodes", "2", "--out", str(out)],
        )
        assert result.exit_code == 0, result.output
    path.write_text(
        text.replace("{form: exponential, rate: 0.5}", '{form: expression, alpha: "gamma * h^2"}')
    )
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    quoted = re.search(
        r"^(tutorial_hovercraft_exp\.yaml:\d+:\d+: .*)$", (DOCS / "tutorial.md").read_text(), re.M
    ).group(1)
    assert quoted in result.output, result.output


def test_tutorial_order_2_barrier_runs_and_its_order_1_form_is_refused(tmp_path):
    """Section 7: the distance barrier of order 2 runs under S-CBF and OD-CBF; without
    `order: 2` it is refused with the message the tutorial quotes."""
    (tmp_path / "tutorial_hovercraft.yaml").write_text(tutorial_scenario())
    text = tutorial_scenario("tutorial_hovercraft_order2.yaml")
    path = tmp_path / "tutorial_hovercraft_order2.yaml"
    path.write_text(text)
    for flag in ("--gamma", "--od-cbf"):
        out = tmp_path / flag.strip("-")
        result = runner.invoke(
            app,
            ["eval", "--scenario", str(path), flag, "0.3", "--episodes", "2", "--out", str(out)],
        )
        assert result.exit_code == 0, result.output
    path.write_text(
        text.replace("      order: 2\n", "").replace("      inner: [{gamma: 0.5}]\n", "")
    )
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    quoted = re.search(
        r"^(tutorial_hovercraft_order2\.yaml:\d+:\d+: .*)$",
        (DOCS / "tutorial.md").read_text(),
        re.M,
    ).group(1)
    assert quoted in result.output, result.output


def test_tutorial_obstacles_run(tmp_path):
    """Section 8: obstacles in the world and a barrier per obstacle, under S-CBF and OD-CBF."""
    (tmp_path / "tutorial_hovercraft.yaml").write_text(tutorial_scenario())
    path = tmp_path / "tutorial_hovercraft_obstacles.yaml"
    path.write_text(tutorial_scenario("tutorial_hovercraft_obstacles.yaml"))
    for flag in ("--gamma", "--od-cbf"):
        out = tmp_path / flag.strip("-")
        result = runner.invoke(
            app,
            ["eval", "--scenario", str(path), flag, "0.3", "--episodes", "2", "--out", str(out)],
        )
        assert result.exit_code == 0, result.output


def test_docs_replaces_an_existing_reference(tmp_path):
    """`asrl docs` rewrites the file it is pointed at (an existing file is an output to replace,
    not a directory in the way)."""
    out = tmp_path / "dsl.md"
    out.write_text("stale\n")
    result = CliRunner().invoke(app, ["docs", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_text() == generate()


# --------------------------------------------------------------- the tutorial's real circuits

ROOT = DOCS.parent
SHARED = ROOT.parent / "shared"


def _racing_section() -> str:
    text = (DOCS / "tutorial.md").read_text()
    return text[text.index("## 10. Racing on a real circuit") :]


def _yaml_block(section: str, first_line: str) -> str:
    blocks = re.findall(r"```yaml\n(.*?)```", section, re.S)
    (block,) = [b for b in blocks if b.startswith(first_line)]
    return block


def test_racing_tutorial_imports_races_and_draws_its_tracks(tmp_path, monkeypatch):
    """Section 6 as written: its import commands on the shared circuits, `track show`, the
    scenario on the imported track, the per-episode choice, its quoted error and the
    `import:` track file."""
    assert SHARED.is_dir(), f"{SHARED} is missing: CI checks out the track data beside the repo"
    section = _racing_section()
    monkeypatch.chdir(ROOT)  # the commands name ../shared/tracks from the repository root
    imports = re.findall(r"^asrl (track import \S+ .*--out )tracks/(\S+)$", section, re.M)
    assert len(imports) == 3
    for head, name in imports:
        args = [*head.split(), str(tmp_path / "tracks" / name)]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    (show,) = re.findall(r"^asrl track show tracks/(\S+) --out \S+$", section, re.M)
    png = tmp_path / "austin.png"
    result = runner.invoke(
        app, ["track", "show", str(tmp_path / "tracks" / show), "--out", str(png)]
    )
    assert result.exit_code == 0 and png.stat().st_size > 10_000, result.output
    base = str(ROOT / "scenarios" / "racing_2opp.yaml")
    for name in ("racing_austin.yaml", "racing_mix.yaml"):
        text = _yaml_block(section, f"# {name}").replace("scenarios/racing_2opp.yaml", base)
        (tmp_path / name).write_text(text)
        assert runner.invoke(app, ["validate", str(tmp_path / name)]).exit_code == 0
        out = tmp_path / "runs" / name
        short = ["--episodes", "2", "--set", "world.timeout_s=1.0", "--out", str(out)]
        result = runner.invoke(
            app, ["eval", "--scenario", str(tmp_path / name), "--gamma", "0.5", *short]
        )
        assert result.exit_code == 0, result.output
        assert json.loads((out / "summary.json").read_text())["episodes"] == 2
    mix = tmp_path / "racing_mix.yaml"
    mix.write_text(mix.read_text().replace("tracks/General1.yaml", "tracks/Genral1.yaml"))
    result = runner.invoke(app, ["validate", str(mix)])
    assert result.exit_code == 2
    quoted = re.search(r"racing_mix\.yaml(:\d+:\d+: [^`]*)`", section).group(1)
    assert f"{mix}{quoted}" in result.output, result.output
    pointer = tmp_path / "tracks" / "yas_import.yaml"
    block = _yaml_block(section, "# tracks/yas_import.yaml")
    pointer.write_text(block.replace("../../shared/", f"{SHARED}/"))
    from asrl_cli.worlds.track_files import read_track

    imported = read_track(tmp_path / "tracks" / "yas.yaml")
    assert read_track(pointer).length == pytest.approx(imported.length, rel=1e-3)


def _plaza_commands() -> list[list[str]]:
    """The command lines of the tutorial's plaza section (section 9)."""
    text = (DOCS / "tutorial.md").read_text()
    section = text.split("## 9. A whole family: the plaza", 1)[1].split("\n## ", 1)[0]
    (block,) = re.findall(r"```\n(asrl .*?)```", section, re.S)
    return [line.split()[1:] for line in block.strip().splitlines()]


def _shrunk(args: list[str], out: Path) -> list[str]:
    """A tutorial command at test size: fewer episodes and gammas, short episodes, output in
    a temporary directory."""
    small = {"--episodes": "1", "--gammas": "2", "--steps": "64"}
    shrunk = [small[args[i - 1]] if i and args[i - 1] in small else a for i, a in enumerate(args)]
    if "--out" in shrunk:
        k = shrunk.index("--out") + 1
        shrunk[k] = str(out / Path(shrunk[k]).name)
    if shrunk[0] != "validate":
        shrunk += ["--set", "world.timeout_steps=12"]
    return shrunk


def test_tutorial_plaza_excerpt_is_the_shipped_file():
    """Section 9 quotes scenarios/plaza.yaml: every key of the excerpt has the shipped value."""
    from ruamel.yaml import YAML

    excerpt = YAML(typ="safe").load(tutorial_scenario("plaza_excerpt.yaml"))
    shipped = YAML(typ="safe").load((DOCS.parent / "scenarios" / "plaza.yaml").read_text())

    def same(part, full, where):
        if isinstance(part, dict):
            for key, value in part.items():
                assert key in full, f"{where}.{key} is not in plaza.yaml"
                same(value, full[key], f"{where}.{key}")
        elif isinstance(part, list) and part and isinstance(part[0], dict) and "name" in part[0]:
            by_name = {b["name"]: b for b in full}
            for item in part:
                same(item, by_name[item["name"]], f"{where}[{item['name']}]")
        else:
            assert part == full, f"{where}: tutorial {part!r}, plaza.yaml {full!r}"

    same(excerpt, shipped, "plaza")


def test_tutorial_plaza_commands_run(tmp_path):
    """Every command of section 9 but training (test_every_command trains every shipped
    scenario at a tiny size; the slow test below runs the tutorial's line)."""
    commands = [c for c in _plaza_commands() if c[0] != "train"]
    assert [c[0] for c in commands] == ["validate", "eval", "render", "grid"]
    for args in commands:
        result = runner.invoke(app, _shrunk(args, tmp_path))
        assert result.exit_code == 0, (args, result.output)
    summary = json.loads((tmp_path / "plaza" / "summary.json").read_text())
    assert summary["episodes"] == 1
    assert (tmp_path / "plaza.gif").stat().st_size > 0
    assert (tmp_path / "plaza_grid" / "results.csv").is_file()


@pytest.mark.slow
def test_tutorial_plaza_training_line_runs(tmp_path):
    (args,) = [c for c in _plaza_commands() if c[0] == "train"]
    result = runner.invoke(app, [*args, "--runs", str(tmp_path), "--no-progress"])
    assert result.exit_code == 0, result.output
