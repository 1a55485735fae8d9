"""Plain scalar reference of the Stevens & Lewis F-16: the book's Fortran routines, one function each.

This is the slow path kept for checking the compiled batched kernel (``f16.py``) and for reading: each
function mirrors a routine of Appendix A (ADC, TGEAR, PDOT, RTAU, THRUST, DAMP, CX, CY, CZ, CM, CL, CN,
DLDA, DLDR, DNDA, DNDR and F), including the book's interpolation with ``INT`` and ``SIGN``. Angles inside
the table routines are in degrees, as in the book. Pure Python floats only; no NumPy in the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pilotcore.aircraft import tables
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.state import N_BOOK_STATES, N_STATES, ControlIndex, StateIndex
from pilotcore.units import DEG_PER_RAD

# The book's CZ routine converts sideslip with this rounded constant: CZ * (1 - (beta_deg / 57.3)^2).
_CZ_BOOK_DEG_PER_RAD = 57.3

# The tables as nested lists of Python floats, so the arithmetic below never touches NumPy.
_CL_TABLE = tables.CL_TABLE.tolist()
_CM_TABLE = tables.CM_TABLE.tolist()
_CN_TABLE = tables.CN_TABLE.tolist()
_CX_TABLE = tables.CX_TABLE.tolist()
_CZ_TABLE = tables.CZ_TABLE.tolist()
_DAMP_TABLE = tables.DAMP_TABLE.tolist()
_DLDA_TABLE = tables.DLDA_TABLE.tolist()
_DLDR_TABLE = tables.DLDR_TABLE.tolist()
_DNDA_TABLE = tables.DNDA_TABLE.tolist()
_DNDR_TABLE = tables.DNDR_TABLE.tolist()
_IDLE_THRUST_TABLE = tables.IDLE_THRUST_TABLE.tolist()
_MAX_THRUST_TABLE = tables.MAX_THRUST_TABLE.tolist()
_MIL_THRUST_TABLE = tables.MIL_THRUST_TABLE.tolist()


def _fortran_int(x: float) -> int:
    """Fortran ``INT``: truncation toward zero."""
    return int(x)


def _sign(a: float, b: float) -> float:
    """Fortran ``SIGN(a, b)``: |a| with the sign of b (b = 0 counts as positive)."""
    return abs(a) if b >= 0.0 else -abs(a)


def _alpha_cell(alpha_deg: float) -> tuple[int, int, float]:
    """Breakpoint pair and fraction for alpha, as every table routine of the book computes them."""
    s = 0.2 * alpha_deg
    k = _fortran_int(s)
    k = max(-1, min(8, k))
    da = s - k
    return k, k + _fortran_int(_sign(1.1, da)), da


def _lookup_alpha(row: Sequence[float], k: int, kl: int, da: float) -> float:
    # Book arrays start at alpha index -2 (alpha = -10 deg).
    a_k, a_l = row[k + 2], row[kl + 2]
    return a_k + abs(da) * (a_l - a_k)


def _bilinear(
    table: Sequence[Sequence[float]], alpha_deg: float, s: float, lo: int, hi: int, offset: int
) -> float:
    """The book's 2-D interpolation; ``s`` is the scaled second variable, clamped to [lo, hi]."""
    k, kl, da = _alpha_cell(alpha_deg)
    m = _fortran_int(s)
    m = max(lo, min(hi, m))
    de = s - m
    n = m + _fortran_int(_sign(1.1, de))
    v = _lookup_alpha(table[m + offset], k, kl, da)
    w = _lookup_alpha(table[n + offset], k, kl, da)
    return v + (w - v) * abs(de)


def adc(vt_fps: float, h_ft: float) -> tuple[float, float]:
    """Air data computer: (Mach, dynamic pressure in lbf/ft^2), book routine ADC."""
    r0 = 2.377e-3
    tfac = 1.0 - 0.703e-5 * h_ft
    temp_r = 390.0 if h_ft >= 35000.0 else 519.0 * tfac
    rho = r0 * tfac**4.14
    mach = vt_fps / math.sqrt(1.4 * 1716.3 * temp_r)
    qbar = 0.5 * rho * vt_fps * vt_fps
    return mach, qbar


def tgear(throttle: float) -> float:
    """Throttle gearing: commanded power level in percent, book routine TGEAR."""
    return 64.94 * throttle if throttle <= 0.77 else 217.38 * throttle - 117.38


def rtau(dp: float) -> float:
    """Reciprocal time constant of the engine power lag, book routine RTAU."""
    if dp <= 25.0:
        return 1.0
    if dp >= 50.0:
        return 0.1
    return 1.9 - 0.036 * dp


def pdot(p3: float, p1: float) -> float:
    """Rate of change of power (percent/s) from actual ``p3`` to commanded ``p1``, routine PDOT."""
    if p1 >= 50.0:
        if p3 >= 50.0:
            t, p2 = 5.0, p1
        else:
            p2 = 60.0
            t = rtau(p2 - p3)
    elif p3 >= 50.0:
        t, p2 = 5.0, 40.0
    else:
        p2 = p1
        t = rtau(p2 - p3)
    return t * (p2 - p3)


def _thrust_table(table: Sequence[Sequence[float]], i: int, m: int, dh: float, dm: float) -> float:
    s = table[m][i] * (1.0 - dh) + table[m][i + 1] * dh
    t = table[m + 1][i] * (1.0 - dh) + table[m + 1][i + 1] * dh
    return s + (t - s) * dm


def thrust(pow_pct: float, h_ft: float, mach: float) -> float:
    """Engine thrust (lbf) from power level, altitude and Mach, book routine THRUST."""
    h = 0.0001 * h_ft
    i = min(_fortran_int(h), 4)
    dh = h - i
    rm = 5.0 * mach
    m = min(_fortran_int(rm), 4)
    dm = rm - m
    tmil = _thrust_table(_MIL_THRUST_TABLE, i, m, dh, dm)
    if pow_pct < 50.0:
        tidl = _thrust_table(_IDLE_THRUST_TABLE, i, m, dh, dm)
        return tidl + (tmil - tidl) * pow_pct * 0.02
    tmax = _thrust_table(_MAX_THRUST_TABLE, i, m, dh, dm)
    return tmil + (tmax - tmil) * (pow_pct - 50.0) * 0.02


def damp(alpha_deg: float) -> list[float]:
    """The nine damping coefficients at ``alpha_deg``, book routine DAMP."""
    k, kl, da = _alpha_cell(alpha_deg)
    return [_lookup_alpha(row, k, kl, da) for row in _DAMP_TABLE]


def cx(alpha_deg: float, elevator_deg: float) -> float:
    return _bilinear(_CX_TABLE, alpha_deg, elevator_deg / 12.0, -1, 1, 2)


def cm(alpha_deg: float, elevator_deg: float) -> float:
    return _bilinear(_CM_TABLE, alpha_deg, elevator_deg / 12.0, -1, 1, 2)


def cy(beta_deg: float, aileron_deg: float, rudder_deg: float) -> float:
    return -0.02 * beta_deg + 0.021 * (aileron_deg / 20.0) + 0.086 * (rudder_deg / 30.0)


def cz(alpha_deg: float, beta_deg: float, elevator_deg: float) -> float:
    k, kl, da = _alpha_cell(alpha_deg)
    s = _lookup_alpha(_CZ_TABLE, k, kl, da)
    return s * (1.0 - (beta_deg / _CZ_BOOK_DEG_PER_RAD) ** 2) - 0.19 * (elevator_deg / 25.0)


def _odd_in_beta(table: Sequence[Sequence[float]], alpha_deg: float, beta_deg: float) -> float:
    """CL and CN: tabulated over |beta| 0..30 deg with the special low-|beta| index of the book."""
    k, kl, da = _alpha_cell(alpha_deg)
    s = 0.2 * abs(beta_deg)
    m = _fortran_int(s)
    m = 1 if m == 0 else min(m, 5)
    db = s - m
    n = m + _fortran_int(_sign(1.1, db))
    v = _lookup_alpha(table[m], k, kl, da)
    w = _lookup_alpha(table[n], k, kl, da)
    return (v + (w - v) * abs(db)) * _sign(1.0, beta_deg)


def cl(alpha_deg: float, beta_deg: float) -> float:
    return _odd_in_beta(_CL_TABLE, alpha_deg, beta_deg)


def cn(alpha_deg: float, beta_deg: float) -> float:
    return _odd_in_beta(_CN_TABLE, alpha_deg, beta_deg)


def _beta_table(table: Sequence[Sequence[float]], alpha_deg: float, beta_deg: float) -> float:
    return _bilinear(table, alpha_deg, 0.1 * beta_deg, -2, 2, 3)


def dlda(alpha_deg: float, beta_deg: float) -> float:
    return _beta_table(_DLDA_TABLE, alpha_deg, beta_deg)


def dldr(alpha_deg: float, beta_deg: float) -> float:
    return _beta_table(_DLDR_TABLE, alpha_deg, beta_deg)


def dnda(alpha_deg: float, beta_deg: float) -> float:
    return _beta_table(_DNDA_TABLE, alpha_deg, beta_deg)


def dndr(alpha_deg: float, beta_deg: float) -> float:
    return _beta_table(_DNDR_TABLE, alpha_deg, beta_deg)


def book_derivatives(
    x: Sequence[float], u: Sequence[float], params: AircraftParams
) -> tuple[list[float], float]:
    """The book's subroutine F: 13-state derivative and normal load factor ``an`` (g).

    ``x`` is the book state (first 13 entries of :class:`StateIndex`); ``u`` is
    ``[throttle, elevator_deg, aileron_deg, rudder_deg]`` (surface positions).
    """
    jx, jy, jz, jxz = params.jx_slugft2, params.jy_slugft2, params.jz_slugft2, params.jxz_slugft2
    xpq = jxz * (jx - jy + jz)
    gam = jx * jz - jxz * jxz
    xqr = jz * (jz - jy) + jxz * jxz
    zpq = (jx - jy) * jx + jxz * jxz
    ypr = jz - jx
    mass, gd = params.mass_slug, params.g_fps2
    s_ft2, b_ft, cbar = params.wing_area_ft2, params.span_ft, params.cbar_ft
    hx = params.engine_momentum_slugft2ps
    vt, alpha_rad, beta_rad = x[StateIndex.VT_FPS], x[StateIndex.ALPHA_RAD], x[StateIndex.BETA_RAD]
    phi, theta, psi = x[StateIndex.PHI_RAD], x[StateIndex.THETA_RAD], x[StateIndex.PSI_RAD]
    p, q, r = x[StateIndex.P_RPS], x[StateIndex.Q_RPS], x[StateIndex.R_RPS]
    alt, pow_pct = x[StateIndex.H_FT], x[StateIndex.POW_PCT]
    thtl, el = u[ControlIndex.THROTTLE], u[ControlIndex.ELEVATOR_DEG]
    ail, rdr = u[ControlIndex.AILERON_DEG], u[ControlIndex.RUDDER_DEG]
    alpha, beta = alpha_rad * DEG_PER_RAD, beta_rad * DEG_PER_RAD
    xd = [0.0] * N_BOOK_STATES

    # Air data computer and engine model.
    mach, qbar = adc(vt, alt)
    xd[StateIndex.POW_PCT] = pdot(pow_pct, tgear(thtl))
    t = thrust(pow_pct, alt, mach) * params.thrust_scale

    # Look-up tables and component build-up.
    cxt = cx(alpha, el)
    cyt = cy(beta, ail, rdr)
    czt = cz(alpha, beta, el)
    dail, drdr = ail / 20.0, rdr / 30.0
    clt = cl(alpha, beta) + dlda(alpha, beta) * dail + dldr(alpha, beta) * drdr
    cmt = cm(alpha, el)
    cnt = cn(alpha, beta) + dnda(alpha, beta) * dail + dndr(alpha, beta) * drdr

    # Damping derivatives.
    tvt = 0.5 / vt
    b2v = b_ft * tvt
    cq = cbar * q * tvt
    d = damp(alpha)
    cxt += cq * d[0]
    cyt += b2v * (d[1] * r + d[2] * p)
    czt += cq * d[3]
    clt += b2v * (d[4] * r + d[5] * p)
    dxcg = params.xcg_ref_cbar - params.xcg_cbar
    cmt += cq * d[6] + czt * dxcg
    cnt += b2v * (d[7] * r + d[8] * p) - cyt * dxcg * cbar / b_ft

    # Force equations (body axes).
    cbta = math.cos(beta_rad)
    u_b = vt * math.cos(alpha_rad) * cbta
    v_b = vt * math.sin(beta_rad)
    w_b = vt * math.sin(alpha_rad) * cbta
    sth, cth = math.sin(theta), math.cos(theta)
    sph, cph = math.sin(phi), math.cos(phi)
    spsi, cpsi = math.sin(psi), math.cos(psi)
    qs = qbar * s_ft2
    qsb = qs * b_ft
    rmqs = qs / mass
    gcth = gd * cth
    qsph = q * sph
    ay = rmqs * cyt
    az = rmqs * czt
    udot = r * v_b - q * w_b - gd * sth + (qs * cxt + t) / mass
    vdot = p * w_b - r * u_b + gcth * sph + ay
    wdot = q * u_b - p * v_b + gcth * cph + az
    dum = u_b * u_b + w_b * w_b
    xd[StateIndex.VT_FPS] = (u_b * udot + v_b * vdot + w_b * wdot) / vt
    xd[StateIndex.ALPHA_RAD] = (u_b * wdot - w_b * udot) / dum
    xd[StateIndex.BETA_RAD] = (vt * vdot - v_b * xd[StateIndex.VT_FPS]) * cbta / dum

    # Kinematics.
    xd[StateIndex.PHI_RAD] = p + (sth / cth) * (qsph + r * cph)
    xd[StateIndex.THETA_RAD] = q * cph - r * sph
    xd[StateIndex.PSI_RAD] = (qsph + r * cph) / cth

    # Moments, with the engine's gyroscopic term HX.
    roll, pitch, yaw = qsb * clt, qs * cbar * cmt, qsb * cnt
    pq, qr, qhx = p * q, q * r, q * hx
    xd[StateIndex.P_RPS] = (xpq * pq - xqr * qr + jz * roll + jxz * (yaw + qhx)) / gam
    xd[StateIndex.Q_RPS] = (ypr * p * r - jxz * (p * p - r * r) + pitch - r * hx) / jy
    xd[StateIndex.R_RPS] = (zpq * pq - xpq * qr + jxz * roll + jx * (yaw + qhx)) / gam

    # Navigation.
    t1, t2, t3 = sph * cpsi, cph * sth, sph * spsi
    s1, s2 = cth * cpsi, cth * spsi
    s3 = t1 * sth - cph * spsi
    s4 = t3 * sth + cph * cpsi
    s5 = sph * cth
    s6 = t2 * cpsi + t3
    s7 = t2 * spsi - t1
    s8 = cph * cth
    xd[StateIndex.PN_FT] = u_b * s1 + v_b * s3 + w_b * s6
    xd[StateIndex.PE_FT] = u_b * s2 + v_b * s4 + w_b * s7
    xd[StateIndex.H_FT] = u_b * sth - v_b * s5 - w_b * s8
    return xd, -az / gd


def _actuator_rate(position: float, command: float, limit: float, rate_limit: float, bw: float) -> float:
    """First-order actuator: command clipped to the travel, rate clipped to the rate limit."""
    target = min(max(command, -limit), limit)
    return min(max(bw * (target - position), -rate_limit), rate_limit)


def derivatives(
    x: Sequence[float], command: Sequence[float], params: AircraftParams
) -> tuple[list[float], float]:
    """16-state derivative: the book's model flown through first-order surface actuators.

    ``command`` is ``[throttle, elevator_deg, aileron_deg, rudder_deg]`` as commanded; the surfaces move
    toward it at ``actuator_bandwidth_rps`` within their travel and rate limits.
    """
    surfaces = (x[StateIndex.ELEVATOR_DEG], x[StateIndex.AILERON_DEG], x[StateIndex.RUDDER_DEG])
    throttle = min(max(command[ControlIndex.THROTTLE], 0.0), 1.0)
    xd, an = book_derivatives(x[:N_BOOK_STATES], (throttle, *surfaces), params)
    limits = (params.elevator_limit_deg, params.aileron_limit_deg, params.rudder_limit_deg)
    rates = (params.elevator_rate_limit_dps, params.aileron_rate_limit_dps, params.rudder_rate_limit_dps)
    for position, cmd, limit, rate in zip(surfaces, command[1:], limits, rates, strict=True):
        xd.append(_actuator_rate(position, cmd, limit, rate, params.actuator_bandwidth_rps))
    assert len(xd) == N_STATES
    return xd, an


def rk4_step(
    x: Sequence[float], command: Sequence[float], params: AircraftParams, dt_s: float
) -> list[float]:
    """One classical fixed-step Runge-Kutta step of :func:`derivatives` with the command held."""

    def f(state: Sequence[float]) -> list[float]:
        return derivatives(state, command, params)[0]

    k1 = f(x)
    k2 = f([xi + 0.5 * dt_s * ki for xi, ki in zip(x, k1, strict=True)])
    k3 = f([xi + 0.5 * dt_s * ki for xi, ki in zip(x, k2, strict=True)])
    k4 = f([xi + dt_s * ki for xi, ki in zip(x, k3, strict=True)])
    return [
        xi + dt_s / 6.0 * (a + 2.0 * b + 2.0 * c + e)
        for xi, a, b, c, e in zip(x, k1, k2, k3, k4, strict=True)
    ]
