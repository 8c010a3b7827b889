"""Load scenario YAML into plain Python while remembering where every value came from.

Users only ever see ``file:line:col: path: message`` lines (all of them at once), never a
traceback, so every step here collects :class:`Problem` objects and raises one
:class:`ScenarioError` at the end. Input is bounded (``limits``): file sizes, the files of an
``extends`` chain, YAML values and depth. This module imports nothing from ``asrl_cli`` outside
``asrl_cli.scenario``.
"""

from __future__ import annotations

import collections.abc as cabc
import datetime
import difflib
import io
import os
import re
import types
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError
from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq, TaggedScalar
from ruamel.yaml.constructor import DuplicateKeyError
from ruamel.yaml.error import MarkedYAMLError
from ruamel.yaml.reader import ReaderError
from ruamel.yaml.scalarstring import DoubleQuotedScalarString, SingleQuotedScalarString

from .errors import Problem, ScenarioError, SourcePos, raise_problems
from .limits import MAX_DOCUMENT_BYTES, MAX_DOCUMENT_FILES, MAX_YAML_VALUES
from .yaml_bounds import ReadRefused, TooLarge, bounded_yaml, read_limited

__all__ = [
    "Document",
    "Marks",
    "OptionOverride",
    "Problem",
    "ScenarioError",
    "SourcePos",
    "apply_override",
    "load_document",
    "path_to_str",
    "raise_problems",
    "validate",
]

DocPath = tuple[str | int, ...]
PosFn = Callable[[int, int], SourcePos]  # ruamel's 0-based (line, col) -> SourcePos

_CORE_TAG = "tag:yaml.org,2002:"
_PLAIN_TAGS = {
    _CORE_TAG + kind for kind in ("map", "seq", "str", "int", "float", "bool", "null", "timestamp")
}
_PLAIN_KEY = re.compile(r"[A-Za-z0-9_\-]+")
_MISSING = object()


# --------------------------------------------------------------------------- paths and marks


def path_to_str(path: Sequence[str | int]) -> str:
    """Render a path the way users write it: ``safety.barriers[0].h``."""
    out = ""
    for part in path:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
        elif _PLAIN_KEY.fullmatch(str(part)):
            out += ("." if out else "") + str(part)
        else:
            out += f"[{str(part)!r}]"
    return out


class Marks:
    """Source positions of every mapping key, mapping value and sequence item.

    Paths are tuples like ``("safety", "barriers", 0, "h")`` into the merged document.
    """

    def __init__(self) -> None:
        self._values: dict[DocPath, SourcePos] = {}
        self._keys: dict[DocPath, SourcePos] = {}
        self._quoted: set[DocPath] = set()

    def value(self, path: Sequence[str | int]) -> SourcePos | None:
        """Where the value at ``path`` starts, else the nearest ancestor that has a position."""
        path = tuple(path)
        while path not in self._values:
            if not path:
                return None
            path = path[:-1]
        return self._values[path]

    def key(self, path: Sequence[str | int]) -> SourcePos | None:
        """Where the key of the last path element is written (unknown-key errors point there)."""
        return self._keys.get(tuple(path)) or self.value(path)

    def is_quoted(self, path: Sequence[str | int]) -> bool:
        """Whether the scalar was quoted, so callers pointing inside the string add one column."""
        return tuple(path) in self._quoted

    def record(
        self,
        path: DocPath,
        value: SourcePos | None = None,
        key: SourcePos | None = None,
        quoted: bool = False,
    ) -> None:
        """Remember positions for one path (used while converting, merging and overriding)."""
        if value is not None:
            self._values[path] = value
        if key is not None:
            self._keys[path] = key
        if quoted:
            self._quoted.add(path)

    def drop(self, prefix: DocPath) -> None:
        """Forget ``prefix`` and everything below it, because the value there was replaced."""
        n = len(prefix)
        for table in (self._values, self._keys):
            for p in [p for p in table if p[:n] == prefix]:
                del table[p]
        self._quoted = {p for p in self._quoted if p[:n] != prefix}

    def copy_entry(self, other: Marks, path: DocPath) -> None:
        """Take the positions of exactly ``path`` from ``other`` (a merged mapping's own place)."""
        self.record(path, other._values.get(path), other._keys.get(path))

    def graft(self, other: Marks, src: DocPath, dst: DocPath) -> None:
        """Replace the subtree at ``dst`` with ``other``'s positions for the subtree at ``src``."""
        self.drop(dst)
        n = len(src)
        for p, pos in other._values.items():
            if p[:n] == src:
                self._values[dst + p[n:]] = pos
        for p, pos in other._keys.items():
            if p[:n] == src:
                self._keys[dst + p[n:]] = pos
        self._quoted |= {dst + p[n:] for p in other._quoted if p[:n] == src}


@dataclass
class Document:
    """A resolved scenario: plain data plus where each piece of it was written."""

    data: dict
    marks: Marks
    files: list[Path]
    text: str


# --------------------------------------------------------------------------- YAML -> plain


def _file_pos(file: str) -> PosFn:
    return lambda line, col: SourcePos(file, line + 1, col + 1)


def _yaml_problem(exc: Exception, text: str, pos_fn: PosFn) -> Problem:
    """Turn any ruamel failure into a positioned problem."""
    if isinstance(exc, MarkedYAMLError) and exc.problem_mark is not None:
        mark = exc.problem_mark
        message = exc.problem or exc.context or "invalid YAML"
        if "'\\t'" in message:
            message += " (use spaces, not tabs, for indentation)"
        duplicate = isinstance(exc, DuplicateKeyError)
        if exc.context and exc.context_mark is not None and exc.problem and not duplicate:
            message += f" ({exc.context} at line {exc.context_mark.line + 1})"
        return Problem(pos_fn(mark.line, mark.column), "", message)
    if isinstance(exc, ReaderError):
        before = text[: exc.position]
        line, col = before.count("\n"), exc.position - (before.rfind("\n") + 1)
        return Problem(pos_fn(line, col), "", f"unacceptable character {exc.character!r}")
    return Problem(pos_fn(0, 0), "", f"invalid YAML: {exc}")


def _parse_yaml(text: str, pos_fn: PosFn, budget: int = MAX_YAML_VALUES) -> tuple[Any, int]:
    """Parse one YAML document with ruamel's round-trip loader (it keeps line/col info),
    bounded in values (aliases expanded) and depth while it is composed (yaml_bounds).
    Returns the document and the number of values it used of ``budget``."""
    yaml = bounded_yaml(budget, MAX_YAML_VALUES)
    yaml.preserve_quotes = True
    try:
        with warnings.catch_warnings():  # e.g. reused anchors: legal YAML, noise on stderr
            warnings.simplefilter("ignore")
            return yaml.load(text), yaml.composer.used
    except RecursionError:  # nesting is bounded in the composer; this is a last resort
        message = "too deeply nested to read"
        raise ScenarioError([Problem(pos_fn(0, 0), "", message)]) from None
    except Exception as exc:  # ruamel trips over some odd input; it is still the user's input
        raise ScenarioError([_yaml_problem(exc, text, pos_fn)]) from None


def _tag_of(node: Any) -> str | None:
    tag = getattr(getattr(node, "tag", None), "value", None)
    return tag if isinstance(tag, str) else None


def _plain_key(key: Any) -> str | None:
    """Scenario keys are names; YAML ``1:`` or ``true:`` keys become the strings a user typed."""
    if isinstance(key, bool):
        return "true" if key else "false"
    if key is None:
        return "null"
    if isinstance(key, str | int | float):
        return str(key)
    return None


def _lc_entry(node: Any, key: Any) -> list[int] | None:
    """ruamel's recorded [line, col, ...] for a key or index; odd documents may lack it."""
    table = getattr(getattr(node, "lc", None), "data", None)
    entry = table.get(key) if isinstance(table, dict) else None
    if isinstance(entry, list | tuple) and len(entry) >= 2:
        if all(isinstance(v, int) for v in entry):
            return list(entry)
    return None


def _merge_sources(node: CommentedMap) -> list[CommentedMap]:
    """The mappings a ``<<:`` merge key pulled in (ruamel 0.18 stores (index, map) pairs)."""
    sources = []
    for item in getattr(node, "merge", None) or []:
        source = item[1] if isinstance(item, tuple) and len(item) == 2 else item
        if isinstance(source, CommentedMap):
            sources.append(source)
    return sources


class _Converter:
    """Convert ruamel's round-trip nodes to plain Python, recording positions into ``marks``."""

    def __init__(self, pos_fn: PosFn, marks: Marks) -> None:
        self.pos = pos_fn
        self.marks = marks
        self.problems: list[Problem] = []
        self._active: set[int] = set()

    def problem(self, path: DocPath, message: str) -> None:
        self.problems.append(Problem(self.marks.value(path), path_to_str(path), message))

    def convert(self, node: Any, path: DocPath) -> Any:
        tag = _tag_of(node)
        known = tag is None or tag in _PLAIN_TAGS or isinstance(node, TaggedScalar)
        if not known:  # !!python/object:..., !foo, !!set: never constructed, said as such
            written = "!!" + tag.removeprefix(_CORE_TAG) if tag.startswith(_CORE_TAG) else tag
            self.problem(path, f"unsupported YAML tag {written!r}")
            return None
        if isinstance(node, CommentedMap | CommentedSeq):
            if id(node) in self._active:
                self.problem(path, "recursive YAML alias")
                return None
            self._active.add(id(node))
            try:
                if isinstance(node, CommentedMap):
                    return self.mapping(node, path)
                return self.sequence(node, path)
            finally:
                self._active.discard(id(node))
        return self.scalar(node, path)

    def mapping(self, node: CommentedMap, path: DocPath) -> dict:
        out: dict[str, Any] = {}
        for raw_key, raw_value in node.items():
            key = _plain_key(raw_key)
            kpos, vpos = self._entry_positions(node, raw_key, raw_value)
            if key is None:
                self.problems.append(
                    Problem(
                        kpos or self.marks.value(path),
                        path_to_str(path),
                        "mapping keys must be plain names, not lists or mappings",
                    )
                )
                continue
            child = path + (key,)
            if key in out:
                self.problems.append(Problem(kpos, path_to_str(child), f"duplicate key {key!r}"))
                continue
            self.marks.record(child, value=vpos, key=kpos)
            out[key] = self.convert(raw_value, child)
        return out

    def _entry_positions(
        self, node: CommentedMap, key: Any, value: Any
    ) -> tuple[SourcePos | None, SourcePos | None]:
        """Key and value positions, looking into ``<<:`` merge sources for inherited keys."""
        for source in [node, *_merge_sources(node)]:
            entry = _lc_entry(source, key)
            if entry and len(entry) >= 4:
                kpos, vpos = self.pos(entry[0], entry[1]), self.pos(entry[2], entry[3])
                if value is None and vpos.line != kpos.line:
                    vpos = kpos  # an empty value: ruamel points at the next token
                return kpos, vpos
        return None, None

    def sequence(self, node: CommentedSeq, path: DocPath) -> list:
        out = []
        for index, item in enumerate(node):
            child = path + (index,)
            entry = _lc_entry(node, index)
            if entry:
                self.marks.record(child, value=self.pos(entry[0], entry[1]))
            out.append(self.convert(item, child))
        return out

    def scalar(self, node: Any, path: DocPath) -> Any:
        if isinstance(node, TaggedScalar):
            if _tag_of(node) == _CORE_TAG + "str":
                return str(node.value)
            self.problem(path, f"unsupported YAML tag {_tag_of(node)!r}")
            return None
        if node is None or isinstance(node, bool):
            return node
        if isinstance(node, int):
            return int(node)
        if isinstance(node, float):
            return float(node)
        if isinstance(node, str):
            if isinstance(node, DoubleQuotedScalarString | SingleQuotedScalarString):
                self.marks.record(path, quoted=True)
            return str(node)
        if isinstance(node, datetime.date):
            return node.isoformat()
        self.problem(path, f"unsupported YAML value of type {type(node).__name__}")
        return None


def _convert_root(node: Any, pos_fn: PosFn, root_pos: SourcePos) -> tuple[Any, Marks]:
    marks = Marks()
    lc = getattr(node, "lc", None)
    if isinstance(getattr(lc, "line", None), int) and isinstance(getattr(lc, "col", None), int):
        root_pos = pos_fn(lc.line, lc.col)
    marks.record((), value=root_pos)
    converter = _Converter(pos_fn, marks)
    data = converter.convert(node, ())
    raise_problems(converter.problems)
    return data, marks


# --------------------------------------------------------------------------- files and extends


def _read_text(
    path: Path, display: str, origin: SourcePos | None, origin_path: str, max_bytes: int
) -> str:
    """Read a scenario file; a bad path is reported where it was named (the ``extends`` entry)."""
    try:
        raw = read_limited(path, max_bytes)
    except TooLarge:
        message = (
            f"a scenario and the files it extends may have {MAX_DOCUMENT_BYTES // 1024} KiB of "
            "text in all; " + (f"with {display} this one has more" if origin else "this has more")
        )
        pos = origin or SourcePos(display, 1, 1)
        raise ScenarioError([Problem(pos, origin_path, message)]) from None
    except ReadRefused as exc:
        pos = origin or SourcePos(display, 1, 1)
        raise ScenarioError([Problem(pos, origin_path, str(exc))]) from None
    except FileNotFoundError:
        raise ScenarioError([Problem(origin, origin_path, f"file not found: {display}")]) from None
    except IsADirectoryError:
        message = f"is a directory, not a scenario file: {display}"
        raise ScenarioError([Problem(origin, origin_path, message)]) from None
    except OSError as exc:
        message = f"cannot read {display}: {exc.strerror or exc}"
        raise ScenarioError([Problem(origin, origin_path, message)]) from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        before = raw[: exc.start]
        line, col = before.count(b"\n") + 1, exc.start - before.rfind(b"\n")
        pos = SourcePos(display, line, col)
        raise ScenarioError([Problem(pos, "", "not valid UTF-8 text")]) from None


def _merge(base: dict, base_marks: Marks, over: dict, over_marks: Marks, path: DocPath) -> None:
    """Deep-merge ``over`` into ``base``: mappings key by key, anything else replaced whole."""
    base_marks.copy_entry(over_marks, path)
    for key, value in over.items():
        child = path + (key,)
        if isinstance(base.get(key), dict) and isinstance(value, dict):
            _merge(base[key], base_marks, value, over_marks, child)
        else:
            base[key] = value
            base_marks.graft(over_marks, child, child)


def _extends_entries(data: dict, marks: Marks) -> tuple[list[tuple[DocPath, str]], list[Problem]]:
    """The files named by ``extends`` (a path or a list of paths), with where each was written."""
    raw = data.pop("extends")
    items: list[tuple[DocPath, Any]]
    if isinstance(raw, list):
        items = [(("extends", i), entry) for i, entry in enumerate(raw)]
    else:
        items = [(("extends",), raw)]
    entries, problems = [], []
    for path, entry in items:
        if isinstance(entry, str) and entry.strip():
            entries.append((path, entry))
        else:
            message = "extends must be a file path or a list of file paths"
            problems.append(Problem(marks.value(path), path_to_str(path), message))
    return entries, problems


@dataclass
class _Loader:
    """Loads a file and everything it extends, collecting problems from all of them."""

    problems: list[Problem] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    # budgets shared by the file and all its bases
    bytes_left: int = MAX_DOCUMENT_BYTES
    values_left: int = MAX_YAML_VALUES
    loads_left: int = MAX_DOCUMENT_FILES

    def load(
        self,
        path: Path,
        display: str,
        chain: tuple[tuple[Path, str], ...] = (),
        origin: SourcePos | None = None,
        origin_path: str = "",
    ) -> tuple[dict, Marks]:
        resolved = path.resolve()
        seen = [p for p, _ in chain]
        if resolved in seen:
            names = [name for _, name in chain[seen.index(resolved) :]] + [display]
            message = "cyclic extends: " + " -> ".join(names)
            raise ScenarioError([Problem(origin, origin_path, message)])
        if self.loads_left <= 0:
            message = f"more than {MAX_DOCUMENT_FILES} files through extends: {display}"
            raise ScenarioError([Problem(origin, origin_path, message)])
        self.loads_left -= 1
        text = _read_text(path, display, origin, origin_path, self.bytes_left)
        self.bytes_left -= len(text.encode())
        if Path(display) not in self.files:
            self.files.append(Path(display))
        data, marks = self._parse_file(text, display)
        if "extends" not in data:
            return data, marks
        entries, problems = _extends_entries(data, marks)
        self.problems.extend(problems)
        merged, merged_marks = {}, Marks()
        chain = (*chain, (resolved, display))
        for base, base_marks in self._bases(entries, marks, path, display, chain):
            _merge(merged, merged_marks, base, base_marks, ())
        marks.drop(("extends",))
        _merge(merged, merged_marks, data, marks, ())
        return merged, merged_marks

    def _bases(
        self,
        entries: list[tuple[DocPath, str]],
        marks: Marks,
        path: Path,
        display: str,
        chain: tuple[tuple[Path, str], ...],
    ) -> Iterator[tuple[dict, Marks]]:
        """Load each base in order; a broken base is reported and skipped, the rest still load."""
        for entry_path, entry in entries:
            child = path.parent / entry
            child_display = os.path.normpath(os.path.join(os.path.dirname(display), entry))
            try:
                yield self.load(
                    child, child_display, chain, marks.value(entry_path), path_to_str(entry_path)
                )
            except ScenarioError as exc:
                self.problems.extend(exc.problems)

    def _parse_file(self, text: str, display: str) -> tuple[dict, Marks]:
        pos_fn = _file_pos(display)
        node, used = _parse_yaml(text, pos_fn, self.values_left)
        self.values_left -= used
        start = SourcePos(display, 1, 1)
        if node is None:
            raise ScenarioError([Problem(start, "", "empty scenario")])
        if not isinstance(node, CommentedMap):
            kind = "a list" if isinstance(node, CommentedSeq) else f"the value {str(node)!r}"
            message = f"a scenario must be a mapping of keys to values, got {kind}"
            raise ScenarioError([Problem(start, "", message)])
        return _convert_root(node, pos_fn, start)


# --------------------------------------------------------------------------- overrides


class OptionOverride(str):
    """An override that a command-line option stands for (``--gamma 0.5`` is
    ``safety.class_k.value=0.5``), usable wherever an override string is: its problems are
    reported against the option as the user typed it, not against a ``--set`` never given."""

    option: str
    value_col: int | None  # 1-based column of the value in `option`; None: where it shows

    def __new__(cls, override: str, option: str, value_col: int | None = None) -> OptionOverride:
        self = super().__new__(cls, override)
        self.option, self.value_col = option, value_col
        return self

    def __reduce__(self):  # worker processes get it pickled
        return (OptionOverride, (str(self), self.option, self.value_col))


@dataclass
class _Override:
    """A parsed ``--set KEY=VALUE``: key parts with their columns, and the YAML-typed value."""

    file: str
    parts: list[tuple[str, int]]
    value: Any
    marks: Marks

    def pos(self, col: int) -> SourcePos:
        return SourcePos(self.file, 1, col)

    def fail(self, col: int, path: DocPath, message: str) -> ScenarioError:
        return ScenarioError([Problem(self.pos(col), path_to_str(path), message)])


def _split_key(key: str, file: str) -> list[tuple[str, int]]:
    """Split ``a.b.0`` into parts, remembering each part's 1-based column for error messages."""
    parts, col = [], 1
    for raw in key.split("."):
        stripped = raw.strip()
        if not stripped:
            message = f"empty key part in {key!r}" if key.strip() else "empty key before '='"
            raise ScenarioError([Problem(SourcePos(file, 1, col), "", message)])
        parts.append((stripped, col + len(raw) - len(raw.lstrip())))
        col += len(raw) + 1
    return parts


def _parse_override(override: str) -> _Override:
    lowered = override if isinstance(override, OptionOverride) else None
    option = lowered.option if lowered else None
    file = f"<{option}>" if option else f"<--set {override}>"
    if "=" not in override:
        message = f"expected KEY=VALUE (e.g. safety.gamma=0.5), got {override!r}"
        raise ScenarioError([Problem(SourcePos(file, 1, 1), "", message)])
    key, raw_value = override.split("=", 1)
    parts = _split_key(key, file)
    if parts[0][0] == "extends":
        message = "extends cannot be set from the command line"
        raise ScenarioError([Problem(SourcePos(file, 1, 1), "extends", message)])
    offset = len(key) + 1
    if lowered:  # columns count in what the user typed: the option, its value where it shows
        parts = [(part, 1) for part, _ in parts]
        at = option.rfind(raw_value) if raw_value else -1
        offset = lowered.value_col - 1 if lowered.value_col else max(at, 0)

    def pos_fn(line: int, col: int) -> SourcePos:
        return SourcePos(file, line + 1, col + 1 + (offset if line == 0 else 0))

    node, _ = _parse_yaml(raw_value, pos_fn)
    value, marks = _convert_root(node, pos_fn, SourcePos(file, 1, offset + 1))
    return _Override(file, parts, value, marks)


def _kind(value: Any) -> str:
    """A YAML-flavoured name for a value's type, for messages."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    return "null" if value is None else type(value).__name__


def _child_key(container: Any, part: str, col: int, ov: _Override, path: DocPath) -> str | int:
    """The dict key or list index ``part`` denotes inside ``container``."""
    if isinstance(container, dict):
        return part
    if not isinstance(container, list):
        message = f"cannot set {part!r} here: this is {_kind(container)}, not a mapping"
        raise ov.fail(col, path, message)
    if not re.fullmatch(r"-?\d+", part):
        message = f"this is a list; expected an index, got {part!r}"
        raise ov.fail(col, path, message)
    index = int(part)
    if not 0 <= index < len(container):
        message = f"index {index} out of range (the list has {len(container)} items)"
        raise ov.fail(col, path, message)
    return index


def _apply(data: dict, marks: Marks, ov: _Override) -> None:
    """Walk to the target, creating missing mappings, and put the value (and its marks) there."""
    container: Any = data
    path: DocPath = ()
    for i, (part, col) in enumerate(ov.parts):
        key = _child_key(container, part, col, ov, path)
        path = path + (key,)
        if i == len(ov.parts) - 1:
            container[key] = ov.value
            marks.graft(ov.marks, (), path)
            marks.record(path, key=ov.pos(col))
            return
        nxt = container.get(key) if isinstance(container, dict) else container[key]
        if nxt is None:
            # A mapping the override had to create: what it lacks is the file's (or the
            # earlier overrides') to give, so only its key is placed on this override.
            nxt = container[key] = {}
            marks.drop(path)
            marks.record(path, key=ov.pos(col))
        container = nxt


def apply_override(data: dict, marks: Marks, override: str) -> None:
    """Apply one ``a.b.c=value`` override in place; raises ScenarioError if it is malformed."""
    _apply(data, marks, _parse_override(override))


def dump_scenario(data: Any) -> str:
    """A canonical YAML rendering of the resolved scenario (what actually ran)."""
    yaml = YAML(typ="rt")
    yaml.default_flow_style = False
    yaml.width = 4096
    yaml.representer.ignore_aliases = lambda *_: True
    yaml.representer.add_representer(
        type(None), lambda rep, _: rep.represent_scalar(_CORE_TAG + "null", "null")
    )
    buf = io.StringIO()
    yaml.dump(data, buf)
    return buf.getvalue()


def load_document(
    path: str | Path,
    overrides: Sequence[str] = (),
    first_check: Callable[[dict, Marks], list[Problem]] | None = None,
) -> Document:
    """Load a scenario file, resolve ``extends`` and apply overrides; raises ScenarioError.

    ``first_check`` sees the file's data before anything else is judged: its problems (e.g. a
    DSL version this code cannot read) are reported alone, since nothing else is meaningful."""
    loader = _Loader()
    data: dict | None = None
    marks = Marks()
    try:
        data, marks = loader.load(Path(path), str(path))
    except ScenarioError as exc:
        loader.problems.extend(exc.problems)
    if data is not None and first_check is not None:
        raise_problems(first_check(data, marks))
    loaded = data is not None and not loader.problems
    parsed = []
    for override in overrides:
        try:
            parsed.append(_parse_override(override))
        except ScenarioError as exc:
            loader.problems.extend(exc.problems)
    if loaded:  # on a broken base, index errors in overrides would only be noise
        for ov in parsed:
            try:
                _apply(data, marks, ov)
            except ScenarioError as exc:
                loader.problems.extend(exc.problems)
    raise_problems(loader.problems)
    assert data is not None
    return Document(data=data, marks=marks, files=loader.files, text=dump_scenario(data))


# --------------------------------------------------------------------------- validation


def _is_union(tp: Any) -> bool:
    return get_origin(tp) in (Union, types.UnionType)


def _unwrap(tp: Any) -> Any:
    """Strip Annotated, type aliases and Optional, which do not show up in pydantic's loc."""
    while True:
        if type(tp).__name__ == "TypeAliasType":
            tp = tp.__value__
        elif get_origin(tp) is Annotated:
            tp = get_args(tp)[0]
        elif _is_union(tp) and len(_union_members(tp)) == 1:
            tp = _union_members(tp)[0]
        else:
            return tp


def _union_members(tp: Any) -> list[Any]:
    return [m for m in get_args(tp) if m is not type(None)]


def _fields(tp: Any) -> dict[str, Any] | None:
    """Input key -> FieldInfo for pydantic models and dataclasses, None for other types."""
    fields = getattr(tp, "__pydantic_fields__", None) if isinstance(tp, type) else None
    if not isinstance(fields, dict):
        return None
    out = {}
    for name, info in fields.items():
        alias = info.validation_alias if isinstance(info.validation_alias, str) else info.alias
        out[alias or name] = info
    return out


_VALIDATOR_LABEL = re.compile(r"function-[a-z]+\[.*, (?P<inner>.+)\]")


def _label_name(tag: Any) -> Any:
    """``function-after[check(), Uniform]`` -> ``Uniform``: pydantic labels validated members so."""
    while isinstance(tag, str) and (match := _VALIDATOR_LABEL.fullmatch(tag)):
        tag = match["inner"]
    return tag


def _matches_tag(member: Any, tag: Any) -> bool:
    """Whether a union member is the one pydantic labelled ``tag`` in an error's loc."""
    for meta in get_args(member)[1:] if get_origin(member) is Annotated else ():
        if getattr(meta, "tag", _MISSING) == tag:
            return True
    inner = _unwrap(member)
    if getattr(inner, "__name__", None) == _label_name(tag):
        return True
    for info in (_fields(inner) or {}).values():
        annotation = _unwrap(info.annotation)
        if get_origin(annotation) is Literal and tag in get_args(annotation):
            return True
    return False


def _pick_member(union: Any, tag: Any) -> Any:
    """The union member an error is about; None (unknown) when the label is not recognisable."""
    return next((m for m in _union_members(union) if _matches_tag(m, tag)), None)


def _child_type(tp: Any, elem: Any) -> Any:
    """The annotation one loc step below ``tp``; None when we cannot tell."""
    fields = _fields(tp)
    if fields is not None:
        info = fields.get(elem)
        return info.annotation if info is not None else None
    origin, args = get_origin(tp), get_args(tp)
    if origin in (dict, cabc.Mapping, cabc.MutableMapping) and len(args) == 2:
        return args[1]
    if origin is tuple and args:
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
        return args[elem] if isinstance(elem, int) and 0 <= elem < len(args) else None
    if origin in (list, set, frozenset, cabc.Sequence, cabc.MutableSequence, cabc.Set) and args:
        return args[0]
    return None


def _member_score(member: Any, node: Any) -> int:
    """How many keys of a mapping a union member knows: the user probably meant the best one."""
    fields = _fields(_unwrap(member)) if member is not None else None
    if not fields or not isinstance(node, dict):
        return 0
    return len(set(fields) & set(node))


def _relevant(located: list[_Located]) -> list[bool]:
    """Drop errors about union members the user clearly did not mean, to cut the noise."""
    best: dict[tuple, int] = {}
    for found in located:
        for site, _, score in found.choices:
            best[site] = max(best.get(site, 0), score)
    return [
        all(score == best[site] or best[site] == 0 for site, _, score in found.choices)
        for found in located
    ]


def _data_child(node: Any, elem: Any) -> Any:
    if isinstance(node, dict) and elem in node:
        return node[elem]
    if isinstance(node, list) and isinstance(elem, int) and 0 <= elem < len(node):
        return node[elem]
    return _MISSING


@dataclass
class _Located:
    """Where a pydantic error lives in the document, and which keys are allowed there."""

    path: DocPath = ()
    allowed: list[str] | None = None
    at_key: bool = False
    # (loc up to the union, member label, how many of the data's keys that member knows)
    choices: list[tuple[tuple, Any, int]] = field(default_factory=list)


def _is_structural(tp: Any, elem: Any, node: Any) -> bool:
    """Whether a loc element is a real document step (not a union label) at this type."""
    if tp is None:
        return True
    fields = _fields(tp)
    if fields is not None:
        return elem in fields or _data_child(node, elem) is not _MISSING
    return _child_type(tp, elem) is not None or _data_child(node, elem) is not _MISSING


def _locate(model: type[BaseModel], data: Any, loc: Sequence[Any]) -> _Located:
    """Map pydantic's loc to a document path, dropping union labels and ``[key]`` markers."""
    found = _Located()
    tp: Any = model
    node: Any = data
    for i, elem in enumerate(loc):
        if elem == "[key]":
            found.at_key = True
            continue
        tp = _unwrap(tp) if tp is not None else None
        if tp is not None and _is_union(tp):
            tp = _pick_member(tp, elem)
            found.choices.append((tuple(loc[:i]), elem, _member_score(tp, node)))
            continue
        last = i == len(loc) - 1
        if tp is None and _data_child(node, elem) is _MISSING and not last:
            continue  # unknown type: probably a union label we could not interpret
        if tp is not None and not _is_structural(tp, elem, node) and not last:
            if not _matches_tag(tp, elem):  # a one-member discriminated union keeps its tag
                tp = None
            continue
        fields = _fields(tp) if tp is not None else None
        found.allowed = list(fields) if fields is not None else None
        found.path = found.path + (elem,)
        tp = _child_type(tp, elem) if tp is not None else None
        node = _data_child(node, elem)
    return found


def _describe(value: Any) -> str:
    """A value as the user wrote it in YAML."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list | tuple):
        return "a list"
    if isinstance(value, str):
        return repr(value)
    return str(value)


_EXPECTED = {
    "float_type": "a number",
    "float_parsing": "a number",
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "bool_type": "true or false",
    "bool_parsing": "true or false",
    "string_type": "a string",
    "list_type": "a list",
    "tuple_type": "a list",
    "set_type": "a list",
    "dict_type": "a mapping",
    "model_type": "a mapping",
    "model_attributes_type": "a mapping",
    "dataclass_type": "a mapping",
    "none_required": "null",
}


def _readable(err: dict[str, Any]) -> str:
    """Pydantic's message reworded for scenario authors."""
    kind, ctx, got = err["type"], err.get("ctx") or {}, _describe(err.get("input"))
    if kind in _EXPECTED:
        return f"expected {_EXPECTED[kind]}, got {got}"
    if kind in ("literal_error", "enum") and "expected" in ctx:
        return f"expected {ctx['expected']}, got {got}"
    if kind in ("value_error", "assertion_error") and "error" in ctx:
        return str(ctx["error"])
    message = err["msg"]
    for prefix in ("Value error, ", "Assertion failed, "):
        message = message.removeprefix(prefix)
    if message.startswith("Input should be "):
        message = "must be " + message.removeprefix("Input should be ")
        if not isinstance(err.get("input"), dict | list):
            message += f", got {got}"
    return message


def _suggest(word: str, choices: Sequence[str]) -> str:
    match = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean {match[0]!r}?)" if match else ""


def _unknown_key(name: str, allowed: list[str] | None) -> str:
    message = f"unknown key {name!r}"
    if allowed:
        message += _suggest(name, allowed)
        if len(allowed) <= 8:
            message += "; allowed keys: " + ", ".join(allowed)
    return message


def _union_tag_problem(err: dict[str, Any], path: DocPath, marks: Marks) -> Problem:
    ctx = err.get("ctx") or {}
    disc = str(ctx.get("discriminator", "")).strip("'")
    if err["type"] == "union_tag_not_found":
        message = f"missing required key {disc!r}"
        return Problem(marks.value(path), path_to_str(path), message)
    tags = [t.strip().strip("'") for t in str(ctx.get("expected_tags", "")).split(",")]
    tag = str(ctx.get("tag", ""))
    message = f"unknown {disc} {tag!r}{_suggest(tag, tags)}; expected one of: {', '.join(tags)}"
    where = path + (disc,)
    return Problem(marks.value(where), path_to_str(where), message)


def _problem(err: dict[str, Any], found: _Located, doc: Document) -> Problem:
    """One pydantic error as a positioned, readable problem."""
    path, kind = found.path, err["type"]
    if kind == "missing" and path:
        message = f"missing required key {str(path[-1])!r}"
        return Problem(doc.marks.value(path[:-1]), path_to_str(path[:-1]), message)
    if kind == "extra_forbidden" and path:
        message = _unknown_key(str(path[-1]), found.allowed)
        return Problem(doc.marks.key(path), path_to_str(path[:-1]), message)
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        return _union_tag_problem(err, path, doc.marks)
    pos = doc.marks.key(path) if found.at_key else doc.marks.value(path)
    return Problem(pos, path_to_str(path), _readable(err))


_EXPECTED_GOT = re.compile(r"expected (?P<want>.+), got (?P<got>.+)")


def _join_alternatives(problems: list[Problem]) -> list[Problem]:
    """Fold a union's "expected X, got V" errors at one place into "expected X or Y, got V".

    Where a union member took the value's type and only a bound failed (`n_agents: 1e9`:
    "must be <= 16"), the other members' "expected a mapping" is noise and is dropped."""
    groups: dict[tuple[SourcePos | None, str, str], list[str]] = {}
    others = []
    bounded = {(p.pos, p.path) for p in problems if not _EXPECTED_GOT.fullmatch(p.message)}
    for problem in problems:
        match = _EXPECTED_GOT.fullmatch(problem.message)
        if match is None:
            others.append(problem)
            continue
        if (problem.pos, problem.path) in bounded:
            continue
        wants = groups.setdefault((problem.pos, problem.path, match["got"]), [])
        if match["want"] not in wants:
            wants.append(match["want"])
    joined = [
        Problem(pos, path, f"expected {_or_list(wants)}, got {got}")
        for (pos, path, got), wants in groups.items()
    ]
    return joined + others


def _or_list(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " or " + items[-1]


def validate(doc: Document, model: type[BaseModel]) -> BaseModel:
    """Validate the resolved data; every pydantic error becomes a positioned Problem."""
    try:
        return model.model_validate(doc.data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        located = [_locate(model, doc.data, err["loc"]) for err in errors]
        problems = [
            _problem(err, found, doc)
            for err, found, keep in zip(errors, located, _relevant(located), strict=True)
            if keep
        ]
        raise ScenarioError(_join_alternatives(problems)) from None
