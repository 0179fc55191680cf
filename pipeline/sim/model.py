"""Double-track vehicle model with roll, wheel spin and tyre relaxation, and its integrator.

States (ISO 8855 body axes; ground-fixed X, Y, psi for path following):

    X, Y, psi             position and heading
    vx, vy, r             body velocities and yaw rate at the CG
    phi, phi_dot          body roll (positive: right side down, as in a left turn)
    omega[4]              wheel spin (fl, fr, rl, rr)
    kappa[4]              transient slip ratios   (sigma_x dk/dt + |u| k = omega R - u)
    tan_alpha[4]          transient slip angles   (sigma_y dq/dt + |u| q = -v)
    ax_lt, ay_lt          lagged accelerations that drive the load transfer
    delta                 road wheel angle (front wheels, parallel steer)
    t_drive               rear axle drive torque (open differential: half per wheel)
    t_brake[4]            brake torques

The transient-slip (relaxation) form of the wheel slip keeps the model well posed at low speed
and removes the stiffness of the wheel spin equation, so an explicit RK4 step of 1 ms is stable
at every speed above walking pace. The driver and ESC act at 100 Hz (zero-order hold), aligned
with the step grid, so each RK4 step integrates a smooth right-hand side.

Load transfer: longitudinal from the (lagged) ax through h_cg; lateral through the roll-centre
(geometric) path, the unsprung masses and the elastic roll moment of each axle's anti-roll
stiffness and damping, so the roll stiffness distribution shapes the limit balance.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pipeline.sim import control as c
from pipeline.sim.esc import esc_brake
from pipeline.sim.tyre import magic_formula
from pipeline.sim.vehicle import VP

# state indices
S_X, S_Y, S_PSI, S_VX, S_VY, S_R, S_PHI, S_PHID = range(8)
S_OMEGA = 8
S_KAPPA = 12
S_TANA = 16
S_AXLT, S_AYLT, S_DELTA, S_TDRIVE = 20, 21, 22, 23
S_TBRAKE = 24
N_STATE = 28

# diagnostics of one right-hand-side evaluation
D_FX, D_FY, D_FZ, D_ALPHA, D_KAPPA = 0, 4, 8, 12, 16
D_AX, D_AY = 20, 21
N_DIAG = 22

# output columns (sampled at 200 Hz)
OUTPUT_COLUMNS = (
    "t",
    "x",
    "y",
    "psi",
    "vx",
    "vy",
    "yaw_rate",
    "ax",
    "ay",
    "delta",
    "roll",
    "roll_rate",
    "pitch",
    *(f"fx_{w}" for w in ("fl", "fr", "rl", "rr")),
    *(f"fy_{w}" for w in ("fl", "fr", "rl", "rr")),
    *(f"fz_{w}" for w in ("fl", "fr", "rl", "rr")),
    *(f"alpha_{w}" for w in ("fl", "fr", "rl", "rr")),
    *(f"kappa_{w}" for w in ("fl", "fr", "rl", "rr")),
    *(f"omega_{w}" for w in ("fl", "fr", "rl", "rr")),
    "drive_torque",
    *(f"brake_torque_{w}" for w in ("fl", "fr", "rl", "rr")),
    "esc_active",
    "path_error",
)
N_OUT = len(OUTPUT_COLUMNS)
OUTPUT_RATE_HZ = 200.0
CONTROL_DT = 0.01
DEFAULT_STEP = 0.0025  # s: RK4; halving it changes beta by < 1e-6 deg (docs/simulator.md)

# run status
STATUS_DONE, STATUS_SPUN, STATUS_LEFT_PATH, STATUS_STOPPED = 0, 1, 2, 3

# vehicle parameter indices, as compile-time constants
_M = VP["mass"]
_IZZ = VP["izz"]
_LF = VP["lf"]
_LR = VP["lr"]
_TWF = VP["track_f"]
_TWR = VP["track_r"]
_HCG = VP["h_cg"]
_MU_S = VP["unsprung_mass"]
_HRCF = VP["h_rc_f"]
_HRCR = VP["h_rc_r"]
_IXX = VP["ixx_s"]
_RW = VP["wheel_radius"]
_IWF = VP["wheel_inertia_f"]
_IWR = VP["wheel_inertia_r"]
_SIGY = VP["relax_lat"]
_SIGX = VP["relax_lon"]
_CDA = VP["cda"]
_RHO = VP["air_density"]
_FRR = VP["rolling_resistance"]
_PITCH = VP["pitch_gradient"]
_TLT = VP["tau_load_transfer"]
_TST = VP["tau_steer"]
_TDR = VP["tau_drive"]
_TBR = VP["tau_brake"]
_TDMAX = VP["drive_torque_max"]
_PDMAX = VP["drive_power_max"]
_TBMAXF = VP["brake_torque_max_f"]
_TBMAXR = VP["brake_torque_max_r"]
_BIAS = VP["brake_bias_f"]
_ABS = VP["abs_slip"]
_ABSW = VP["abs_width"]
_STMAX = VP["road_steer_max"]
_G = VP["g"]
_L = VP["wheelbase"]
_MS = VP["sprung_mass"]
_HROLL = VP["roll_arm"]
_KF = VP["k_roll_f"]
_KR = VP["k_roll_r"]
_CF = VP["c_roll_f"]
_CR = VP["c_roll_r"]


@njit(cache=True)
def deriv(
    x: np.ndarray,
    u: np.ndarray,
    vp: np.ndarray,
    tyre_f: np.ndarray,
    tyre_r: np.ndarray,
    mu: float,
    dx: np.ndarray,
    diag: np.ndarray,
) -> None:
    """State derivative dx for state x and controls u = (delta_cmd, drive_cmd, brake_cmd[4])."""
    m = vp[_M]
    wb = vp[_L]
    g = vp[_G]
    vx = x[S_VX]
    vy = x[S_VY]
    r = x[S_R]
    phi = x[S_PHI]
    phid = x[S_PHID]
    delta = x[S_DELTA]
    ax_lt = x[S_AXLT]
    ay_lt = x[S_AYLT]
    rw = vp[_RW]

    # vertical loads
    fz_f = 0.5 * m * g * vp[_LR] / wb
    fz_r = 0.5 * m * g * vp[_LF] / wb
    d_lon = 0.5 * m * ax_lt * vp[_HCG] / wb
    m_corner = 0.25 * vp[_MU_S]
    ms = vp[_MS]
    d_lat_f = (
        vp[_KF] * phi
        + vp[_CF] * phid
        + ms * ay_lt * vp[_LR] / wb * vp[_HRCF]
        + 2.0 * m_corner * ay_lt * rw
    ) / vp[_TWF]
    d_lat_r = (
        vp[_KR] * phi
        + vp[_CR] * phid
        + ms * ay_lt * vp[_LF] / wb * vp[_HRCR]
        + 2.0 * m_corner * ay_lt * rw
    ) / vp[_TWR]
    fz0 = fz_f - d_lon - d_lat_f
    fz1 = fz_f - d_lon + d_lat_f
    fz2 = fz_r + d_lon - d_lat_r
    fz3 = fz_r + d_lon + d_lat_r

    sum_fx = 0.0
    sum_fy = 0.0
    mz = 0.0
    for i in range(4):
        if i < 2:
            xw = vp[_LF]
            yw = 0.5 * vp[_TWF] if i == 0 else -0.5 * vp[_TWF]
            steer = delta
            tyre = tyre_f
            iw = vp[_IWF]
            t_drive = 0.0
        else:
            xw = -vp[_LR]
            yw = 0.5 * vp[_TWR] if i == 2 else -0.5 * vp[_TWR]
            steer = 0.0
            tyre = tyre_r
            iw = vp[_IWR]
            t_drive = 0.5 * x[S_TDRIVE]
        if i == 0:
            fz = fz0
        elif i == 1:
            fz = fz1
        elif i == 2:
            fz = fz2
        else:
            fz = fz3
        if fz < 0.0:
            fz = 0.0
        cs = math.cos(steer)
        sn = math.sin(steer)
        vxw = vx - r * yw
        vyw = vy + r * xw
        u_w = vxw * cs + vyw * sn
        v_w = -vxw * sn + vyw * cs
        kappa = x[S_KAPPA + i]
        tan_a = x[S_TANA + i]
        alpha = math.atan(tan_a)
        fx, fy = magic_formula(kappa, alpha, fz, mu, tyre)
        fxb = fx * cs - fy * sn
        fyb = fx * sn + fy * cs
        sum_fx += fxb
        sum_fy += fyb
        mz += xw * fyb - yw * fxb

        omega = x[S_OMEGA + i]
        # ABS: release the brake as the slip ratio passes -(abs_slip - abs_width)
        release = (kappa + vp[_ABS]) / vp[_ABSW]
        release = min(max(release, 0.0), 1.0)
        spin = math.tanh(omega)  # smooth sign: brakes and rolling resistance oppose rotation
        t_brake = x[S_TBRAKE + i] * release
        dx[S_OMEGA + i] = (t_drive - t_brake * spin - rw * fx - vp[_FRR] * fz * rw * spin) / iw
        abs_u = abs(u_w)
        dx[S_KAPPA + i] = ((omega * rw - u_w) - abs_u * kappa) / vp[_SIGX]
        dx[S_TANA + i] = (-v_w - abs_u * tan_a) / vp[_SIGY]

        diag[D_FX + i] = fx
        diag[D_FY + i] = fy
        diag[D_FZ + i] = fz
        diag[D_ALPHA + i] = alpha
        diag[D_KAPPA + i] = kappa

    f_aero = 0.5 * vp[_RHO] * vp[_CDA] * vx * abs(vx)
    ax = (sum_fx - f_aero) / m
    ay = sum_fy / m
    diag[D_AX] = ax
    diag[D_AY] = ay

    psi = x[S_PSI]
    dx[S_X] = vx * math.cos(psi) - vy * math.sin(psi)
    dx[S_Y] = vx * math.sin(psi) + vy * math.cos(psi)
    dx[S_PSI] = r
    dx[S_VX] = ax + r * vy
    dx[S_VY] = ay - r * vx
    dx[S_R] = mz / vp[_IZZ]
    dx[S_PHI] = phid
    roll_moment = ms * vp[_HROLL] * (ay_lt * math.cos(phi) + g * math.sin(phi))
    dx[S_PHID] = (roll_moment - (vp[_KF] + vp[_KR]) * phi - (vp[_CF] + vp[_CR]) * phid) / vp[_IXX]
    dx[S_AXLT] = (ax - ax_lt) / vp[_TLT]
    dx[S_AYLT] = (ay - ay_lt) / vp[_TLT]
    dx[S_DELTA] = (u[0] - delta) / vp[_TST]
    dx[S_TDRIVE] = (u[1] - x[S_TDRIVE]) / vp[_TDR]
    for i in range(4):
        dx[S_TBRAKE + i] = (u[2 + i] - x[S_TBRAKE + i]) / vp[_TBR]


@njit(cache=True)
def rk4_step(
    x: np.ndarray,
    u: np.ndarray,
    vp: np.ndarray,
    tyre_f: np.ndarray,
    tyre_r: np.ndarray,
    mu: float,
    h: float,
    work: np.ndarray,
    diag: np.ndarray,
) -> None:
    """One classical Runge-Kutta step in place; work holds five state-sized rows."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xt = work[4]
    deriv(x, u, vp, tyre_f, tyre_r, mu, k1, diag)
    for j in range(N_STATE):
        xt[j] = x[j] + 0.5 * h * k1[j]
    deriv(xt, u, vp, tyre_f, tyre_r, mu, k2, diag)
    for j in range(N_STATE):
        xt[j] = x[j] + 0.5 * h * k2[j]
    deriv(xt, u, vp, tyre_f, tyre_r, mu, k3, diag)
    for j in range(N_STATE):
        xt[j] = x[j] + h * k3[j]
    deriv(xt, u, vp, tyre_f, tyre_r, mu, k4, diag)
    for j in range(N_STATE):
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True)
def _record(
    out: np.ndarray,
    row: int,
    t: float,
    x: np.ndarray,
    diag: np.ndarray,
    vp: np.ndarray,
    esc_active: float,
    path_error: float,
) -> None:
    o = out[row]
    o[0] = t
    o[1] = x[S_X]
    o[2] = x[S_Y]
    o[3] = x[S_PSI]
    o[4] = x[S_VX]
    o[5] = x[S_VY]
    o[6] = x[S_R]
    o[7] = diag[D_AX]
    o[8] = diag[D_AY]
    o[9] = x[S_DELTA]
    o[10] = x[S_PHI]
    o[11] = x[S_PHID]
    o[12] = -vp[_PITCH] * x[S_AXLT]
    for i in range(4):
        o[13 + i] = diag[D_FX + i]
        o[17 + i] = diag[D_FY + i]
        o[21 + i] = diag[D_FZ + i]
        o[25 + i] = diag[D_ALPHA + i]
        o[29 + i] = diag[D_KAPPA + i]
        o[33 + i] = x[S_OMEGA + i]
        o[38 + i] = x[S_TBRAKE + i]
    o[37] = x[S_TDRIVE]
    o[42] = esc_active
    o[43] = path_error


@njit(cache=True)
def initial_state(vp: np.ndarray, x0: float, y0: float, psi0: float, v0: float) -> np.ndarray:
    """Straight-line free rolling at v0 with the drive torque that holds the speed."""
    x = np.zeros(N_STATE)
    x[S_X] = x0
    x[S_Y] = y0
    x[S_PSI] = psi0
    x[S_VX] = v0
    for i in range(4):
        x[S_OMEGA + i] = v0 / vp[_RW]
    resist = c.resistance_force(v0, vp[_M], vp[_G], vp[_CDA] * vp[_RHO], vp[_FRR])
    x[S_TDRIVE] = resist * vp[_RW]
    return x


@njit(cache=True)
def simulate(
    vp: np.ndarray,
    tyre_f: np.ndarray,
    tyre_r: np.ndarray,
    mu: float,
    dt: float,
    x_init: np.ndarray,
    steer_ol: np.ndarray,
    vref: np.ndarray,
    axref: np.ndarray,
    lat_mode: np.ndarray,
    lon_mode: np.ndarray,
    path: np.ndarray,
    closed: bool,
    ds: float,
    dp: np.ndarray,
    esc_on: bool,
    ep: np.ndarray,
) -> tuple[np.ndarray, int]:
    """Run one manoeuvre; returns (200 Hz outputs, status). Outputs are trimmed at an abort.

    Per 100 Hz control interval k the driver reads lat_mode[k] (0 open-loop steer_ol, 1 follow
    the path plus steer_ol as a human perturbation, 2 hold the last steer) and lon_mode[k]
    (0 track vref, 1 hold the last drive torque, 2 brake to the deceleration axref, 3 drive
    torque axref in N m, open loop).
    """
    n_ctrl = steer_ol.shape[0]
    steps = int(round(CONTROL_DT / dt))
    half = steps // 2
    out = np.zeros((2 * n_ctrl + 1, N_OUT))
    x = x_init.copy()
    u = np.zeros(6)
    dx = np.zeros(N_STATE)
    diag = np.zeros(N_DIAG)
    work = np.zeros((5, N_STATE))
    esc_t = np.zeros(4)
    m = vp[_M]
    rw = vp[_RW]
    g = vp[_G]
    wb = vp[_L]
    steer_rate = dp[c.DP_STEER_RATE]
    i_near = 0
    v_int = 0.0
    ax_int = 0.0
    delta_cmd = x[S_DELTA]
    drive_hold = x[S_TDRIVE]
    status = STATUS_DONE
    row = 0
    esc_active = 0.0
    path_error = 0.0
    for k in range(n_ctrl):
        t = k * CONTROL_DT
        deriv(x, u, vp, tyre_f, tyre_r, mu, dx, diag)
        vx = x[S_VX]
        if lat_mode[k] == 1 or (path.shape[0] > 1 and lat_mode[k] == 2):
            i_near = c.nearest_index(path, closed, x[S_X], x[S_Y], i_near)
            path_error = c.lateral_error(path, i_near, x[S_X], x[S_Y])
        _record(out, row, t, x, diag, vp, esc_active, path_error)
        row += 1

        beta = math.atan2(x[S_VY], max(abs(vx), 0.1))
        if abs(beta) > dp[c.DP_BETA_ABORT]:
            status = STATUS_SPUN
            break
        if lat_mode[k] == 1 and abs(path_error) > dp[c.DP_E_ABORT]:
            status = STATUS_LEFT_PATH
            break
        if vx < dp[c.DP_V_STOP]:
            status = STATUS_STOPPED
            break

        # steering
        if lat_mode[k] == 0:
            target = steer_ol[k]
        elif lat_mode[k] == 1:
            target = steer_ol[k] + c.path_steer(
                path, closed, i_near, x[S_X], x[S_Y], x[S_PSI], vx, ds, wb, dp
            )
        else:
            target = delta_cmd
        step = steer_rate * CONTROL_DT
        target = min(max(target, delta_cmd - step), delta_cmd + step)
        delta_cmd = min(max(target, -vp[_STMAX]), vp[_STMAX])

        # longitudinal
        drive = 0.0
        brake_total = 0.0
        resist = c.resistance_force(vx, m, g, vp[_CDA] * vp[_RHO], vp[_FRR])
        if lon_mode[k] == 0:
            v_target = vref[k]
            if lat_mode[k] == 1 and path[i_near, c.PATH_V] > 0.0:
                # a speed profile along the path: look it up a little ahead to brake in time
                j = i_near + int(0.4 * abs(vx) / ds)
                j = j % path.shape[0] if closed else min(j, path.shape[0] - 1)
                v_target = path[j, c.PATH_V]
            err = v_target - vx
            v_int = min(max(v_int + err * CONTROL_DT, -3.0), 3.0)
            a_cmd = dp[c.DP_KP_V] * err + dp[c.DP_KI_V] * v_int
            force = m * a_cmd + resist
            if force >= 0.0:
                drive = force * rw
            else:
                brake_total = -force * rw
        elif lon_mode[k] == 1:
            drive = drive_hold
        elif lon_mode[k] == 3:
            drive = axref[k]  # open-loop drive torque, N m (negative: engine braking)
        elif lon_mode[k] == 2:
            err = axref[k] - diag[D_AX]
            ax_int = min(max(ax_int + err * CONTROL_DT, -2.0), 2.0)
            a_des = axref[k] + dp[c.DP_KP_AX] * err + dp[c.DP_KI_AX] * ax_int
            brake_total = max(0.0, (-m * a_des - resist) * rw)
        omega_rear = max(0.5 * (x[S_OMEGA + 2] + x[S_OMEGA + 3]), 1.0)
        drive = min(drive, vp[_TDMAX], vp[_PDMAX] / omega_rear)
        if lon_mode[k] == 0:
            drive_hold = drive

        esc_active = 0.0
        if esc_on:
            factor = esc_brake(vx, x[S_R], x[S_DELTA], g, ep, esc_t)
            if factor < 1.0:
                esc_active = 1.0
                drive *= factor
        else:
            esc_t[:] = 0.0
        u[0] = delta_cmd
        u[1] = drive
        for i in range(4):
            share = 0.5 * vp[_BIAS] if i < 2 else 0.5 * (1.0 - vp[_BIAS])
            limit = vp[_TBMAXF] if i < 2 else vp[_TBMAXR]
            u[2 + i] = min(share * brake_total + esc_t[i], limit)

        for s in range(steps):
            if s == half:
                deriv(x, u, vp, tyre_f, tyre_r, mu, dx, diag)
                _record(out, row, t + 0.5 * CONTROL_DT, x, diag, vp, esc_active, path_error)
                row += 1
            rk4_step(x, u, vp, tyre_f, tyre_r, mu, dt, work, diag)
    if status == STATUS_DONE:
        deriv(x, u, vp, tyre_f, tyre_r, mu, dx, diag)
        _record(out, row, n_ctrl * CONTROL_DT, x, diag, vp, esc_active, path_error)
        row += 1
    return out[:row], status
