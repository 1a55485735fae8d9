"""The batched Stevens & Lewis F-16: compiled kernels over a leading batch axis ``(N, ...)``.

Same physics as :mod:`pilotcore.aircraft.reference` (which reads like the book's Fortran), written for
speed: numba kernels, one aircraft per loop iteration, parallel over the batch for large N, compiled once
and cached on disk (``cache=True``) so a second process starts in well under a second.

Arrays: ``x`` is ``(N, 16)`` in :class:`StateIndex` order, ``u`` is ``(N, 4)`` in :class:`ControlIndex`
order (throttle 0-1, surface *commands* in degrees), ``p`` is ``(N, 23)`` in :class:`ParamIndex` order, so
every aircraft of a batch may carry its own design parameters (a CG or weight sweep is one batch).
All float64. Interpolation indexes with ``floor`` instead of the book's ``INT``/``SIGN`` pair: the same
piecewise-linear function (with the same linear extrapolation beyond the tables), different rounding only
(``tests/test_f16_batched.py`` checks both paths agree to 1e-12).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from pilotcore.aircraft import tables as tb
from pilotcore.aircraft.params import N_PARAMS, ParamIndex
from pilotcore.aircraft.state import N_CONTROLS, N_STATES, ControlIndex, StateIndex
from pilotcore.units import DEG_PER_RAD

FloatArray = npt.NDArray[np.float64]

# Module-level constants become compile-time constants of the kernels.
_DAMP = tb.DAMP_TABLE
_CX, _CZ, _CM = tb.CX_TABLE, tb.CZ_TABLE, tb.CM_TABLE
_CL, _CN = tb.CL_TABLE, tb.CN_TABLE
_DLDA, _DLDR, _DNDA, _DNDR = tb.DLDA_TABLE, tb.DLDR_TABLE, tb.DNDA_TABLE, tb.DNDR_TABLE
_IDLE, _MIL, _MAX = tb.IDLE_THRUST_TABLE, tb.MIL_THRUST_TABLE, tb.MAX_THRUST_TABLE
_RTOD = DEG_PER_RAD
_CZ_BOOK_DEG_PER_RAD = 57.3  # the book's rounded constant inside CZ (see reference.cz)

# Indices as plain ints so numba treats them as constants.
_VT, _AL, _BE = int(StateIndex.VT_FPS), int(StateIndex.ALPHA_RAD), int(StateIndex.BETA_RAD)
_PHI, _TH, _PSI = int(StateIndex.PHI_RAD), int(StateIndex.THETA_RAD), int(StateIndex.PSI_RAD)
_P, _Q, _R = int(StateIndex.P_RPS), int(StateIndex.Q_RPS), int(StateIndex.R_RPS)
_PN, _PE, _H, _POW = int(StateIndex.PN_FT), int(StateIndex.PE_FT), int(StateIndex.H_FT), int(StateIndex.POW_PCT)
_EL, _AI, _RU = int(StateIndex.ELEVATOR_DEG), int(StateIndex.AILERON_DEG), int(StateIndex.RUDDER_DEG)
_UT, _UE = int(ControlIndex.THROTTLE), int(ControlIndex.ELEVATOR_DEG)
_UA, _UR = int(ControlIndex.AILERON_DEG), int(ControlIndex.RUDDER_DEG)

_jit = numba.njit(cache=True, fastmath=False, error_model="numpy")
_jit_inline = numba.njit(cache=True, fastmath=False, error_model="numpy", inline="always")


@_jit_inline
def _cell(s: float, lo: int, hi: int) -> tuple[int, float]:
    """Lower breakpoint index (clamped to [lo, hi]) and fraction, for breakpoints at integers."""
    k = math.floor(s)
    k = min(max(k, lo), hi)
    return k, s - k


@_jit_inline
def _lerp_alpha(row: FloatArray, k: int, f: float) -> float:
    # k is the breakpoint index counted from alpha = -10 deg.
    return float(row[k] + f * (row[k + 1] - row[k]))


@_jit_inline
def _lerp2(table: FloatArray, k: int, fa: float, m: int, fb: float) -> float:
    v = _lerp_alpha(table[m], k, fa)
    w = _lerp_alpha(table[m + 1], k, fa)
    return v + fb * (w - v)


@_jit_inline
def _thrust_lerp(table: FloatArray, i: int, dh: float, m: int, dm: float) -> float:
    s = table[m, i] * (1.0 - dh) + table[m, i + 1] * dh
    t = table[m + 1, i] * (1.0 - dh) + table[m + 1, i + 1] * dh
    return float(s + (t - s) * dm)


@_jit_inline
def _rtau(dp: float) -> float:
    if dp <= 25.0:
        return 1.0
    if dp >= 50.0:
        return 0.1
    return 1.9 - 0.036 * dp


@_jit_inline
def _pdot(p3: float, p1: float) -> float:
    if p1 >= 50.0:
        if p3 >= 50.0:
            return 5.0 * (p1 - p3)
        return _rtau(60.0 - p3) * (60.0 - p3)
    if p3 >= 50.0:
        return 5.0 * (40.0 - p3)
    return _rtau(p1 - p3) * (p1 - p3)


@_jit_inline
def _tgear(throttle: float) -> float:
    return 64.94 * throttle if throttle <= 0.77 else 217.38 * throttle - 117.38


@_jit_inline
def _thrust(pow_pct: float, h_ft: float, mach: float) -> float:
    i, dh = _cell(0.0001 * h_ft, 0, 4)
    m, dm = _cell(5.0 * mach, 0, 4)
    tmil = _thrust_lerp(_MIL, i, dh, m, dm)
    if pow_pct < 50.0:
        tidl = _thrust_lerp(_IDLE, i, dh, m, dm)
        return tidl + (tmil - tidl) * pow_pct * 0.02
    tmax = _thrust_lerp(_MAX, i, dh, m, dm)
    return tmil + (tmax - tmil) * (pow_pct - 50.0) * 0.02


@_jit_inline
def _actuator_rate(position: float, command: float, limit: float, rate: float, bw: float) -> float:
    target = min(max(command, -limit), limit)
    return min(max(bw * (target - position), -rate), rate)


@_jit  # not inlined into the RK4 stages: ~5 % slower, but a cold compile takes 5 s instead of 70 s
def derivatives_row(x: FloatArray, u: FloatArray, p: FloatArray, xd: FloatArray) -> float:
    """State derivative of one aircraft into ``xd`` (16); returns the normal load factor ``nz`` (g).

    ``u`` holds the throttle and the surface *commands*; the aerodynamics see the actuator states.
    """
    vt, alpha_rad, beta_rad = x[_VT], x[_AL], x[_BE]
    phi, theta, psi = x[_PHI], x[_TH], x[_PSI]
    pr, qr_, rr = x[_P], x[_Q], x[_R]
    alt, pow_pct = x[_H], x[_POW]
    # The aerodynamics see each actuator's position times its effectiveness (1 in every design: exactly the
    # position; other values come from an airframe draw, :mod:`pilotcore.aircraft.airframes`).
    el = x[_EL] * p[ParamIndex.ELEVATOR_EFFECTIVENESS]
    ail = x[_AI] * p[ParamIndex.AILERON_EFFECTIVENESS]
    rdr = x[_RU] * p[ParamIndex.RUDDER_EFFECTIVENESS]
    thtl = min(max(u[_UT], 0.0), 1.0)
    alpha, beta = alpha_rad * _RTOD, beta_rad * _RTOD

    jx, jy = p[ParamIndex.JX_SLUGFT2], p[ParamIndex.JY_SLUGFT2]
    jz, jxz = p[ParamIndex.JZ_SLUGFT2], p[ParamIndex.JXZ_SLUGFT2]
    gd = p[ParamIndex.G_FPS2]
    mass = p[ParamIndex.WEIGHT_LBF] / gd
    s_ft2, b_ft, cbar = p[ParamIndex.WING_AREA_FT2], p[ParamIndex.SPAN_FT], p[ParamIndex.CBAR_FT]
    hx = p[ParamIndex.ENGINE_MOMENTUM_SLUGFT2PS]
    dxcg = p[ParamIndex.XCG_REF_CBAR] - p[ParamIndex.XCG_CBAR]

    # Air data computer (ADC) and engine.
    tfac = 1.0 - 0.703e-5 * alt
    temp_r = 390.0 if alt >= 35000.0 else 519.0 * tfac
    rho = 2.377e-3 * math.exp(4.14 * math.log(tfac))  # = tfac**4.14, ~5 % faster than pow here
    mach = vt / math.sqrt(1.4 * 1716.3 * temp_r)
    qbar = 0.5 * rho * vt * vt
    xd[_POW] = _pdot(pow_pct, _tgear(thtl))
    thrust = _thrust(pow_pct, alt, mach) * p[ParamIndex.THRUST_SCALE]

    # Table look-ups: alpha, elevator, |beta| and beta cells shared by all tables.
    k, fa = _cell(0.2 * alpha + 2.0, 0, 10)
    me, fe = _cell(el / 12.0 + 2.0, 0, 3)
    sgn = 1.0 if beta >= 0.0 else -1.0
    mb, fb = _cell(0.2 * abs(beta), 0, 5)
    ms, fs = _cell(0.1 * beta + 3.0, 0, 5)
    cxt = _lerp2(_CX, k, fa, me, fe)
    cmt = _lerp2(_CM, k, fa, me, fe)
    cyt = -0.02 * beta + 0.021 * (ail / 20.0) + 0.086 * (rdr / 30.0)
    czt = _lerp_alpha(_CZ, k, fa) * (1.0 - (beta / _CZ_BOOK_DEG_PER_RAD) ** 2) - 0.19 * (el / 25.0)
    dail, drdr = ail / 20.0, rdr / 30.0
    clt = (
        _lerp2(_CL, k, fa, mb, fb) * sgn
        + _lerp2(_DLDA, k, fa, ms, fs) * dail
        + _lerp2(_DLDR, k, fa, ms, fs) * drdr
    )
    cnt = (
        _lerp2(_CN, k, fa, mb, fb) * sgn
        + _lerp2(_DNDA, k, fa, ms, fs) * dail
        + _lerp2(_DNDR, k, fa, ms, fs) * drdr
    )

    # Damping derivatives.
    tvt = 0.5 / vt
    b2v = b_ft * tvt
    cq = cbar * qr_ * tvt
    cxt += cq * _lerp_alpha(_DAMP[0], k, fa)
    cyt += b2v * (_lerp_alpha(_DAMP[1], k, fa) * rr + _lerp_alpha(_DAMP[2], k, fa) * pr)
    czt += cq * _lerp_alpha(_DAMP[3], k, fa)
    clt += b2v * (_lerp_alpha(_DAMP[4], k, fa) * rr + _lerp_alpha(_DAMP[5], k, fa) * pr)
    cmt += cq * _lerp_alpha(_DAMP[6], k, fa) + czt * dxcg
    cnt += b2v * (_lerp_alpha(_DAMP[7], k, fa) * rr + _lerp_alpha(_DAMP[8], k, fa) * pr)
    cnt -= cyt * dxcg * cbar / b_ft

    # Force equations.
    cbta = math.cos(beta_rad)
    ub = vt * math.cos(alpha_rad) * cbta
    vb = vt * math.sin(beta_rad)
    wb = vt * math.sin(alpha_rad) * cbta
    sth, cth = math.sin(theta), math.cos(theta)
    sph, cph = math.sin(phi), math.cos(phi)
    spsi, cpsi = math.sin(psi), math.cos(psi)
    qs = qbar * s_ft2
    qsb = qs * b_ft
    rmqs = qs / mass
    gcth = gd * cth
    qsph = qr_ * sph
    ay = rmqs * cyt
    az = rmqs * czt
    udot = rr * vb - qr_ * wb - gd * sth + (qs * cxt + thrust) / mass
    vdot = pr * wb - rr * ub + gcth * sph + ay
    wdot = qr_ * ub - pr * vb + gcth * cph + az
    dum = ub * ub + wb * wb
    vtdot = (ub * udot + vb * vdot + wb * wdot) / vt
    xd[_VT] = vtdot
    xd[_AL] = (ub * wdot - wb * udot) / dum
    xd[_BE] = (vt * vdot - vb * vtdot) * cbta / dum

    # Kinematics.
    xd[_PHI] = pr + (sth / cth) * (qsph + rr * cph)
    xd[_TH] = qr_ * cph - rr * sph
    xd[_PSI] = (qsph + rr * cph) / cth

    # Moments with the engine gyroscopic term.
    xpq = jxz * (jx - jy + jz)
    gam = jx * jz - jxz * jxz
    xqr = jz * (jz - jy) + jxz * jxz
    zpq = (jx - jy) * jx + jxz * jxz
    roll, pitch, yaw = qsb * clt, qs * cbar * cmt, qsb * cnt
    pq, qrr, qhx = pr * qr_, qr_ * rr, qr_ * hx
    xd[_P] = (xpq * pq - xqr * qrr + jz * roll + jxz * (yaw + qhx)) / gam
    xd[_Q] = ((jz - jx) * pr * rr - jxz * (pr * pr - rr * rr) + pitch - rr * hx) / jy
    xd[_R] = (zpq * pq - xpq * qrr + jxz * roll + jx * (yaw + qhx)) / gam

    # Navigation.
    t1, t2, t3 = sph * cpsi, cph * sth, sph * spsi
    xd[_PN] = ub * (cth * cpsi) + vb * (t1 * sth - cph * spsi) + wb * (t2 * cpsi + t3)
    xd[_PE] = ub * (cth * spsi) + vb * (t3 * sth + cph * cpsi) + wb * (t2 * spsi - t1)
    xd[_H] = ub * sth - vb * (sph * cth) - wb * (cph * cth)

    # Actuators.
    bw = p[ParamIndex.ACTUATOR_BANDWIDTH_RPS]
    xd[_EL] = _actuator_rate(
        x[_EL], u[_UE], p[ParamIndex.ELEVATOR_LIMIT_DEG], p[ParamIndex.ELEVATOR_RATE_LIMIT_DPS], bw
    )
    xd[_AI] = _actuator_rate(
        x[_AI], u[_UA], p[ParamIndex.AILERON_LIMIT_DEG], p[ParamIndex.AILERON_RATE_LIMIT_DPS], bw
    )
    xd[_RU] = _actuator_rate(
        x[_RU], u[_UR], p[ParamIndex.RUDDER_LIMIT_DEG], p[ParamIndex.RUDDER_RATE_LIMIT_DPS], bw
    )
    return float(-az / gd)


@_jit_inline
def load_factor_row(x: FloatArray, p: FloatArray) -> float:
    """Normal load factor ``nz = -Z_aero / W`` (g) of one aircraft, as the book's output ``AN``.

    The same Z-force build-up as :func:`derivatives_row` (CZ table, elevator, pitch damping) without the
    rest of the model, so observing nz after a step costs a fraction of a derivative evaluation.
    """
    vt, alt = x[_VT], x[_H]
    alpha, beta = x[_AL] * _RTOD, x[_BE] * _RTOD
    tfac = 1.0 - 0.703e-5 * alt
    qbar = 0.5 * 2.377e-3 * math.exp(4.14 * math.log(tfac)) * vt * vt
    k, fa = _cell(0.2 * alpha + 2.0, 0, 10)
    el = x[_EL] * p[ParamIndex.ELEVATOR_EFFECTIVENESS]
    czt = _lerp_alpha(_CZ, k, fa) * (1.0 - (beta / _CZ_BOOK_DEG_PER_RAD) ** 2) - 0.19 * (el / 25.0)
    czt += p[ParamIndex.CBAR_FT] * x[_Q] * (0.5 / vt) * _lerp_alpha(_DAMP[3], k, fa)
    return float(-qbar * p[ParamIndex.WING_AREA_FT2] * czt / p[ParamIndex.WEIGHT_LBF])


@_jit_inline
def _rk4_row(x: FloatArray, u: FloatArray, p: FloatArray, dt: float, work: FloatArray) -> None:
    """One RK4 step of one aircraft in place; ``work`` rows 0-4 are scratch."""
    k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
    derivatives_row(x, u, p, k1)
    for j in range(N_STATES):
        tmp[j] = x[j] + 0.5 * dt * k1[j]
    derivatives_row(tmp, u, p, k2)
    for j in range(N_STATES):
        tmp[j] = x[j] + 0.5 * dt * k2[j]
    derivatives_row(tmp, u, p, k3)
    for j in range(N_STATES):
        tmp[j] = x[j] + dt * k3[j]
    derivatives_row(tmp, u, p, k4)
    for j in range(N_STATES):
        x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@_jit_inline
def _physical_command(u_norm: FloatArray, p: FloatArray, out: FloatArray) -> None:
    """Normalised command (throttle 0-1, surfaces -1..1) to throttle and surface degrees."""
    out[_UT] = min(max(u_norm[0], 0.0), 1.0)
    out[_UE] = min(max(u_norm[1], -1.0), 1.0) * p[ParamIndex.ELEVATOR_LIMIT_DEG]
    out[_UA] = min(max(u_norm[2], -1.0), 1.0) * p[ParamIndex.AILERON_LIMIT_DEG]
    out[_UR] = min(max(u_norm[3], -1.0), 1.0) * p[ParamIndex.RUDDER_LIMIT_DEG]


@_jit
def derivatives_batch(x: FloatArray, u: FloatArray, p: FloatArray, xd: FloatArray, nz: FloatArray) -> None:
    """Derivatives of N aircraft: ``xd[i], nz[i] = f(x[i], u[i], p[i])`` (u in physical units)."""
    for i in range(x.shape[0]):
        nz[i] = derivatives_row(x[i], u[i], p[i], xd[i])


def _make_stepper(parallel: bool):  # type: ignore[no-untyped-def]
    loop = numba.prange if parallel else range

    def step(
        x: FloatArray,
        u_norm: FloatArray,
        p: FloatArray,
        dt: float,
        n_steps: int,
        work: FloatArray,
        nz: FloatArray,
    ) -> None:
        for i in loop(x.shape[0]):
            u_phys = work[i, 5, :N_CONTROLS]
            _physical_command(u_norm[i], p[i], u_phys)
            for _ in range(n_steps):
                _rk4_row(x[i], u_phys, p[i], dt, work[i])
            nz[i] = load_factor_row(x[i], p[i])

    return numba.njit(cache=True, parallel=parallel, fastmath=False, error_model="numpy")(step)


step_serial = _make_stepper(parallel=False)
"""``step_serial(x, u_norm, p, dt, n_steps, work, nz)``: RK4 in place, one thread (small N)."""
step_parallel = _make_stepper(parallel=True)
"""Same as :data:`step_serial`, parallel over the batch (large N)."""

WORK_ROWS = 6
"""Scratch rows per aircraft for the steppers: k1..k4, a stage state, and the physical command."""
PARALLEL_MIN_BATCH = 64


def new_work(n: int) -> FloatArray:
    """Scratch array for :data:`step_serial` / :data:`step_parallel`."""
    return np.zeros((n, WORK_ROWS, N_STATES))


def params_matrix(vector: FloatArray, n: int) -> FloatArray:
    """Repeat one parameter vector for a batch of ``n`` aircraft (C-contiguous)."""
    if vector.shape != (N_PARAMS,):
        raise ValueError(f"parameter vector must have shape ({N_PARAMS},), got {vector.shape}")
    return np.repeat(vector[None, :], n, axis=0)
