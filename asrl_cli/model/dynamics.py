"""Dynamics models: DSL text -> one casadi model shared by simulator, filter and controllers.

A model is compiled once to casadi `Function`s: the discrete step x+ = F(x, u, theta) and its
linearisation. Parameters theta are symbolic inputs, so one compiled model serves every agent
(each with its own sampled parameters) and the filter's deliberately different model alike.
Batched evaluation over agents goes through `Function.map`, cached per batch size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np

from asrl_cli.model.context import CompileContext
from asrl_cli.model.native import NativeFunction
from asrl_cli.scenario.expressions import Namespace
from asrl_cli.scenario.limits import MAX_SUBSTEPS
from asrl_cli.scenario.loader import load_document, validate
from asrl_cli.scenario.schema import DynamicsModel, DynamicsRef

LIBRARY = Path(__file__).parent / "library"
BUILTIN_MODELS = sorted(p.stem for p in LIBRARY.glob("*.yaml"))
ROLE_SIZES = {"position": 2, "velocity": 2, "heading": 1, "speed": 1}
ROLE_DEFAULTS = {"position": "p", "velocity": "v", "speed": "v"}  # used where the size fits


@dataclass
class Layout:
    """Named vectors packed into one flat vector, e.g. {p: 2, v: 2} -> p = x[0:2], v = x[2:4]."""

    sizes: dict[str, int]

    @property
    def dim(self) -> int:
        return sum(self.sizes.values())

    def slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for name, size in self.sizes.items():
            out[name] = slice(start, start + size)
            start += size
        return out

    def split(self, flat: ca.SX) -> dict[str, ca.SX]:
        return {name: flat[sl] for name, sl in self.slices().items()}


@dataclass(eq=False)  # identity hash: compiled once, cached maps keyed on it
class CompiledModel:
    """A discrete-time model x+ = F(x, u, theta) with bounds that may depend on theta."""

    # (linearisations for controllers are built from step_fn where they are needed: mpc.py)

    name: str
    state: Layout
    input: Layout
    param_names: list[str]
    param_defaults: np.ndarray
    dt_s: float
    integrator: str
    step_fn: ca.Function  # (x, u, theta) -> x+
    bounds_fn: ca.Function  # theta -> (x_lo, x_hi, u_lo, u_hi)
    ode_text: dict[str, str] = field(default_factory=dict)
    roles: dict[str, str] = field(default_factory=dict)  # role -> state name (see Roles)

    @property
    def nx(self) -> int:
        return self.state.dim

    @property
    def nu(self) -> int:
        return self.input.dim

    def params(self, overrides: dict[str, float] | None = None) -> np.ndarray:
        """Parameter vector with overrides applied (unknown names are a ValueError)."""
        theta = self.param_defaults.copy()
        for key, value in (overrides or {}).items():
            if key not in self.param_names:
                known = ", ".join(self.param_names)
                raise ValueError(f"unknown parameter '{key}' of model {self.name} (known: {known})")
            theta[self.param_names.index(key)] = value
        return theta

    def role_slice(self, role: str) -> slice | None:
        """Where the state of a role (position, velocity, heading, speed) sits in x, or None."""
        name = self.roles.get(role)
        return None if name is None else self.state.slices()[name]

    def default_state_weights(self) -> np.ndarray:
        """The nominal MPC's Q diagonal from the roles: 10 on the position, 0 on the heading
        (its target is meaningless), 1 elsewhere (the paper's [10, 10, 1, 1] for p, v)."""
        weights = np.ones(self.nx)
        for role, value in (("position", 10.0), ("heading", 0.0)):
            sl = self.role_slice(role)
            if sl is not None:
                weights[sl] = value
        return weights

    @cached_property
    def native_step(self) -> NativeFunction:
        """The step function compiled to C, evaluated for a batch of agents per call."""
        return NativeFunction(self.step_fn)

    def step_batch(self, x: np.ndarray, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Step n agents at once: x (n, nx), u (n, nu), theta (n, np) -> (n, nx)."""
        return self.native_step.batch(x, u, theta)[0]

    def bounds(self, theta: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x_lo, x_hi, u_lo, u_hi) for one parameter vector."""
        return tuple(np.asarray(v).ravel() for v in self.bounds_fn(theta))


def resolve_dynamics(
    ref: DynamicsRef | DynamicsModel, ctx: CompileContext, path: tuple, base_dir: Path | None
) -> tuple[DynamicsModel, dict[str, float]] | None:
    """A DynamicsRef names a built-in model or a model file; returns the model and overrides."""
    if isinstance(ref, DynamicsModel):
        return ref, {}
    if ref.model in BUILTIN_MODELS:
        file = LIBRARY / f"{ref.model}.yaml"
    else:
        file = (base_dir or Path.cwd()) / ref.model
        if not file.is_file():
            ctx.error(
                (*path, "model"),
                f"unknown model '{ref.model}' (built-in: {', '.join(BUILTIN_MODELS)}; "
                "or a path to a model file)",
            )
            return None
    doc = load_document(file)
    return validate(doc, DynamicsModel), dict(ref.params)


def compile_model(
    spec: DynamicsModel, dt_s: float, ctx: CompileContext, path: tuple = ()
) -> CompiledModel | None:
    """Compile the ODE, integrator, linearisation and bounds of one model."""
    state, inputs = Layout(dict(spec.state)), Layout(dict(spec.input))
    clash = set(state.sizes) & set(inputs.sizes) | (set(state.sizes) | set(inputs.sizes)) & set(
        spec.params
    )
    if clash:
        ctx.error(
            path, f"names used twice among state, input and params: {', '.join(sorted(clash))}"
        )
        return None
    x = ca.SX.sym("x", state.dim)
    u = ca.SX.sym("u", inputs.dim)
    names = list(spec.params)
    theta = ca.SX.sym("theta", len(names))
    values = {**state.split(x), **inputs.split(u), **{n: theta[i] for i, n in enumerate(names)}}
    ns = Namespace(values=values)

    missing = [k for k in state.sizes if k not in spec.ode]
    extra = [k for k in spec.ode if k not in state.sizes]
    for k in missing:
        ctx.error((*path, "ode"), f"no equation for state '{k}'")
    for k in extra:
        ctx.error((*path, "ode", k), f"'{k}' is not a state (states: {', '.join(state.sizes)})")
    parts = []
    for name, size in state.sizes.items():
        if name not in spec.ode:
            continue
        rhs = ctx.expr((*path, "ode", name), spec.ode[name], ns)
        if rhs is None:
            continue
        if rhs.shape != (size, 1):  # a scalar is not broadcast: d/dt of a vector is a vector
            scalar = rhs.shape == (1, 1)
            got = "a scalar" if scalar else f"a vector of {rhs.shape[0]}"
            hint = f" (a scalar is not repeated: write [{', '.join(['e'] * size)}] for that)"
            ctx.error(
                (*path, "ode", name),
                f"is {got}, but state '{name}' is a vector of {size}" + (hint if scalar else ""),
            )
            continue
        parts.append(rhs)
    bound_exprs = _bounds(spec, state, inputs, ns, ca.vertcat(x, u), ctx, path)
    roles = _roles(spec, state, ctx, path)
    if ctx.problems or len(parts) != len(state.sizes):
        return None

    f = ca.Function("f", [x, u, theta], [ca.vertcat(*parts)])
    if spec.dt_s is not None and dt_s / spec.dt_s > MAX_SUBSTEPS + 0.5:
        ctx.error(
            (*path, "dt_s"),
            f"{spec.dt_s:g} s gives {dt_s / spec.dt_s:.3g} integration steps per world step of "
            f"{dt_s:g} s; at most {MAX_SUBSTEPS} are allowed (each is unrolled symbolically)",
        )
        return None
    substeps = _substeps(spec.dt_s, dt_s)
    if substeps is None:
        ctx.error((*path, "dt_s"), f"must divide the world step {dt_s:g} s, got {spec.dt_s:g} s")
        return None
    x_next = x
    for _ in range(substeps):  # input held over the world step (zero-order hold)
        x_next = _integrate(f, x_next, u, theta, dt_s / substeps, spec.integrator)
    step = ca.Function("step", [x, u, theta], [x_next], ["x", "u", "theta"], ["x_next"])
    bounds = ca.Function("bounds", [theta], list(bound_exprs))
    return CompiledModel(
        name=spec.name or "model",
        state=state,
        input=inputs,
        param_names=names,
        param_defaults=np.array([spec.params[n] for n in names], dtype=float),
        dt_s=dt_s,
        integrator=spec.integrator,
        step_fn=step,
        bounds_fn=bounds,
        ode_text={k: str(v) for k, v in spec.ode.items()},
        roles=roles,
    )


def _roles(spec: DynamicsModel, state: Layout, ctx: CompileContext, path) -> dict[str, str]:
    """role -> state name: the declared ones, checked, and the conventional names where the
    model has a state of that name and size."""
    roles = {}
    for role, size in ROLE_SIZES.items():
        name = getattr(spec.roles, role)
        if name is None:
            default = ROLE_DEFAULTS.get(role)
            if default is not None and state.sizes.get(default) == size:
                roles[role] = default
            continue
        if name not in state.sizes:
            known = ", ".join(state.sizes)
            ctx.error((*path, "roles", role), f"'{name}' is not a state (states: {known})")
        elif state.sizes[name] != size:
            ctx.error(
                (*path, "roles", role),
                f"the {role} is a state of size {size}; '{name}' has size {state.sizes[name]}",
            )
        else:
            roles[role] = name
    return roles


def _substeps(model_dt: float | None, world_dt: float) -> int | None:
    """How many integration steps make one world step; None if they do not fit exactly."""
    if model_dt is None:
        return 1
    k = round(world_dt / model_dt)
    return k if k >= 1 and abs(k * model_dt - world_dt) <= 1e-9 * world_dt else None


def _integrate(f: ca.Function, x, u, theta, dt: float, method: str) -> ca.SX:
    if method == "euler":
        return x + dt * f(x, u, theta)
    k1 = f(x, u, theta)
    k2 = f(x + dt / 2 * k1, u, theta)
    k3 = f(x + dt / 2 * k2, u, theta)
    k4 = f(x + dt * k3, u, theta)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _bounds(spec, state: Layout, inputs: Layout, ns, xu: ca.SX, ctx: CompileContext, path):
    """Bound vectors (x_lo, x_hi, u_lo, u_hi) as casadi expressions of theta; +-inf if unset."""
    for k in spec.bounds:
        if k not in state.sizes and k not in inputs.sizes:
            ctx.error((*path, "bounds", k), f"'{k}' is neither a state nor an input")
    out = []
    for layout in (state, inputs):
        lo, hi = [], []
        for name, size in layout.sizes.items():
            pair = spec.bounds.get(name, (-np.inf, np.inf))
            for i, dest in enumerate((lo, hi)):
                value = ctx.expr((*path, "bounds", name, i), pair[i], ns, allow_infinite=True)
                if value is None:
                    value = ca.SX(0)
                elif ca.depends_on(value, xu):
                    ctx.error((*path, "bounds", name, i), "bounds may use params only")
                dest.append(ca.repmat(value, size, 1) if value.shape == (1, 1) else value)
        out += [ca.vertcat(*lo), ca.vertcat(*hi)]
    return out
