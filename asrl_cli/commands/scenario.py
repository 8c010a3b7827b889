"""`asrl validate`, `asrl schema`, `asrl docs`, `asrl compile`: a scenario file and what it
compiles to."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from asrl_cli import outputs
from asrl_cli.commands._common import SetOption, console, invocation, report, user_errors
from asrl_cli.scenario.errors import ScenarioError


@user_errors
def validate(
    scenarios: Annotated[list[str], typer.Argument(help="Scenario files or shipped names.")],
    set_: SetOption = None,
) -> None:
    """Check scenario files: schema, expressions, models and barriers (all problems at once)."""
    from asrl_cli.envs.factory import compile_file

    failed = 0
    for name in scenarios:
        try:
            compiled = compile_file(name, set_ or [])
        except ScenarioError as exc:
            failed += 1
            report(str(exc))
            continue
        console.print(f"[green]ok[/green] {name} ({compiled.name})")
    if failed:
        raise typer.Exit(2)


def schema() -> None:
    """Print the JSON Schema of scenario files (for editor completion and validation)."""
    from asrl_cli.scenario.schema import Scenario

    sys.stdout.write(json.dumps(Scenario.model_json_schema(), indent=2) + "\n")


@user_errors
def docs(
    out: Annotated[Path, typer.Option(help="Where to write the DSL reference.")] = Path(
        "docs/dsl.md"
    ),
    check: Annotated[bool, typer.Option(help="Exit 1 if the file is not up to date.")] = False,
) -> None:
    """Generate the DSL reference (docs/dsl.md) from the schema."""
    from asrl_cli.scenario.docgen import generate

    text = generate()
    if check:
        if not out.is_file() or out.read_text() != text:
            report(f"{out} is out of date: run `asrl docs --out {out}`")
            raise typer.Exit(1)
        return
    with outputs.claim_file(out, command=invocation("docs")):
        outputs.write_text(out, text)
    console.print(f"wrote {out}")


@user_errors
def compile_cmd(scenario: str, set_: SetOption = None) -> None:
    """Show the compiled model: states, inputs, barriers (symbolic), QP size, control affinity."""
    from asrl_cli.envs.factory import compile_file, env_from_compiled

    compiled = compile_file(scenario, set_ or [])
    model = compiled.model
    console.print(f"[bold]{compiled.name}[/bold]  sha256 {compiled.loaded.sha256[:16]}")
    t = Table(title="dynamics", show_lines=False)
    for col in ("state", "input", "params", "integrator", "dt_s"):
        t.add_column(col)
    t.add_row(
        ", ".join(f"{k}[{v}]" for k, v in model.state.sizes.items()),
        ", ".join(f"{k}[{v}]" for k, v in model.input.sizes.items()),
        ", ".join(
            f"{k}={v:g}" for k, v in zip(model.param_names, model.param_defaults, strict=True)
        ),
        model.integrator,
        f"{model.dt_s:g}",
    )
    console.print(t)
    for name, text in model.ode_text.items():
        console.print(f"  d{name}/dt = {text}", markup=False)
    described = env_from_compiled(compiled).describe()
    bt = Table(title="barriers")
    for col in ("name", "group", "per", "QP rows", "casadi nodes", "h(f(x, u)) affine in u"):
        bt.add_column(col)
    for b, rows in zip(compiled.ego_plan.barriers, described.rows_per_barrier, strict=True):
        affine = "yes: rows are exact" if b.affine_in_u else "no: linearised (see sqp_iterations)"
        nodes = str(b.value_fn.n_nodes())
        per = "neighbour" if b.pairwise else ("obstacle" if b.per_obstacle else "ego")
        bt.add_row(b.name, b.group, per, str(rows), nodes, affine)
    console.print(bt)
    for b in compiled.ego_plan.barriers:
        params = ", ".join(
            f"{k}={v:g}" for k, v in zip(b.param_names, b.param_defaults, strict=True)
        )
        order = f"   order {b.order}: rows of psi_{b.order - 1}" if b.order > 1 else ""
        console.print(f"  {b.name}: h = {b.h_text}   [{params}]{order}", markup=False)
        for name, text in b.where_text.items():
            console.print(f"      {name} = {text}", markup=False)
    ck = compiled.spec.safety.class_k
    for group, form in compiled.forms.items():
        console.print(f"  class-K of group {group}: alpha(h) = {form.text}", markup=False)
    qp = described.qp_variables
    console.print(
        f"safety QP: {sum(qp.values())} variables (u {qp['u']}, gamma {qp['gamma']}, "
        f"slack {qp['slack']}), {described.qp_constraints} constraint rows; gamma {ck.gamma}"
        f"{'' if ck.value is None else f' = {ck.value}'}, range {list(ck.range)}; "
        f"infeasible -> {compiled.spec.safety.infeasible.policy}"
    )
    console.print(
        f"env: observation {described.observation_size}, action heads {described.action_heads}"
    )
