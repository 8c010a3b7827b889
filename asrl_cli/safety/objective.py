"""What the ego's QP keeps the applied input close to (`agents.ego.safety.objective`).

nominal_input: the nominal controller's first input, saturated to the bounds.
predicted_state: the input u* with which the filter's model reaches the state the nominal
controller predicts for the next step, x1 = F_nom(x0, u_nom) (its own model, true params):

    u* = argmin_u || F_filter(x0, u) - x1 ||^2,  linearised at u_nom (exact when F_filter is
                                                  affine in u, as every navigation robot is)

The authors' ego QP minimises ||x1(u) - x_nom,1||^2 over the filter model's x1(u) (notes 2.6).
With F_filter(x0, u) = c + B u that is (u - u*)' B'B (u - u*): the same minimiser over the
same constraints as ||u - u*||^2 whenever B'B is a multiple of the identity (a double
integrator's (ka |v| + 1) dt I), which is the case the predicted_state option reproduces.
"""

from __future__ import annotations

import casadi as ca

from asrl_cli.model.dynamics import CompiledModel


def build_state_target(nominal_model: CompiledModel, filter_model: CompiledModel) -> ca.Function:
    """(x0, u_nom, theta_nominal, theta_filter) -> u*, see the module docstring."""
    x0 = ca.SX.sym("x0", nominal_model.nx)
    u_nom = ca.SX.sym("u_nom", nominal_model.nu)
    theta_n = ca.SX.sym("theta_nominal", len(nominal_model.param_names))
    theta_f = ca.SX.sym("theta_filter", len(filter_model.param_names))
    x1 = nominal_model.step_fn(x0, u_nom, theta_n)
    reached = filter_model.step_fn(x0, u_nom, theta_f)
    b = ca.jacobian(reached, u_nom)
    # Gauss-Newton from u_nom; B'B is invertible when every input moves the state in a step.
    u_star = u_nom + ca.solve(b.T @ b, b.T @ (x1 - reached))
    return ca.Function(
        "state_target",
        [x0, u_nom, theta_n, theta_f],
        [u_star],
        ["x0", "u_nom", "theta_nominal", "theta_filter"],
        ["u_target"],
    )
