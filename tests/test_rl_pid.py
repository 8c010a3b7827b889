"""The PID-Lagrangian update against hand-computed sequences."""

from __future__ import annotations

import pytest

from asrl_cli.rl.config import TrainConfig
from asrl_cli.rl.pid_lagrangian import PIDLagrangian, PIDLagrangianState, violation_probability


def test_violation_probability_counts_episodes_with_any_cost() -> None:
    assert violation_probability([0.0, 3.0, 0.0, 1.0]) == 0.5
    assert violation_probability([0.0]) == 0.0
    assert violation_probability([]) is None


def test_hand_computed_sequence_with_skipped_rollout() -> None:
    # alpha 0.5 so the EMAs are easy to follow by hand; I_0 = lagrange_init / ki = 2
    pid = PIDLagrangian(
        kp=2.0, ki=0.5, kd=1.0, cost_limit=0.2, lagrange_init=1.0, ema_alpha=0.5, delay=1
    )
    assert pid.lam == 1.0 and pid.state.integral == 2.0

    # k=1: J=1/5=0.2, Delta=0, I=2, ema_delta=0, ema_cost=0.1, deriv=0.1-0
    #      lambda = 2*0 + 0.5*2 + 1*0.1 = 1.1
    assert pid.update([1.0, 0.0, 0.0, 0.0, 0.0]) == pytest.approx(1.1)
    assert (pid.state.p_term, pid.state.i_term, pid.state.d_term) == pytest.approx((0, 1, 0.1))

    # no episode ended: everything unchanged
    before = pid.state.to_dict()
    assert pid.update([]) == pytest.approx(1.1)
    after = pid.state.to_dict()
    assert after.pop("skipped_updates") == 1
    before.pop("skipped_updates")
    assert after == before

    # k=2: J=1, Delta=0.8, I=2.8, ema_delta=0.4, ema_cost=0.55, deriv=0.45
    #      lambda = 0.8 + 1.4 + 0.45 = 2.65
    assert pid.update([1.0, 2.0]) == pytest.approx(2.65)
    # k=3: J=0, Delta=-0.2, I=2.6, ema_delta=0.1, ema_cost=0.275, deriv=-0.275 -> D=0
    #      lambda = 0.2 + 1.3 + 0 = 1.5
    assert pid.update([0.0, 0.0, 0.0, 0.0]) == pytest.approx(1.5)
    assert pid.state.d_term == 0.0
    # k=4: J=0, Delta=-0.2, I=2.4, ema_delta=-0.05, ema_cost=0.1375, D=0
    #      lambda = -0.1 + 1.2 = 1.1
    assert pid.update([0.0]) == pytest.approx(1.1)
    assert pid.state.p_term == pytest.approx(-0.1)
    assert pid.state.measured_updates == 4 and pid.state.skipped_updates == 1


def test_integral_is_clamped_at_zero_and_lambda_at_zero() -> None:
    pid = PIDLagrangian(kp=1.0, ki=1.0, kd=0.0, cost_limit=0.2, lagrange_init=0.0, ema_alpha=0.0)
    # J=0: Delta=-0.2, I = max(0, 0 - 0.2) = 0; P = -0.2 -> lambda = max(0, -0.2) = 0
    assert pid.update([0.0]) == 0.0
    assert pid.state.integral == 0.0
    assert pid.state.p_term == pytest.approx(-0.2)
    # J=0.6: Delta=0.4, I = 0 + 0.4 (an unclamped integral would give 0.2)
    # lambda = 1*0.4 + 1*0.4 = 0.8
    assert pid.update([1.0, 1.0, 1.0, 0.0, 0.0]) == pytest.approx(0.8)
    assert pid.state.integral == pytest.approx(0.4)


def test_derivative_uses_the_delayed_smoothed_cost() -> None:
    # alpha=0: the "smoothed" cost is the raw cost; only the D term is on
    pid = PIDLagrangian(
        kp=0.0, ki=0.0, kd=1.0, cost_limit=0.1, lagrange_init=0.0, ema_alpha=0.0, delay=2
    )
    assert pid.update([1.0, 0.0]) == pytest.approx(0.5)  # 0.5 - EMA_{-1}=0
    assert pid.update([1.0]) == pytest.approx(1.0)  # 1.0 - EMA_0=0
    assert pid.update([1.0]) == pytest.approx(0.5)  # 1.0 - 0.5 (delay 1 would give 0)
    assert pid.update([0.0]) == 0.0  # 0 - 1.0 < 0: only rising cost is penalised

    smoothed = PIDLagrangian(
        kp=0.0, ki=0.0, kd=1.0, cost_limit=0.1, lagrange_init=0.0, ema_alpha=0.5, delay=1
    )
    assert smoothed.update([1.0]) == pytest.approx(0.5)  # EMA 0 -> 0.5
    assert smoothed.update([1.0]) == pytest.approx(0.25)  # EMA 0.5 -> 0.75


def test_lambda_is_clipped_at_lambda_max() -> None:
    pid = PIDLagrangian(
        kp=1000.0,
        ki=0.1,
        kd=0.1,
        cost_limit=0.25,
        lagrange_init=1.0,
        lagrange_max=100.0,
        ema_alpha=0.0,
    )
    assert pid.update([1.0]) == 100.0
    # the unclipped value is kept in the terms for diagnosis
    assert pid.state.p_term == pytest.approx(750.0)


def test_lambda_starts_at_init_and_holds_on_the_limit_with_paper_gains() -> None:
    pid = PIDLagrangian.from_config(TrainConfig())  # (10, 0.1, 0.1), alpha 0.95, delay 1
    assert pid.lam == 1.0
    for _ in range(30):  # J_C = 1/4 = the limit, every rollout
        lam = pid.update([1.0, 0.0, 0.0, 0.0])
        # only the derivative of the EMA warming up from 0 moves it, by < 0.002
        assert lam == pytest.approx(1.0, abs=2e-3)


def test_state_round_trip_continues_identically() -> None:
    costs = [[1.0, 0.0], [0.0], [], [1.0, 1.0, 0.0], [0.0, 0.0]]
    a = PIDLagrangian(kp=10.0, ki=0.1, kd=0.1, cost_limit=0.25, delay=2)
    for c in costs[:3]:
        a.update(c)
    b = PIDLagrangian(kp=10.0, ki=0.1, kd=0.1, cost_limit=0.25, delay=2)
    b.load_state_dict(PIDLagrangianState.from_dict(a.state_dict()).to_dict())
    for c in costs[3:]:
        assert a.update(c) == b.update(c)


def test_invalid_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="delay"):
        PIDLagrangian(1.0, 0.1, 0.1, 0.25, delay=0)
    with pytest.raises(ValueError, match="ema_alpha"):
        PIDLagrangian(1.0, 0.1, 0.1, 0.25, ema_alpha=1.0)
