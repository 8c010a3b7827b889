"""nominal.constrained: the authors' MPC with the model's bounds over the horizon (issue 14)."""

from __future__ import annotations

import numpy as np

from asrl_cli.behaviours.constrained_mpc import ConstrainedMpc
from asrl_cli.behaviours.mpc import build_lq_mpc
from asrl_cli.envs.factory import compile_file
from asrl_cli.model.native import NativeFunction

Q, R = np.array([10.0, 10.0, 1.0, 1.0]), np.array([0.02])


def test_without_active_bounds_it_is_the_riccati_mpc_and_with_them_it_keeps_them():
    model = compile_file("navigation").model
    horizon = 10
    riccati = NativeFunction(build_lq_mpc(model, horizon))
    mpc = ConstrainedMpc(model, horizon)
    rng = np.random.default_rng(0)
    theta = model.param_defaults
    x_lo, x_hi, u_lo, u_hi = model.bounds(theta)
    n = 40
    x = np.column_stack([rng.uniform(0, 30, (n, 2)), rng.uniform(-5, 5, (n, 2))])
    near = np.column_stack([x[:, :2] + rng.uniform(-0.3, 0.3, (n, 2)), np.zeros((n, 2))])
    far = np.column_stack([x[:, :2] + rng.uniform(-30, 30, (n, 2)), np.zeros((n, 2))])
    thetas = np.tile(theta, (n, 1))
    mpc.reset(*(np.tile(b, (n, 1)) for b in (x_lo, x_hi, u_lo, u_hi)))
    out = np.zeros((n, 2))
    # Goals a few decimetres away from slow robots: no bound is reached over the horizon.
    slow = x.copy()
    slow[:, 2:] *= 0.05
    unbounded = riccati.batch(slow, near, thetas, Q, R)[0]
    assert np.all(np.abs(unbounded) < u_hi)
    mpc.solve(slow, near, thetas, Q, R, fallback=np.full((n, 2), np.nan), out=out)
    np.testing.assert_allclose(out, unbounded, atol=1e-4)
    # Far goals: the Riccati input leaves the box, the constrained one plans within it, and
    # its predicted velocities stay within +-v_max over the horizon.
    unbounded = riccati.batch(x, far, thetas, Q, R)[0]
    assert np.any(np.abs(unbounded) > u_hi)
    x1 = mpc.solve(x, far, thetas, Q, R, fallback=np.full((n, 2), np.nan), out=out)
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= u_hi + 1e-6)
    stepped = model.step_batch(x, out, thetas)
    np.testing.assert_allclose(x1, stepped, atol=1e-9)  # x1 is the model's next state
    assert np.all(np.abs(stepped[:, 2:]) <= x_hi[2:] + 1e-5)
