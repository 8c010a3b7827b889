"""What tells training runs apart besides their seed.

Seeds of one curve must be runs of one experiment. Two runs of the same scenario name can still
differ: a ``--set training.algorithm.steps_per_env=512`` at train time, an edited file. Averaged
as seeds, that difference would vanish from the figure. The grouping code of `asrl plot` and
`asrl report` asks here which settings differ, and splits (plot) or refuses (report).

A run's settings are its resolved scenario (``scenario.yaml`` in the run directory, loaded
with every default filled in), flattened to dotted keys. The seed and the runtime knobs that
may change on resume (threads, workers, evaluation cadence, budget) are not settings of the
experiment.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from asrl_cli.scenario.training import RUNTIME_FIELDS

# where the files sit and the prose are not part of the experiment
_NOT_SETTINGS = frozenset({"files_relative_to", "description", "training.seed"}) | {
    f"training.{name}" for name in RUNTIME_FIELDS
}


def _flatten(value: Any, prefix: str, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{prefix}{key}.", out)
    elif isinstance(value, list):
        for index, item in enumerate(value):
            _flatten(item, f"{prefix}{index}.", out)
    else:
        out[prefix[:-1]] = value


def settings(run: Path) -> dict[str, Any]:
    """The run's resolved scenario as ``{dotted.key: value}``, without seed and runtime knobs."""
    from asrl_cli.scenario.registry import load_scenario

    return settings_of(load_scenario(run / "scenario.yaml").spec)


def settings_of(spec: BaseModel) -> dict[str, Any]:
    """A loaded scenario as ``{dotted.key: value}``, without seed and runtime knobs."""
    flat: dict[str, Any] = {}
    _flatten(spec.model_dump(mode="json"), "", flat)
    return {
        key: value
        for key, value in flat.items()
        if not any(key == drop or key.startswith(f"{drop}.") for drop in _NOT_SETTINGS)
    }


def differing(runs_settings: Sequence[dict[str, Any]]) -> list[str]:
    """Keys whose value (or presence) is not the same in every run, sorted."""
    keys = set().union(*runs_settings) if runs_settings else set()
    first = runs_settings[0] if runs_settings else {}
    return sorted(
        key
        for key in keys
        if any(key not in s or key not in first or s[key] != first[key] for s in runs_settings)
    )


def describe(run_settings: dict[str, Any], keys: Sequence[str]) -> str:
    """``steps_per_env=512, lr=0.001``: the values of ``keys`` in one run, by their last part
    unless two keys share it."""
    last = [key.rsplit(".", 1)[-1] for key in keys]  # "training.algorithm.lr" -> "lr"
    parts = []
    for short, key in zip(last, keys, strict=True):
        name = short if last.count(short) == 1 else key
        parts.append(f"{name}={run_settings.get(key, '(unset)')}")
    return ", ".join(parts)


__all__ = ["describe", "differing", "settings", "settings_of"]
