"""Batched trim of the source F-16: steady wings-level flight, coordinated turns and pull-ups.

Stevens & Lewis section 3.6: the free variables are throttle, elevator, alpha, aileron, rudder and beta;
roll and pitch attitude follow from the turn-coordination constraint (eq. 3.6-5) and the rate-of-climb
constraint (eq. 3.6-3), body rates from the turn rate (or the pull-up rate), and the six equations are
``d/dt [vt, alpha, beta, p, q, r] = 0``. All N points are solved at once by a damped Gauss-Newton
(Levenberg-Marquardt) iteration whose Jacobian comes from one batched call of the compiled model.

A point that has no valid trim (below the stall speed, above the ceiling, a surface beyond its travel) is
returned with ``converged = False`` and a reason, never as a silently wrong state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft import f16, tables
from pilotcore.aircraft.params import N_PARAMS, AircraftParams, ParamIndex
from pilotcore.aircraft.state import N_CONTROLS, N_STATES, ControlIndex, StateIndex
from pilotcore.errors import ConfigError, TrimError
from pilotcore.units import DEG_PER_RAD, RAD_PER_DEG

FloatArray = npt.NDArray[np.float64]

# Free variables, in this order.
_THROTTLE, _ELEVATOR, _ALPHA, _AILERON, _RUDDER, _BETA = range(6)
_N_FREE = 6
_RESIDUAL_STATES = [
    StateIndex.VT_FPS,
    StateIndex.ALPHA_RAD,
    StateIndex.BETA_RAD,
    StateIndex.P_RPS,
    StateIndex.Q_RPS,
    StateIndex.R_RPS,
]
_STEP_SCALE = np.array([0.01, 0.1, 1e-3, 0.1, 0.1, 1e-3])
"""Size of the finite-difference step per free variable (throttle, deg, rad, deg, deg, rad) / 10."""
TRIM_TOLERANCE = 1e-9
"""Largest accepted residual: root-sum-square of the six trimmed derivatives (ft/s^2 and rad/s^2)."""
_MAX_ITERATIONS = 60


@dataclass(frozen=True)
class TrimResult:
    """N trims. ``states`` are full 16-column states; ``controls`` throttle and surfaces (deg)."""

    states: FloatArray
    """(N, 16) trimmed states in :class:`StateIndex` order."""
    controls: FloatArray
    """(N, 4) trim controls in :class:`ControlIndex` order: throttle (0 to 1), then the surfaces in deg."""
    converged: npt.NDArray[np.bool_]
    """(N,) True where the point has a valid trim (its reason is empty): within :data:`TRIM_TOLERANCE`, inside the
    aerodynamic and engine tables, throttle in [0, 1] and every surface inside its travel."""
    residual: FloatArray
    """(N,) root-sum-square of the six trimmed derivatives (ft/s^2 and rad/s^2) at the solution."""
    reasons: tuple[str, ...]
    """Empty string where converged, otherwise why the point cannot be trimmed."""
    params: FloatArray
    """The (N, N_PARAMS) parameter matrix the trims were computed with (its CG is the requested one)."""

    def __len__(self) -> int:
        return int(self.states.shape[0])

    def require_all(self) -> None:
        """Raise :class:`TrimError` naming every point that did not trim."""

        bad = [
            f"vt={self.states[i, StateIndex.VT_FPS]:g} ft/s h={self.states[i, StateIndex.H_FT]:g} ft: "
            f"{self.reasons[i]}"
            for i in np.flatnonzero(~self.converged)
        ]
        if bad:
            raise TrimError("cannot trim " + "; ".join(bad))

    def as_dict(self, i: int) -> dict[str, float | bool | str]:
        """One trim in the JSON shape of ``pilot trim --json``."""
        x, u = self.states[i], self.controls[i]
        out: dict[str, float | bool | str] = {
            "converged": bool(self.converged[i]),
            "throttle": float(u[ControlIndex.THROTTLE]),
            "elevator_deg": float(u[ControlIndex.ELEVATOR_DEG]),
            "aileron_deg": float(u[ControlIndex.AILERON_DEG]),
            "rudder_deg": float(u[ControlIndex.RUDDER_DEG]),
        }
        for name in ("alpha_rad", "beta_rad", "phi_rad", "theta_rad", "p_rps", "q_rps", "r_rps"):
            out[name] = float(x[StateIndex[name.upper()]])
        out["vt_fps"] = float(x[StateIndex.VT_FPS])
        out["h_ft"] = float(x[StateIndex.H_FT])
        out["pow_pct"] = float(x[StateIndex.POW_PCT])
        out["residual"] = float(self.residual[i])
        out["reason"] = self.reasons[i]
        return out


def _broadcast(n: int, value: float | npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ConfigError(f"{name}: expected a scalar or {n} values, got shape {arr.shape}")
    return arr


def coordinated_turn_phi(
    alpha: FloatArray, beta: FloatArray, vt: FloatArray, turn_rate: FloatArray, gamma: FloatArray, g: float
) -> FloatArray:
    """Bank angle of a coordinated turn, Stevens & Lewis eq. (3.6-5)."""
    gg = turn_rate * vt / g
    a = 1.0 - gg * np.tan(alpha) * np.sin(beta)
    b = np.sin(gamma) / np.cos(beta)
    c = 1.0 + gg**2 * np.cos(beta) ** 2
    num = (a - b**2) + b * np.tan(alpha) * np.sqrt(c * (1.0 - b**2) + gg**2 * np.sin(beta) ** 2)
    den = a**2 - b**2 * (1.0 + c * np.tan(alpha) ** 2)
    return np.arctan(gg * np.cos(beta) / np.cos(alpha) * num / den)  # type: ignore[no-any-return]


def rate_of_climb_theta(alpha: FloatArray, beta: FloatArray, phi: FloatArray, gamma: FloatArray) -> FloatArray:
    """Pitch attitude for flight-path angle ``gamma``, Stevens & Lewis eq. (3.6-3)."""
    a = np.cos(alpha) * np.cos(beta)
    b = np.sin(phi) * np.sin(beta) + np.cos(phi) * np.sin(alpha) * np.cos(beta)
    sg = np.sin(gamma)
    return np.arctan((a * b + sg * np.sqrt(a**2 - sg**2 + b**2)) / (a**2 - sg**2))  # type: ignore[no-any-return]


def _tgear(throttle: FloatArray) -> FloatArray:
    return np.where(throttle <= 0.77, 64.94 * throttle, 217.38 * throttle - 117.38)


@dataclass(frozen=True)
class _Condition:
    vt: FloatArray
    """(N,) true airspeed to trim at, ft/s."""
    h: FloatArray
    """(N,) altitude, ft."""
    turn_rate: FloatArray
    """(N,) heading rate of a coordinated turn, rad/s (0: wings level)."""
    pull_up_rate: FloatArray
    """(N,) pitch rate of a wings-level pull-up, rad/s (used where the turn rate is 0)."""
    gamma: FloatArray
    """(N,) flight-path angle, rad (0: level)."""
    g: float
    """Gravitational acceleration of the aircraft's parameters, ft/s^2."""

    def subset(self, idx: npt.NDArray[np.intp]) -> _Condition:
        return _Condition(self.vt[idx], self.h[idx], self.turn_rate[idx], self.pull_up_rate[idx],
                          self.gamma[idx], self.g)

    def repeat(self, k: int) -> _Condition:
        """Each point ``k`` times in a row (for the finite-difference batch)."""
        return self.subset(np.repeat(np.arange(self.vt.size), k))


def _states_from_free(z: FloatArray, cond: _Condition) -> FloatArray:
    """Full states from the free variables and the constraints (turn coordination, rate of climb)."""
    alpha, beta = z[:, _ALPHA], z[:, _BETA]
    turning = cond.turn_rate != 0.0
    phi = np.where(turning, coordinated_turn_phi(alpha, beta, cond.vt, cond.turn_rate, cond.gamma, cond.g), 0.0)
    theta = rate_of_climb_theta(alpha, beta, phi, cond.gamma)
    x = np.zeros((z.shape[0], N_STATES))
    x[:, StateIndex.VT_FPS] = cond.vt
    x[:, StateIndex.ALPHA_RAD] = alpha
    x[:, StateIndex.BETA_RAD] = beta
    x[:, StateIndex.PHI_RAD] = phi
    x[:, StateIndex.THETA_RAD] = theta
    x[:, StateIndex.P_RPS] = -cond.turn_rate * np.sin(theta)
    x[:, StateIndex.Q_RPS] = cond.turn_rate * np.cos(theta) * np.sin(phi) + cond.pull_up_rate
    x[:, StateIndex.R_RPS] = cond.turn_rate * np.cos(theta) * np.cos(phi)
    x[:, StateIndex.H_FT] = cond.h
    x[:, StateIndex.POW_PCT] = _tgear(z[:, _THROTTLE])
    x[:, StateIndex.ELEVATOR_DEG] = z[:, _ELEVATOR]
    x[:, StateIndex.AILERON_DEG] = z[:, _AILERON]
    x[:, StateIndex.RUDDER_DEG] = z[:, _RUDDER]
    return x


def _controls_from_free(z: FloatArray) -> FloatArray:
    u = np.empty((z.shape[0], N_CONTROLS))
    u[:, ControlIndex.THROTTLE] = z[:, _THROTTLE]
    u[:, ControlIndex.ELEVATOR_DEG] = z[:, _ELEVATOR]
    u[:, ControlIndex.AILERON_DEG] = z[:, _AILERON]
    u[:, ControlIndex.RUDDER_DEG] = z[:, _RUDDER]
    return u


def _residuals(z: FloatArray, cond: _Condition, p: FloatArray) -> FloatArray:
    x = _states_from_free(z, cond)
    u = _controls_from_free(z)
    xd = np.empty_like(x)
    nz = np.empty(x.shape[0])
    f16.derivatives_batch(x, u, p, xd, nz)
    return xd[:, _RESIDUAL_STATES]


def _jacobian(z: FloatArray, cond: _Condition, p: FloatArray) -> FloatArray:
    """Central-difference Jacobian (N, 6, 6) from one batched evaluation of 12 N points."""
    n = z.shape[0]
    steps = np.eye(_N_FREE) * _STEP_SCALE * 1e-2
    zz = np.concatenate([z[:, None, :] + steps[None], z[:, None, :] - steps[None]], axis=1)
    r = _residuals(zz.reshape(-1, _N_FREE), cond.repeat(2 * _N_FREE), np.repeat(p, 2 * _N_FREE, axis=0))
    r = r.reshape(n, 2 * _N_FREE, _N_FREE)
    return np.transpose((r[:, :_N_FREE] - r[:, _N_FREE:]) / (2.0 * steps.diagonal())[None, :, None], (0, 2, 1))


def _initial_guess(cond: _Condition, p: FloatArray, alpha_shift_rad: float) -> FloatArray:
    """Alpha from the CZ table at the needed load factor; small throttle and elevator."""
    tfac = 1.0 - 0.703e-5 * cond.h
    qbar = 0.5 * 2.377e-3 * tfac**4.14 * cond.vt**2
    load = np.sqrt(1.0 + (cond.turn_rate * cond.vt / cond.g) ** 2)
    cl_needed = load * p[:, ParamIndex.WEIGHT_LBF] / (qbar * p[:, ParamIndex.WING_AREA_FT2])
    alpha_bp = tables.ALPHA_FIRST_DEG + tables.ALPHA_STEP_DEG * np.arange(tables.CZ_TABLE.size)
    rising = slice(0, 10)  # -CZ rises monotonically up to alpha = 35 deg
    alpha0 = np.interp(cl_needed, -tables.CZ_TABLE[rising], alpha_bp[rising]) * RAD_PER_DEG
    z = np.zeros((cond.vt.size, _N_FREE))
    z[:, _THROTTLE] = 0.3
    z[:, _ELEVATOR] = -1.0
    z[:, _ALPHA] = alpha0 + alpha_shift_rad
    return z


def _solve(z: FloatArray, cond: _Condition, p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Levenberg-Marquardt on all points at once; returns (free variables, residual norm)."""
    r = _residuals(z, cond, p)
    cost = np.einsum("ij,ij->i", r, r)
    mu = np.full(z.shape[0], 1e-3)
    for _ in range(_MAX_ITERATIONS):
        active = cost > TRIM_TOLERANCE**2 * 1e-4
        if not active.any():
            break
        idx = np.flatnonzero(active)
        sub = cond.subset(idx)
        jac = _jacobian(z[idx], sub, p[idx])
        jtj = np.einsum("nki,nkj->nij", jac, jac)
        jtr = np.einsum("nki,nk->ni", jac, r[idx])
        diagonal = np.maximum(jtj.diagonal(axis1=1, axis2=2), 1e-12)
        damping = mu[idx, None, None] * (np.eye(_N_FREE) * diagonal[:, None, :])  # Marquardt scaling
        with np.errstate(all="ignore"):
            step = -np.linalg.solve(jtj + damping, jtr[..., None])[..., 0]
        z_new = z[idx] + np.nan_to_num(step)
        r_new = _residuals(z_new, sub, p[idx])
        cost_new = np.einsum("ij,ij->i", r_new, r_new)
        better = np.isfinite(cost_new) & (cost_new < cost[idx])
        accept = idx[better]
        z[accept], r[accept], cost[accept] = z_new[better], r_new[better], cost_new[better]
        mu[accept] = np.maximum(mu[accept] * 0.2, 1e-12)
        mu[idx[~better]] *= 10.0
    return z, np.sqrt(cost)


_ENGINE_TABLE_TOP_FT = 50_000.0
_ENGINE_TABLE_MAX_MACH = 1.0


def _mach(vt_fps: float, h_ft: float) -> float:
    temp_r = 390.0 if h_ft >= 35000.0 else 519.0 * (1.0 - 0.703e-5 * h_ft)
    return float(vt_fps / np.sqrt(1.4 * 1716.3 * temp_r))


def _reason(z: npt.NDArray[np.float64], residual: float, p: FloatArray, vt_fps: float, h_ft: float) -> str:
    alpha_deg = z[_ALPHA] * DEG_PER_RAD
    if h_ft > _ENGINE_TABLE_TOP_FT:
        return f"altitude {h_ft:g} ft is above the engine tables ({_ENGINE_TABLE_TOP_FT:g} ft)"
    if _mach(vt_fps, h_ft) > _ENGINE_TABLE_MAX_MACH:
        return f"Mach {_mach(vt_fps, h_ft):.2f} is beyond the engine tables (Mach 0 to 1)"
    if not np.isfinite(residual) or residual > TRIM_TOLERANCE:
        return f"did not converge (residual {residual:.2e})"
    if alpha_deg > tables.ALPHA_LAST_DEG or alpha_deg < tables.ALPHA_FIRST_DEG:
        return f"alpha {alpha_deg:.1f} deg is outside the aerodynamic tables (below the stall speed)"
    if z[_THROTTLE] > 1.0:
        return f"needs throttle {z[_THROTTLE]:.3f} > 1: not enough thrust (above the ceiling or too fast)"
    if z[_THROTTLE] < 0.0:
        return f"needs throttle {z[_THROTTLE]:.3f} < 0: too much thrust at idle"
    limits = {
        "elevator": (z[_ELEVATOR], p[ParamIndex.ELEVATOR_LIMIT_DEG]),
        "aileron": (z[_AILERON], p[ParamIndex.AILERON_LIMIT_DEG]),
        "rudder": (z[_RUDDER], p[ParamIndex.RUDDER_LIMIT_DEG]),
    }
    for name, (value, limit) in limits.items():
        if abs(value) > limit:
            return f"needs {name} {value:.2f} deg beyond its limit of {limit:g} deg"
    return ""


def trim(
    params: AircraftParams,
    vt_fps: npt.ArrayLike,
    h_ft: npt.ArrayLike,
    *,
    matrix: FloatArray | None = None,
    xcg_cbar: npt.ArrayLike | None = None,
    turn_rate_rps: npt.ArrayLike = 0.0,
    pull_up_rate_rps: npt.ArrayLike = 0.0,
    gamma_rad: npt.ArrayLike = 0.0,
) -> TrimResult:
    """Trim N points of the source aircraft at once.

    :param params: design parameters; ``xcg_cbar`` (scalar or per point) overrides its CG.
    :param matrix: each point's own parameter row (N, N_PARAMS) instead of ``params`` (a drawn airframe,
        :mod:`pilotcore.aircraft.airframes`).
    :param vt_fps: true airspeed, scalar or N values; ``h_ft`` likewise.
    :param turn_rate_rps: heading rate of a coordinated turn (0: wings level).
    :param pull_up_rate_rps: pitch rate of a wings-level pull-up (used when the turn rate is 0).
    :param gamma_rad: flight-path angle (0: level).
    """
    inputs = (vt_fps, h_ft, turn_rate_rps, pull_up_rate_rps, gamma_rad, 0.0 if xcg_cbar is None else xcg_cbar)
    n = int(np.broadcast(*(np.atleast_1d(v) for v in inputs)).size)
    cond = _Condition(
        _broadcast(n, vt_fps, "vt_fps"),
        _broadcast(n, h_ft, "h_ft"),
        _broadcast(n, turn_rate_rps, "turn_rate_rps"),
        _broadcast(n, pull_up_rate_rps, "pull_up_rate_rps"),
        _broadcast(n, gamma_rad, "gamma_rad"),
        params.g_fps2,
    )
    if np.any(cond.vt <= 0.0) or not np.all(np.isfinite(cond.vt)):
        raise ConfigError("vt_fps: every airspeed must be a finite number > 0")
    if not np.all(np.isfinite(cond.h)):
        raise ConfigError("h_ft: every altitude must be finite")
    if matrix is None:
        p = f16.params_matrix(params.as_vector(), n)
    elif matrix.shape != (n, N_PARAMS):
        raise ValueError(f"matrix: expected shape ({n}, {N_PARAMS}), got {matrix.shape}")
    else:
        p = np.array(matrix, dtype=np.float64)
    if xcg_cbar is not None:
        xcg = _broadcast(n, xcg_cbar, "xcg_cbar")
        if np.any((xcg <= 0.0) | (xcg >= 1.0)):
            raise ConfigError("xcg_cbar: must lie on the chord (0 < xcg < 1)")
        p[:, ParamIndex.XCG_CBAR] = xcg
    z = _initial_guess(cond, p, 0.0)
    residual = np.full(n, np.inf)
    for shift_deg in (0.0, 5.0, -3.0, 12.0):
        todo = np.flatnonzero(~(residual < TRIM_TOLERANCE))
        if todo.size == 0:
            break
        sub = cond.subset(todo)
        z_try, res_try = _solve(_initial_guess(sub, p[todo], shift_deg * RAD_PER_DEG), sub, p[todo])
        better = res_try < residual[todo]
        z[todo[better]], residual[todo[better]] = z_try[better], res_try[better]
    reasons = tuple(_reason(z[i], float(residual[i]), p[i], cond.vt[i], cond.h[i]) for i in range(n))
    return TrimResult(
        states=_states_from_free(z, cond),
        controls=_controls_from_free(z),
        converged=np.array([not r for r in reasons], dtype=bool),
        residual=residual,
        reasons=reasons,
        params=p,
    )
