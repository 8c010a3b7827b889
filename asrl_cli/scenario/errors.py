"""User-facing scenario problems: every mistake is reported as ``file:line:col: path: message``.

This module sits at the bottom of the pipeline and imports nothing from ``asrl_cli``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class SourcePos:
    """A place in a scenario file (or in a ``--set`` override), 1-based like editors show it."""

    file: str
    line: int
    col: int

    def shifted(self, chars: int) -> SourcePos:
        """Point ``chars`` columns further on the same line, e.g. inside an expression string."""
        return SourcePos(self.file, self.line, self.col + chars)

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.col}"


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a scenario, located precisely enough to jump to it."""

    pos: SourcePos | None
    path: str
    message: str

    def __str__(self) -> str:
        parts = [str(self.pos)] if self.pos is not None else []
        if self.path:
            parts.append(self.path)
        parts.append(self.message)
        return ": ".join(parts)


def _sort_key(problem: Problem) -> tuple[str, int, int]:
    """Problems without a position (e.g. a missing top-level file) come first."""
    if problem.pos is None:
        return ("", 0, 0)
    return (problem.pos.file, problem.pos.line, problem.pos.col)


class ScenarioError(Exception):
    """One or more problems in a scenario.

    str() gives one line per problem, sorted by file/line/col, so all mistakes show at once.
    """

    def __init__(self, problems: Iterable[Problem]):
        unique = list(dict.fromkeys(problems))
        self.problems: list[Problem] = sorted(unique, key=_sort_key)
        super().__init__("\n".join(str(p) for p in self.problems))

    def __str__(self) -> str:
        return "\n".join(str(p) for p in self.problems)


def raise_problems(problems: Iterable[Problem]) -> None:
    """Raise once for everything collected, so users see all their mistakes in one run."""
    problems = list(problems)
    if problems:
        raise ScenarioError(problems)
