"""Scenario loading: every user mistake is a positioned Problem inside one ScenarioError."""

from __future__ import annotations

import ast
import json
import textwrap
from pathlib import Path
from typing import Annotated, Literal, Union

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from asrl_cli.scenario.errors import Problem, ScenarioError, SourcePos, raise_problems
from asrl_cli.scenario.loader import (
    Document,
    Marks,
    apply_override,
    load_document,
    path_to_str,
    validate,
)

# --------------------------------------------------------------------------- helpers and models


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def problems_of(path: Path, overrides: tuple[str, ...] = ()) -> list[Problem]:
    with pytest.raises(ScenarioError) as info:
        load_document(path, overrides)
    assert type(info.value) is ScenarioError
    return info.value.problems


def validation_problems(doc: Document, model: type[BaseModel]) -> list[Problem]:
    with pytest.raises(ScenarioError) as info:
        validate(doc, model)
    assert type(info.value) is ScenarioError
    return info.value.problems


def at(problem: Problem) -> tuple[int, int]:
    assert problem.pos is not None
    return problem.pos.line, problem.pos.col


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Barrier(Strict):
    h: float
    gamma: float = 0.5


class Safety(Strict):
    barriers: list[Barrier] = []
    horizon: int = 10


class Scenario(Strict):
    name: str
    safety: Safety = Safety()


class Circle(Strict):
    kind: Literal["circle"]
    radius: float


class Box(Strict):
    kind: Literal["box"]
    size: list[float]

    @field_validator("size")
    @classmethod
    def two_sides(cls, value: list[float]) -> list[float]:
        if len(value) != 2:
            raise ValueError("size needs exactly 2 sides")
        return value


Shape = Annotated[Union[Circle, Box], Field(discriminator="kind")]  # noqa: UP007


class World(Strict):
    obstacles: list[Shape] = []
    goal: Shape | None = None
    named: dict[str, Shape] = {}


class Choice(Strict):
    choice: list[float]


class Span(Strict):
    span: tuple[float, float]

    @model_validator(mode="after")
    def ordered(self) -> Span:
        if self.span[0] > self.span[1]:
            raise ValueError("span: low must not exceed high")
        return self


class Params(Strict):
    values: dict[str, float | Choice | Span] = {}
    counts: dict[int, int] = {}

    @model_validator(mode="after")
    def not_both(self) -> Params:
        if "skip" in self.values and self.counts:
            raise ValueError("'skip' cannot be combined with counts")
        return self


# --------------------------------------------------------------------------- errors.py


def test_problem_str_omits_empty_parts() -> None:
    pos = SourcePos("a.yaml", 3, 5)
    assert str(Problem(pos, "safety.h", "bad")) == "a.yaml:3:5: safety.h: bad"
    assert str(Problem(pos, "", "bad")) == "a.yaml:3:5: bad"
    assert str(Problem(None, "", "bad")) == "bad"
    assert pos.shifted(2) == SourcePos("a.yaml", 3, 7)


def test_scenario_error_sorts_lines_and_raise_problems() -> None:
    late = Problem(SourcePos("a.yaml", 9, 1), "x", "late")
    early = Problem(SourcePos("a.yaml", 2, 4), "y", "early")
    with pytest.raises(ScenarioError) as info:
        raise_problems([late, early])
    assert str(info.value).splitlines() == ["a.yaml:2:4: y: early", "a.yaml:9:1: x: late"]
    raise_problems([])  # nothing collected: no error


def test_path_to_str() -> None:
    assert path_to_str(("safety", "barriers", 0, "h")) == "safety.barriers[0].h"
    assert path_to_str(()) == ""
    assert path_to_str(("a.b", 1)) == "['a.b'][1]"


# --------------------------------------------------------------------------- validation


def test_three_errors_reported_at_once_with_positions(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        "s.yaml",
        """
        name: demo
        safety:
          horizon: abc
          barriers:
            - h: 1.0
              gama: 0.3
            - gamma: 0.2
        """,
    )
    doc = load_document(path)
    problems = validation_problems(doc, Scenario)
    assert [str(p.pos.file) for p in problems] == [str(path)] * 3
    horizon, typo, missing = problems
    assert (at(horizon), horizon.path) == ((3, 12), "safety.horizon")
    assert horizon.message == "expected an integer, got 'abc'"
    assert (at(typo), typo.path) == ((6, 7), "safety.barriers[0]")
    assert typo.message.startswith("unknown key 'gama' (did you mean 'gamma'?)")
    assert "allowed keys: h, gamma" in typo.message
    assert (at(missing), missing.path) == ((7, 7), "safety.barriers[1]")
    assert missing.message == "missing required key 'h'"


def test_missing_top_level_key_points_at_document_start(tmp_path: Path) -> None:
    doc = load_document(write(tmp_path, "s.yaml", "safety: {horizon: 3}\n"))
    (problem,) = validation_problems(doc, Scenario)
    assert (at(problem), problem.path, problem.message) == (
        (1, 1),
        "",
        "missing required key 'name'",
    )


def test_valid_document_returns_model(tmp_path: Path) -> None:
    doc = load_document(write(tmp_path, "s.yaml", "name: ok\nsafety: {barriers: [{h: 2}]}\n"))
    scenario = validate(doc, Scenario)
    assert isinstance(scenario, Scenario)
    assert scenario.safety.barriers[0].h == 2.0


def test_discriminated_union_error_inside_variant(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        "w.yaml",
        """
        obstacles:
          - kind: circle
            radius: 1
          - kind: box
            size: [1, wide]
        goal: {kind: box, size: [1, 2, 3]}
        named:
          door: {kind: circle, raduis: 2}
        """,
    )
    problems = validation_problems(load_document(path), World)
    # the union tags ('box', 'circle') that pydantic puts in loc are not part of the paths
    assert [(at(p), p.path, p.message) for p in problems] == [
        ((5, 15), "obstacles[1].size[1]", "expected a number, got 'wide'"),
        ((6, 25), "goal.size", "size needs exactly 2 sides"),
        ((8, 9), "named.door", "missing required key 'radius'"),
        (
            (8, 24),
            "named.door",
            "unknown key 'raduis' (did you mean 'radius'?); allowed keys: kind, radius",
        ),
    ]


def test_discriminated_union_bad_tag(tmp_path: Path) -> None:
    path = write(tmp_path, "w.yaml", "obstacles:\n  - kind: cirle\n    radius: 1\n  - radius: 2\n")
    bad_tag, no_tag = validation_problems(load_document(path), World)
    assert (at(bad_tag), bad_tag.path) == ((2, 11), "obstacles[0].kind")
    assert "unknown kind 'cirle' (did you mean 'circle'?)" in bad_tag.message
    assert (at(no_tag), no_tag.path) == ((4, 5), "obstacles[1]")
    assert no_tag.message == "missing required key 'kind'"


def test_validation_error_position_follows_override(tmp_path: Path) -> None:
    path = write(tmp_path, "s.yaml", "name: demo\nsafety:\n  horizon: 3\n")
    doc = load_document(path, ["safety.horizon=lots"])
    (problem,) = validation_problems(doc, Scenario)
    assert problem.pos == SourcePos("<--set safety.horizon=lots>", 1, 16)
    assert problem.message == "expected an integer, got 'lots'"


def test_plain_union_reports_only_the_member_meant(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        "p.yaml",
        """
        values:
          a: {choice: x}
          b: {span: [3, 1]}
          c: [1]
        """,
    )
    problems = validation_problems(load_document(path), Params)
    assert [(at(p), p.path, p.message) for p in problems] == [
        ((2, 15), "values.a.choice", "expected a list, got 'x'"),
        ((3, 6), "values.b", "span: low must not exceed high"),  # validator-wrapped member
        ((4, 6), "values.c", "expected a number or a mapping, got a list"),
    ]


def test_model_validator_and_dict_key_errors(tmp_path: Path) -> None:
    path = write(tmp_path, "p.yaml", "values: {skip: 1}\ncounts:\n  one: 1\n")
    (key,) = validation_problems(load_document(path), Params)
    assert (at(key), key.path, key.message) == (
        (3, 3),
        "counts.one",
        "expected an integer, got 'one'",
    )
    doc = load_document(path, ["counts={1: 2}"])
    (whole,) = validation_problems(doc, Params)
    assert (at(whole), whole.path, whole.message) == (
        (1, 1),
        "",
        "'skip' cannot be combined with counts",
    )


# --------------------------------------------------------------------------- YAML problems


@pytest.mark.parametrize(
    ("text", "line", "needle"),
    [
        ("name: a\nsafety: [1, 2\nother: 3\n", 3, "expected ','"),
        ("name: a\nsafety: 1\nname: b\n", 3, "duplicate key"),
        ("name: a\nsafety:\n\thorizon: 3\n", 3, "tabs"),
        ("name: a\n---\nname: b\n", 2, "another document"),
        ("name: !custom 3\n", 1, "unsupported YAML tag"),
    ],
)
def test_yaml_errors_have_lines(tmp_path: Path, text: str, line: int, needle: str) -> None:
    (problem,) = problems_of(write(tmp_path, "bad.yaml", text))
    assert problem.pos is not None and problem.pos.line == line
    assert needle in problem.message


@pytest.mark.parametrize("text", ["", "# only a comment\n"])
def test_empty_file(tmp_path: Path, text: str) -> None:
    (problem,) = problems_of(write(tmp_path, "empty.yaml", text))
    assert problem.message == "empty scenario"


@pytest.mark.parametrize(("text", "kind"), [("- a\n- b\n", "a list"), ("just words\n", "value")])
def test_top_level_must_be_mapping(tmp_path: Path, text: str, kind: str) -> None:
    (problem,) = problems_of(write(tmp_path, "list.yaml", text))
    assert "must be a mapping" in problem.message and kind in problem.message


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    (missing,) = problems_of(tmp_path / "nope.yaml")
    assert "file not found" in missing.message and "nope.yaml" in missing.message
    (folder,) = problems_of(tmp_path)
    assert "directory" in folder.message
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"a: 1\nb: \xff\n")
    (problem,) = problems_of(binary)
    assert (at(problem), problem.message) == ((2, 4), "not valid UTF-8 text")


# --------------------------------------------------------------------------- extends


def test_extends_from_subdirectory_deep_merges(tmp_path: Path) -> None:
    base = write(
        tmp_path,
        "base/common.yaml",
        """
        name: base
        safety:
          horizon: 5
          barriers:
            - h: 1
            - h: 2
        tags: [a, b]
        """,
    )
    child = write(
        tmp_path,
        "scenarios/nav/child.yaml",
        """
        extends: ../../base/common.yaml
        safety:
          barriers:
            - h: 9
        extra: 1
        """,
    )
    doc = load_document(child)
    assert doc.data == {
        "name": "base",
        "safety": {"horizon": 5, "barriers": [{"h": 9}]},
        "tags": ["a", "b"],
        "extra": 1,
    }
    assert "extends" not in doc.data
    assert [p.resolve() for p in doc.files] == [child.resolve(), base.resolve()]
    assert doc.marks.value(("safety", "horizon")) == SourcePos(str(base), 3, 12)
    assert doc.marks.key(("name",)) == SourcePos(str(base), 1, 1)
    assert doc.marks.value(("safety", "barriers", 0, "h")) == SourcePos(str(child), 4, 10)
    assert doc.marks.value(("safety", "barriers", 1)) == doc.marks.value(("safety", "barriers"))


def test_extends_list_merged_in_order(tmp_path: Path) -> None:
    write(tmp_path, "a.yaml", "x: 1\ny: {p: 1, q: 1}\n")
    write(tmp_path, "b.yaml", "x: 2\ny: {q: 2}\n")
    child = write(tmp_path, "c.yaml", "extends: [a.yaml, b.yaml]\ny: {r: 3}\n")
    assert load_document(child).data == {"x": 2, "y": {"p": 1, "q": 2, "r": 3}}


def test_missing_extends_file_points_at_entry(tmp_path: Path) -> None:
    write(tmp_path, "ok.yaml", "x: 1\n")
    child = write(tmp_path, "c.yaml", "name: a\nextends:\n  - ok.yaml\n  - gone.yaml\n")
    (problem,) = problems_of(child)
    assert problem.pos == SourcePos(str(child), 4, 5)
    assert problem.path == "extends[1]"
    assert "file not found" in problem.message and "gone.yaml" in problem.message


def test_errors_in_several_extended_files_reported_together(tmp_path: Path) -> None:
    write(tmp_path, "a.yaml", "x: [1\n")
    write(tmp_path, "b.yaml", "- 1\n")
    child = write(tmp_path, "c.yaml", "extends: [a.yaml, b.yaml, c2.yaml]\n")
    files = {Path(p.pos.file).name for p in problems_of(child) if p.pos}
    assert files == {"a.yaml", "b.yaml", "c.yaml"}


def test_extends_cycle_refused(tmp_path: Path) -> None:
    a = write(tmp_path, "a.yaml", "extends: b.yaml\nx: 1\n")
    b = write(tmp_path, "b.yaml", "y: 2\nextends: a.yaml\n")
    (problem,) = problems_of(a)
    assert problem.message == f"cyclic extends: {a} -> {b} -> {a}"
    assert problem.pos == SourcePos(str(b), 2, 10)


def test_extends_must_be_paths(tmp_path: Path) -> None:
    (problem,) = problems_of(write(tmp_path, "c.yaml", "extends: {a: 1}\n"))
    assert problem.path == "extends" and at(problem) == (1, 10)


# --------------------------------------------------------------------------- overrides


@pytest.fixture
def base_doc(tmp_path: Path) -> Path:
    return write(
        tmp_path,
        "s.yaml",
        """
        name: demo
        safety:
          horizon: 10
          barriers:
            - {h: 1, gamma: walls}
            - {h: 2}
        """,
    )


@pytest.mark.parametrize(
    ("override", "path", "value"),
    [
        ("safety.horizon=3", ("safety", "horizon"), 3),
        ("safety.horizon=0.5", ("safety", "horizon"), 0.5),
        ("safety.horizon=true", ("safety", "horizon"), True),
        ("safety.horizon=[1, 2]", ("safety", "horizon"), [1, 2]),
        ("safety.barriers.0.gamma=cars", ("safety", "barriers", 0, "gamma"), "cars"),
        ("name=foo.yaml", ("name",), "foo.yaml"),
        ("name='3'", ("name",), "3"),
        (
            "noise.speed={normal: {mean: 0.6, std: 0.05}}",
            ("noise", "speed"),
            {"normal": {"mean": 0.6, "std": 0.05}},
        ),
    ],
)
def test_override_values(base_doc: Path, override: str, path: tuple, value: object) -> None:
    doc = load_document(base_doc, [override])
    node = doc.data
    for part in path:
        node = node[part]
    assert node == value and type(node) is type(value)
    file = f"<--set {override}>"
    value_col = override.index("=") + 2
    assert doc.marks.value(path) == SourcePos(file, 1, value_col)
    assert doc.marks.key(path) == SourcePos(file, 1, override.rindex(str(path[-1])) + 1)
    assert doc.marks.value(("name",) if path[0] != "name" else ("safety",)).file == str(base_doc)


def test_override_replaces_subtree_and_marks(base_doc: Path) -> None:
    doc = load_document(base_doc, ["safety.barriers=[{h: 7}]"])
    assert doc.data["safety"]["barriers"] == [{"h": 7}]
    file = "<--set safety.barriers=[{h: 7}]>"
    assert doc.marks.value(("safety", "barriers", 0, "h")) == SourcePos(file, 1, 22)
    assert doc.marks.value(("safety", "barriers", 1)) == SourcePos(file, 1, 17)
    assert doc.marks.is_quoted(("name",)) is False


def test_override_quoted_marks(base_doc: Path) -> None:
    doc = load_document(base_doc, ['name="x + 1"'])
    assert doc.marks.is_quoted(("name",))
    assert doc.marks.value(("name",)).shifted(1).col == 7


@pytest.mark.parametrize(
    ("override", "col", "needle"),
    [
        ("safety.horizon", 1, "expected KEY=VALUE"),
        ("=3", 1, "empty key"),
        ("safety..horizon=3", 8, "empty key part"),
        ("safety.barriers.5.h=1", 17, "index 5 out of range (the list has 2 items)"),
        ("safety.barriers.x=1", 17, "expected an index, got 'x'"),
        ("safety.horizon.x=1", 16, "this is an integer, not a mapping"),
        ("name=[1", 8, "expected ','"),
    ],
)
def test_malformed_overrides(base_doc: Path, override: str, col: int, needle: str) -> None:
    (problem,) = problems_of(base_doc, (override,))
    assert problem.pos == SourcePos(f"<--set {override}>", 1, col)
    assert needle in problem.message


def test_all_malformed_overrides_reported_together(base_doc: Path) -> None:
    problems = problems_of(base_doc, ("a", "safety.barriers.9=1", "b=[", "ok=1"))
    assert len(problems) == 3


def test_apply_override_directly() -> None:
    data: dict = {"a": [{"b": 1}]}
    marks = Marks()
    apply_override(data, marks, "a.0.c.d=2")
    assert data == {"a": [{"b": 1, "c": {"d": 2}}]}
    assert marks.value(("a", 0, "c", "d")) == SourcePos("<--set a.0.c.d=2>", 1, 9)
    with pytest.raises(ScenarioError):
        apply_override(data, marks, "a.0.b.x=1")


def test_marks_fall_back_to_ancestors_and_merge_keys(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        "m.yaml",
        """
        defaults: &d
          gamma: 0.5
        barrier:
          <<: *d
          h: "x + 1"
        """,
    )
    doc = load_document(path)
    assert doc.data["barrier"] == {"h": "x + 1", "gamma": 0.5}
    assert doc.marks.value(("barrier", "gamma")) == SourcePos(str(path), 2, 10)
    assert doc.marks.value(("barrier", "h")) == SourcePos(str(path), 5, 6)
    assert doc.marks.is_quoted(("barrier", "h")) and not doc.marks.is_quoted(("defaults",))
    assert doc.marks.value(("barrier", "h", "deeper", 3)) == doc.marks.value(("barrier", "h"))
    assert doc.marks.key(("barrier", "nope")) == doc.marks.value(("barrier",))
    assert Marks().value(("a",)) is None


def test_scenario_package_imports_nothing_else_from_asrl() -> None:
    folder = Path(__file__).resolve().parents[1] / "asrl_cli" / "scenario"
    for source in folder.glob("*.py"):
        for node in ast.walk(ast.parse(source.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                if name.split(".")[0] == "asrl_cli":
                    assert name.startswith("asrl_cli.scenario"), f"{source.name} imports {name}"


# --------------------------------------------------------------------------- round trip


def test_text_round_trips(tmp_path: Path, base_doc: Path) -> None:
    doc = load_document(base_doc, ["extra={when: '2020-01-01', flag: 'yes', n: null, s: ''}"])
    again = load_document(write(tmp_path, "again.yaml", doc.text))
    assert again.data == doc.data


_chars = st.characters(exclude_categories=("Cc", "Cs", "Co", "Cn"))
_scalars = st.none() | st.booleans() | st.integers() | st.text(_chars, max_size=8)
_scalars = _scalars | st.floats(allow_nan=False, allow_infinity=False)
_keys = st.text(_chars, min_size=1, max_size=6).filter(lambda k: k not in ("extends", "<<"))
_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_keys, inner, max_size=3),
    max_leaves=8,
)
_quick = settings(
    max_examples=60,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


@_quick
@given(st.dictionaries(_keys, _values, min_size=1, max_size=4))
def test_text_round_trips_property(tmp_path: Path, data: dict) -> None:
    source = tmp_path / "gen.yaml"
    source.write_text(json.dumps(data, ensure_ascii=False))  # JSON is YAML 1.2
    doc = load_document(source)
    assert doc.data == data
    again = tmp_path / "again.yaml"
    again.write_text(doc.text)
    assert load_document(again).data == data


_yaml_bits = st.sampled_from(
    ["a", "b", ": ", "- ", "[", "]", "{", "}", ", ", "&x ", "*x", "<<: ", "\n", "\n  ", "\t"]
    + ["'q'", '"q', "1.5", "!!str ", "!!set ", "!t ", "? ", "|\n z", "extends: ", "a.yaml", "~"]
    + ["\x00", "\ufeff", "#c", "---\n", "%YAML 1.1\n", "2020-13-45", "0x", "=", "."]
)
_yaml_text = st.lists(_yaml_bits, max_size=20).map("".join)


@_quick
@given(_yaml_text, st.lists(_yaml_text, max_size=2))
def test_bad_input_only_ever_raises_scenario_error(
    tmp_path: Path, text: str, overrides: list[str]
) -> None:
    path = tmp_path / "a.yaml"
    path.write_text(text)
    try:
        doc = load_document(path, ["a.b=1", *overrides])
    except ScenarioError as exc:
        assert type(exc) is ScenarioError and exc.problems
        assert all(str(p) for p in exc.problems)
    else:
        assert load_document(write(tmp_path, "again.yaml", doc.text)).data == doc.data


def test_a_reward_or_agents_block_of_another_world_is_reported_where_it_is_written(
    tmp_path: Path,
) -> None:
    from asrl_cli.scenario.registry import load_scenario

    shipped = Path(__file__).resolve().parents[1] / "scenarios"
    reward = write(
        tmp_path,
        "reward.yaml",
        f"asrl: 1\nextends: {shipped / 'racing_2opp.yaml'}\nname: r\nreward:\n  kind: progress\n",
    )
    with pytest.raises(ScenarioError) as info:
        load_scenario(reward)
    (problem,) = info.value.problems
    assert at(problem) == (5, 3)
    assert "racing world" in problem.message and "relative_progress" in problem.message

    # The racing scenario, whole, with navigation's agents (and their dynamics) in its place.
    racing = load_document(shipped / "racing_2opp.yaml").data
    navigation = load_document(shipped / "navigation.yaml").data
    mixed = {**racing, "agents": navigation["agents"]}
    mixed["dynamics"] = {**racing["dynamics"], **navigation["dynamics"]}
    text = yaml.safe_dump(mixed, sort_keys=False)
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, "agents.yaml", text))
    (problem,) = info.value.problems
    assert at(problem)[0] == text.splitlines().index("agents:") + 2
    assert "a racing world has agents: ego and opponents" in problem.message
