"""Finding scenarios and tracks: a path, or the name of one shipped with asrl."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from asrl_cli.scenario.errors import Problem, ScenarioError, SourcePos
from asrl_cli.scenario.loader import Document, Marks, dump_scenario, load_document, validate
from asrl_cli.scenario.schema import DSL_VERSION, Scenario

_PACKAGE = Path(__file__).resolve().parents[1]
FOLDER_KEY = "files_relative_to"


def record_text(data: dict) -> str:
    """The resolved text of scenario data without `files_relative_to`: where the files sit is
    not what runs, so a scenario and its standalone copy record the same text."""
    return dump_scenario({k: v for k, v in data.items() if k != FOLDER_KEY})


def shipped_dir(kind: str) -> Path:
    """`scenarios` or `tracks`: the repository's folder, or the copy inside an installed wheel."""
    repo = _PACKAGE.parent / kind
    return repo if repo.is_dir() else _PACKAGE / "_shipped" / kind


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in shipped_dir("scenarios").glob("*.yaml"))


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A path that exists, else a shipped scenario by file name or stem."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    folder = shipped_dir("scenarios")
    for candidate in (folder / path.name, folder / f"{path.name}.yaml"):
        if candidate.is_file():
            return candidate
    if path.exists():  # a directory, a device, a FIFO: said as such, not "no scenario"
        kind = "a directory" if path.is_dir() else "not a regular file (a device, FIFO or socket)"
        message = f"{kind}, not a scenario file"
        raise ScenarioError([Problem(SourcePos(str(path), 1, 1), "", message)])
    known = ", ".join(shipped_scenarios())
    raise ScenarioError(
        [
            Problem(
                None,
                "",
                f"no scenario '{name_or_path}': not a file, nor a shipped scenario "
                f"(shipped: {known})",
            )
        ]
    )


@dataclass
class LoadedScenario:
    """A validated scenario with everything needed to locate errors and to reproduce it."""

    spec: Scenario
    doc: Document
    path: Path

    @property
    def text(self) -> str:
        return self.doc.text

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.doc.text.encode()).hexdigest()

    @property
    def base_dir(self) -> Path:
        """The folder relative file paths of the scenario (tracks, model files) point from."""
        folder = self.spec.files_relative_to
        return self.path.parent if folder is None else self.path.parent / folder

    def standalone_text(self) -> str:
        """The resolved text with `files_relative_to` set to this scenario's folder, so that a
        copy anywhere else (a run's scenario.yaml) reads the same track and model files."""
        items = [(k, v) for k, v in self.doc.data.items() if k != FOLDER_KEY]
        at = next((i + 1 for i, (k, _) in enumerate(items) if k == "name"), 0)
        items.insert(at, (FOLDER_KEY, str(self.base_dir.resolve())))
        return dump_scenario(dict(items))

    @property
    def record_text(self) -> str:
        """The resolved text without `files_relative_to`: the same for a scenario and its
        standalone copy, wherever they sit (what a run records and compares on resume)."""
        return record_text(self.doc.data)

    @property
    def episode_sha256(self) -> str:
        """sha256 of what decides an episode: the validated scenario without its `training:`
        block (no training key changes an episode), in a canonical form, so comments, key
        order and spelled-out defaults do not count either. Cached results key on it."""
        data = self.spec.model_dump(mode="json", exclude={"training", FOLDER_KEY})
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _version_problems(data: dict, marks: Marks) -> list[Problem]:
    """A file written for a newer DSL is refused for that alone: its other keys may be fine
    there, and a list of 'errors' against this version would send the user the wrong way."""
    version = data.get("asrl")
    if isinstance(version, int) and not isinstance(version, bool) and version > DSL_VERSION:
        message = (
            f"version {version} is newer than this asrl supports ({DSL_VERSION}); "
            "upgrade asrl to run this scenario"
        )
        return [Problem(marks.value(("asrl",)), "asrl", message)]
    return []


def load_scenario(name_or_path: str | Path, overrides: Sequence[str] = ()) -> LoadedScenario:
    """Load, merge `extends`, apply `--set` overrides and validate; raises ScenarioError."""
    path = resolve_scenario(name_or_path)
    doc = load_document(path, overrides, first_check=_version_problems)
    spec = validate(doc, Scenario)
    return LoadedScenario(spec=spec, doc=doc, path=path)
