"""Single-track model with Dugoff axle tyres: signs, continuity, analytic Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.vehicle import (
    Vehicle,
    axle_forces,
    dugoff,
    dugoff_dalpha,
    measurement,
    measurement_jacobian,
    simulate,
    slip_angles,
    state_derivative,
    transition,
    transition_jacobian,
)

CAR = Vehicle()
P = CAR.packed()
DT = 0.01
# (vy, r, delta, vx): straight, linear cornering, saturated front, saturated both, reverse sign
STATES = [
    (0.0, 0.0, 0.0, 20.0),
    (0.2, 0.15, 0.03, 18.0),
    (-0.5, 0.4, 0.12, 15.0),
    (2.0, 0.8, 0.05, 12.0),
    (-1.0, -0.5, -0.08, 25.0),
]


def test_steady_left_turn_signs() -> None:
    """Positive steering gives positive yaw rate, ay, vy-rate sense and axle forces (ISO 8855)."""
    n = 600
    delta = np.full(n, 0.02)
    vx = np.full(n, 20.0)
    out = simulate(P, delta, vx, DT, 0.0, 0.0)
    vy, r, ay, fyf, fyr = out[-1]
    assert r > 0 and ay > 0 and fyf > 0 and fyr > 0
    # steady state: ay = vx r (no vy rate) and no yaw acceleration
    assert ay == pytest.approx(20.0 * r, rel=1e-3)
    dvy, dr = state_derivative(vy, r, 0.02, 20.0, P)
    assert abs(dvy) < 1e-3 and abs(dr) < 1e-3
    # moment balance: lf Fyf cos(delta) = lr Fyr
    assert CAR.lf * fyf * math.cos(0.02) == pytest.approx(CAR.lr * fyr, rel=1e-3)


def test_slip_angle_convention() -> None:
    alpha_f, alpha_r = slip_angles(0.0, 0.0, 0.05, 20.0, CAR.lf, CAR.lr)
    assert alpha_f == pytest.approx(0.05) and alpha_r == 0.0
    # positive yaw rate alone: front slides out (negative alpha_f), rear positive
    alpha_f, alpha_r = slip_angles(0.0, 0.3, 0.0, 20.0, CAR.lf, CAR.lr)
    assert alpha_f < 0 < alpha_r


def test_dugoff_linear_saturated_and_continuous() -> None:
    c, mu_fz = 1.0e5, 9000.0
    assert dugoff(0.01, c, mu_fz) == pytest.approx(c * math.tan(0.01))
    assert dugoff(-0.01, c, mu_fz) == pytest.approx(-c * math.tan(0.01))
    # far into saturation the force approaches mu Fz and never exceeds it
    assert dugoff(0.6, c, mu_fz) < mu_fz
    assert dugoff(0.6, c, mu_fz) > 0.95 * mu_fz
    # at lambda = 1 both branches meet with the same value and slope
    alpha_1 = math.atan(mu_fz / (2 * c))
    lo, hi = dugoff(alpha_1 * (1 - 1e-9), c, mu_fz), dugoff(alpha_1 * (1 + 1e-9), c, mu_fz)
    assert hi - lo == pytest.approx(0.0, abs=1e-3)
    slo = dugoff_dalpha(alpha_1 * (1 - 1e-9), c, mu_fz)
    shi = dugoff_dalpha(alpha_1 * (1 + 1e-9), c, mu_fz)
    assert shi == pytest.approx(slo, rel=1e-6)
    # the literal Dugoff form C tan(a) (2 - lambda) lambda in the saturated region
    a = 0.2
    lam = mu_fz / (2 * c * math.tan(a))
    assert dugoff(a, c, mu_fz) == pytest.approx(c * math.tan(a) * (2 - lam) * lam, rel=1e-12)


@pytest.mark.parametrize("alpha", [-0.4, -0.05, -0.01, 0.0, 0.02, 0.3])
def test_dugoff_derivative_against_finite_differences(alpha: float) -> None:
    c, mu_fz = 1.2e5, 8000.0
    h = 1e-7
    fd = (dugoff(alpha + h, c, mu_fz) - dugoff(alpha - h, c, mu_fz)) / (2 * h)
    assert dugoff_dalpha(alpha, c, mu_fz) == pytest.approx(fd, rel=1e-6)


@pytest.mark.parametrize("state", STATES)
def test_transition_jacobian_against_finite_differences(state) -> None:
    vy, r, delta, vx = state
    A = np.empty((2, 2))
    transition_jacobian(vy, r, delta, vx, P, DT, A)
    fd = np.empty((2, 2))
    for j, (dvy, dr) in enumerate([(1e-6, 0.0), (0.0, 1e-7)]):
        hi = np.array(transition(vy + dvy, r + dr, delta, vx, P, DT))
        lo = np.array(transition(vy - dvy, r - dr, delta, vx, P, DT))
        fd[:, j] = (hi - lo) / (2 * (dvy + dr))
    np.testing.assert_allclose(A, fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("nz", [2, 4])
def test_measurement_jacobian_against_finite_differences(state, nz: int) -> None:
    vy, r, delta, vx = state
    H = np.empty((4, 2))
    measurement_jacobian(vy, r, delta, vx, P, H, nz)
    fd = np.empty((nz, 2))
    hi, lo = np.empty(4), np.empty(4)
    for j, (dvy, dr) in enumerate([(1e-6, 0.0), (0.0, 1e-7)]):
        measurement(vy + dvy, r + dr, delta, vx, P, hi, nz)
        measurement(vy - dvy, r - dr, delta, vx, P, lo, nz)
        fd[:, j] = (hi[:nz] - lo[:nz]) / (2 * (dvy + dr))
    scale = np.abs(fd).max(axis=1, keepdims=True) + 1e-12
    np.testing.assert_allclose(H[:nz] / scale, fd / scale, rtol=0, atol=1e-6)


def test_measurement_is_eq5() -> None:
    vy, r, delta, vx = STATES[2]
    out = np.empty(4)
    measurement(vy, r, delta, vx, P, out, 4)
    fyf, fyr = axle_forces(vy, r, delta, vx, P)
    assert out[0] == pytest.approx((fyf * math.cos(delta) + fyr) / CAR.mass)
    assert out[1] == r and out[2] == fyf and out[3] == fyr


def test_static_axle_loads_sum_to_weight() -> None:
    assert CAR.fz_front + CAR.fz_rear == pytest.approx(CAR.mass * 9.80665)
    assert CAR.fz_front * CAR.lf == pytest.approx(CAR.fz_rear * CAR.lr)
    assert Vehicle.from_dict(CAR.to_dict()) == CAR
