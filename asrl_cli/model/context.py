"""Collects compile problems with their source positions, so all of them are reported at once."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import casadi as ca
import numpy as np

from asrl_cli.scenario.errors import Problem, ScenarioError
from asrl_cli.scenario.expressions import (
    ExpressionError,
    Namespace,
    WhereError,
    build_where,
    to_casadi,
    to_casadi_condition,
)
from asrl_cli.scenario.loader import Marks, path_to_str

T = TypeVar("T")
Path = tuple[str | int, ...]


class CompileContext:
    """Turns expression errors into `file:line:col` problems and raises them together at the end."""

    def __init__(self, marks: Marks | None):
        self.marks = marks
        self.problems: list[Problem] = []

    def error(self, path: Path, message: str, offset: int | None = None) -> None:
        pos = self.marks.value(path) if self.marks is not None else None
        if pos is not None and offset is not None:
            pos = pos.shifted(offset + (1 if self.marks.is_quoted(path) else 0))
        self.problems.append(Problem(pos, path_to_str(path), message))

    def expr(
        self,
        path: Path,
        text: str | float | int,
        ns: Namespace,
        condition: bool = False,
        allow_infinite: bool = False,
    ) -> ca.SX | None:
        """Compile one expression; on error record it and return None.

        A `condition` (like active_if: 'D_s > 0') may be a comparison at the top level. A value
        that is a non-finite constant (`.inf`, `inf`) is refused unless `allow_infinite` (a
        bound: no limit)."""
        try:
            value = to_casadi_condition(text, ns) if condition else to_casadi(text, ns)
        except ExpressionError as exc:
            self.error(path, exc.message, exc.offset)
            return None
        if not allow_infinite and value.is_constant():
            if not np.all(np.isfinite(ca.DM(value).full())):
                self.error(path, f"must be a finite number, got {text}")
                return None
        return value

    def where(self, path: Path, where: dict, ns: Namespace) -> Namespace | None:
        try:
            return build_where(where, ns)
        except WhereError as exc:  # its message already names the entry ("in where.dp: ...")
            self.error((*path, exc.name), exc.message.split(": ", 1)[-1], exc.offset)
            return None
        except ExpressionError as exc:
            self.error(path, exc.message, exc.offset)
            return None

    def guard(self, path: Path, fn: Callable[[], T]) -> T | None:
        """Run a compile step whose ValueError is a user error at `path`."""
        try:
            return fn()
        except ValueError as exc:
            self.error(path, str(exc))
            return None

    def raise_if_any(self) -> None:
        if self.problems:
            raise ScenarioError(self.problems)
