"""The behaviour seam: how the agents the policy does not drive choose their inputs.

A behaviour drives a group of agents (racing opponents, navigation's other robots). It sees
every agent through a read-only :class:`AgentsView` and returns the model inputs of all the
agents it drives in one call: one abstract method, :meth:`Behaviour.inputs` (the shape of
safe-control-gym's ``certify_action``). Behaviours are registered by the name a scenario uses
(``behaviour: {planner: NAME}``), with the world kind they drive in beside it, gymnasium
style: an entry point ``"module:Class"`` is imported only when a scenario uses it, so the
compiler can check a name without importing any planner.

Adding a behaviour is one class and one :func:`register` call, in one file (a test file will
do: tests/test_behaviour_registry.py registers a toy one).
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np


def read_only(a: np.ndarray) -> np.ndarray:
    """A view of ``a`` that cannot be written through (the env keeps writing ``a`` itself)."""
    v = a.view()
    v.flags.writeable = False
    return v


@dataclass(frozen=True)
class AgentsView:
    """Every agent of the episode as a behaviour may see it: row 0 is the ego.

    The arrays are read-only views of the env's live buffers, made once per episode: they show
    the current step's values at every call. ``world`` holds the domain's read-only extras
    (racing: ``kinematics`` rows [x, y, heading, speed], ``track_s``, ``track_heading``,
    ``speed_scale``; navigation: ``target``, ``barrier_params``, ``reactive``, ``obstacles``),
    listed by each env's ``_behaviour_view``."""

    x: np.ndarray  # (n, nx) model states
    theta: np.ndarray  # (n, n_params) model params
    u_lo: np.ndarray  # (n, nu) input bounds
    u_hi: np.ndarray
    x_lo: np.ndarray  # (n, nx) state bounds
    x_hi: np.ndarray
    driven: slice  # the rows of the agents this behaviour drives (1: all but the ego)
    world: Mapping[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.x.shape[0]

    @classmethod
    def of(
        cls, *, driven: slice, world: Mapping[str, Any] | None = None, **arrays: np.ndarray
    ) -> AgentsView:
        """A view whose arrays (and the world's arrays) are read-only views of the given ones."""
        extras = {
            k: read_only(v) if isinstance(v, np.ndarray) else v for k, v in (world or {}).items()
        }
        return cls(
            **{k: read_only(v) for k, v in arrays.items()},
            driven=driven,
            world=MappingProxyType(extras),
        )


@dataclass(frozen=True)
class BehaviourSetup:
    """What a behaviour is built from, once per env: the scenario's block for its agent group,
    the compiled model its agents run (and its vehicle limits), and the domain's static
    world objects (racing: ``track``, ``raceline``, ``lidar_beams``, ``lidar_fov_rad``;
    navigation: ``compiled``, the compiled scenario)."""

    spec: Any  # the agent group's scenario block (racing: Opponents; navigation: Agent)
    model: Any  # CompiledModel of the driven agents
    limits: Any = None  # VehicleLimits of the driven cars (racing)
    world: Mapping[str, Any] = field(default_factory=dict)


class Behaviour(ABC):
    """Drives a group of agents. Subclasses implement :meth:`inputs`; :meth:`reset` is optional."""

    def __init__(self, setup: BehaviourSetup):
        self.setup = setup

    def reset(self, seed: int | None, view: AgentsView) -> None:  # noqa: B027 (optional hook)
        """Start an episode (the view's arrays are this episode's). Default: nothing to do."""

    @abstractmethod
    def inputs(self, view: AgentsView) -> np.ndarray:
        """Model inputs of every driven agent, ``(len(view.driven), nu)``, this control step."""


@dataclass(frozen=True)
class BehaviourEntry:
    name: str
    entry_point: str | Callable[[BehaviourSetup], Behaviour]
    world: str  # the world kind whose agents it drives
    description: str = ""

    def load(self) -> Callable[[BehaviourSetup], Behaviour]:
        if not isinstance(self.entry_point, str):
            return self.entry_point
        module, _, attr = self.entry_point.partition(":")
        return getattr(importlib.import_module(module), attr)


_REGISTRY: dict[str, BehaviourEntry] = {}


def register(
    name: str,
    entry_point: str | Callable[[BehaviourSetup], Behaviour],
    *,
    world: str,
    description: str = "",
) -> None:
    """Make ``name`` usable as a scenario's behaviour for agents of ``world`` kind.

    :param name: the name scenarios write (``behaviour: {planner: NAME}``).
    :param entry_point: ``"package.module:Class"`` (imported on first use) or the class.
    :param world: ``racing`` or ``navigation``: whose agents it can drive.
    :param description: one line for error messages and docs.
    """
    if name in _REGISTRY and _REGISTRY[name].entry_point != entry_point:
        raise ValueError(f"behaviour '{name}' is already registered")
    _REGISTRY[name] = BehaviourEntry(name, entry_point, world, description)


def unregister(name: str) -> None:
    """Forget a registered behaviour (tests that register a toy one clean up with it)."""
    _REGISTRY.pop(name, None)


def names(world: str) -> list[str]:
    """The behaviours registered for a world kind, in registration order."""
    return [e.name for e in _REGISTRY.values() if e.world == world]


def entry(name: str) -> BehaviourEntry | None:
    return _REGISTRY.get(name)


def make(name: str, setup: BehaviourSetup) -> Behaviour:
    """The registered behaviour ``name`` built for one env."""
    if name not in _REGISTRY:
        raise KeyError(f"no behaviour '{name}' (registered: {', '.join(_REGISTRY)})")
    return _REGISTRY[name].load()(setup)


# The shipped behaviours (the paper's racing opponents and navigation's other robots).
register(
    "pure_pursuit",
    "asrl_cli.behaviours.opponents:PurePursuitOpponents",
    world="racing",
    description="pure pursuit of the raceline at a scaled raceline speed",
)
register(
    "follow_the_gap",
    "asrl_cli.behaviours.opponents:FollowTheGapOpponents",
    world="racing",
    description="follow-the-gap on a LiDAR scan",
)
register(
    "lattice",
    "asrl_cli.behaviours.opponents:LatticeOpponents",
    world="racing",
    description="the lattice planner around the raceline",
)
register(
    "mpc_cbf",
    "asrl_cli.behaviours.navigators:MpcCbfNavigators",
    world="navigation",
    description="linear MPC to the robot's goal, projected by its own CBF filter (if any)",
)


def check_behaviour(ctx, path: tuple, name: str, world: str) -> None:
    """A scenario's behaviour name must be registered for its world's agents; else an error at
    `path` in the compile context (anything with ``error(path, message)``)."""
    found = entry(name)
    if found is not None and found.world == world:
        return
    known = ", ".join(names(world))
    where = f" (it drives {found.world} agents)" if found is not None else ""
    ctx.error(path, f"no {world} behaviour '{name}'{where}; registered: {known}")
