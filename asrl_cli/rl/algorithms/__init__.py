"""The registry of learning algorithms: `training.algorithm.name` -> its class.

One algorithm, one small file in this package, registered with ``@register``; its config
(the keys it accepts, with the authors' defaults) is in ``asrl_cli/scenario/algorithms.py``.
The training loop (``asrl_cli/rl/trainer.py``) and ``LoadedPolicy`` look algorithms up here
and call them only through the ``Algorithm`` protocol (``base.py``).
"""

from __future__ import annotations

import importlib

from asrl_cli.rl.algorithms.base import Algorithm, Iteration, OnPolicyAlgorithm, TrainContext

ALGORITHMS: dict[str, type] = {}
"""name -> algorithm class (filled by ``register`` when the modules below are imported)."""

_MODULES = ("asrl", "ppo_lag", "cppo_pid", "ipo", "ppo_saute", "cpo", "ddpg_lag", "td3_lag")


def register(cls: type) -> type:
    """Class decorator: make ``cls`` available as ``training.algorithm.name = cls.name``."""
    if cls.name in ALGORITHMS:
        raise ValueError(f"algorithm {cls.name!r} registered twice")
    ALGORITHMS[cls.name] = cls
    return cls


def algorithm_class(name: str) -> type:
    """The class registered as ``name``; KeyError lists the known ones."""
    for module in _MODULES:  # cached after the first call; registers every algorithm
        importlib.import_module(f"asrl_cli.rl.algorithms.{module}")
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise KeyError(f"unknown algorithm {name!r}; known: {', '.join(ALGORITHMS)}") from None


__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "Iteration",
    "OnPolicyAlgorithm",
    "TrainContext",
    "algorithm_class",
    "register",
]
