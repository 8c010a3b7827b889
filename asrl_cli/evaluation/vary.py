"""`--vary KEY=V1,V2,...` / `--vary KEY=A..B`: the scenario parameter a grid or sweep varies.

A value list is split on commas outside brackets, so a YAML list value such as `[3, 7]` stays
whole; `A..B` is the inclusive integer range and `A..B:STEP` an inclusive range with a step.
Each value becomes one `--set KEY=VALUE` override, so keys are the schema's dotted keys.
Several `--vary` options are crossed (every combination is one *setting*).
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass

from asrl_cli.scenario.loader import OptionOverride

_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*$")
MAX_VALUES = 1000


@dataclass(frozen=True)
class Vary:
    """One varied key and its values (as the text given to `--set`)."""

    key: str
    values: tuple[str, ...]


@dataclass(frozen=True)
class Setting:
    """One combination of varied values: its label and its `--set` overrides."""

    label: str
    values: tuple[tuple[str, str], ...]  # (key, value) pairs, in --vary order

    @property
    def overrides(self) -> list[str]:
        """One override per varied key; a problem in one is reported against `--vary`."""
        return [OptionOverride(f"{k}={v}", f"--vary {k}={v}") for k, v in self.values]


DEFAULT_SETTING = Setting("default", ())


def _split_top_level(text: str) -> list[str]:
    """Split on commas that are not inside [], {} or ()."""
    parts, depth, current = [], 0, []
    for ch in text:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append("".join(current))
            current = []
        else:
            current.append(ch)
    parts.append("".join(current))
    return [p.strip() for p in parts]


def _number(text: str, spec: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"--vary {spec!r}: {text!r} is not a number") from None


def _fmt_number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(round(x, 10))


def _expand_range(text: str, spec: str) -> list[str] | None:
    """The values of `A..B` or `A..B:STEP`, or None when `text` is not a range."""
    if ".." not in text:
        return None
    body, has_step, step_text = text.partition(":")
    bounds = body.split("..")
    if len(bounds) != 2 or (has_step and not step_text.strip()):
        raise ValueError(
            f"--vary {spec!r}: a range is A..B or A..B:STEP, e.g. 1..10 or 0.5..0.8:0.1"
        )
    lo, hi = (_number(b.strip(), spec) for b in bounds)
    if not has_step:
        if not (lo.is_integer() and hi.is_integer()):
            raise ValueError(
                f"--vary {spec!r}: A..B is an integer range; give a step for others (A..B:STEP)"
            )
        step = 1.0
    else:
        step = _number(step_text.strip(), spec)
        if not step > 0:
            raise ValueError(f"--vary {spec!r}: the step must be positive")
    if hi < lo:
        raise ValueError(
            f"--vary {spec!r}: the range is empty (end {_fmt_number(hi)} < start {_fmt_number(lo)})"
        )
    count = math.floor((hi - lo) / step + 1e-9) + 1
    if count > MAX_VALUES:
        raise ValueError(f"--vary {spec!r}: {count} values, more than {MAX_VALUES}")
    return [_fmt_number(lo + i * step) for i in range(count)]


def parse_vary(spec: str) -> Vary:
    """`KEY=V1,V2,...` or `KEY=A..B[:STEP]` -> Vary; raises ValueError with a clear message."""
    if "=" not in spec:
        raise ValueError(f"--vary {spec!r}: expected KEY=V1,V2,... or KEY=A..B (e.g. n_agents=3,5)")
    key, raw = (s.strip() for s in spec.split("=", 1))
    if not _KEY.match(key):
        raise ValueError(f"--vary {spec!r}: {key!r} is not a dotted scenario key (a.b.c)")
    if not raw:
        raise ValueError(f"--vary {spec!r}: no values after '='")
    values = _expand_range(raw, spec)
    if values is None:
        values = _split_top_level(raw)
        if any(v == "" for v in values):
            raise ValueError(f"--vary {spec!r}: empty value in the list")
    if len(set(values)) != len(values):
        raise ValueError(f"--vary {spec!r}: a value is listed twice")
    return Vary(key, tuple(values))


def parse_varies(specs: list[str] | None) -> list[Vary]:
    varies = [parse_vary(s) for s in specs or []]
    keys = [v.key for v in varies]
    if len(set(keys)) != len(keys):
        raise ValueError("--vary: the same key is given twice")
    return varies


def settings(varies: list[Vary]) -> list[Setting]:
    """Every combination of the varied values (one DEFAULT_SETTING when nothing is varied)."""
    if not varies:
        return [DEFAULT_SETTING]
    out = []
    for combo in itertools.product(*(v.values for v in varies)):
        pairs = tuple(zip((v.key for v in varies), combo, strict=True))
        out.append(Setting("; ".join(f"{k}={v}" for k, v in pairs), pairs))
    return out


def as_number(value: str) -> float | None:
    """The value as a number, for plotting on a numeric axis (None if it is not one)."""
    try:
        return float(value)
    except ValueError:
        return None
