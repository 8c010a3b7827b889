"""Reading YAML from anyone: bounded file reads and a composer that refuses alias bombs.

ruamel.yaml builds a document in two passes: it composes a node graph (aliases point at the
node their anchor names, so ten levels of ten aliases are a few hundred nodes) and then
constructs Python objects from it; whoever walks the result afterwards (our converter, the
validator, a dump) expands every alias again. So the bounds are enforced while composing:
every value and, for an alias, every value it stands for is counted, and nesting is limited,
before anything else has seen the document. Errors are ruamel's own MarkedYAMLError, so the
callers' position handling applies unchanged.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from ruamel.yaml import YAML
from ruamel.yaml.composer import Composer, ComposerError
from ruamel.yaml.events import AliasEvent

from .limits import MAX_YAML_DEPTH, MAX_YAML_VALUES


class ReadRefused(Exception):
    """A file that is not read: not a regular file, or larger than its limit."""


class TooLarge(ReadRefused):
    """A file longer than the bytes it was allowed."""


def read_limited(path: Path, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; devices and FIFOs (which could
    block or never end, like /dev/zero) are refused before they are opened."""
    mode = os.stat(path).st_mode  # FileNotFoundError / PermissionError go to the caller
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(str(path))
    if not stat.S_ISREG(mode):
        raise ReadRefused(f"not a regular file (a device, FIFO or socket): {path}")
    with open(path, "rb") as f:
        raw = f.read(max_bytes + 1)
    if len(raw) > max_bytes:
        raise TooLarge(f"{path} has more than {max_bytes} bytes")
    return raw


class BoundedComposer(Composer):
    """ruamel's composer with a budget of values (an alias counts what it expands to) and a
    maximum nesting depth; either is refused at the value that exceeds it.

    ``budget`` is what this document may still use (several files of one scenario share
    one), ``limit`` the bound it comes from, for the message; ``used`` is read afterwards."""

    budget = MAX_YAML_VALUES
    limit = MAX_YAML_VALUES
    max_depth = MAX_YAML_DEPTH

    def __init__(self, loader: Any = None) -> None:
        super().__init__(loader)
        self.used = 0  # values of the document so far, aliases expanded
        self._expanded: dict[int, int] = {}  # id(anchored node) -> values it stands for
        self._nesting = 0

    def _count(self, n: int, event: Any) -> None:
        self.used += n
        if self.used > self.budget:
            if isinstance(event, AliasEvent):
                message = f"this alias expands the document to more than {self.limit:,} values"
                message += " (an alias bomb?)"
            else:
                message = f"the document has more than {self.limit:,} values"
            raise ComposerError(None, None, message, event.start_mark)

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.parser.peek_event()
        if isinstance(event, AliasEvent):
            node = super().compose_node(parent, index)
            # an alias of a node still being composed (a recursive alias) counts once; the
            # converter refuses the cycle with its position
            self._count(self._expanded.get(id(node), 1), event)
            return node
        if self._nesting >= self.max_depth:
            raise ComposerError(
                None,
                None,
                f"nested more than {self.max_depth} levels deep (scenarios nest about 6)",
                event.start_mark,
            )
        before = self.used
        self._count(1, event)
        self._nesting += 1
        try:
            node = super().compose_node(parent, index)
        finally:
            self._nesting -= 1
        if event.anchor is not None:
            self._expanded[id(node)] = self.used - before
        return node


def bounded_yaml(budget: int = MAX_YAML_VALUES, limit: int | None = None) -> YAML:
    """A round-trip YAML loader (it keeps line/column marks) with the composer above;
    after a load, ``yaml.composer.used`` says how many values the document had."""
    yaml = YAML(typ="rt")
    yaml.Composer = BoundedComposer
    yaml.composer.budget = budget
    yaml.composer.limit = budget if limit is None else limit
    return yaml
