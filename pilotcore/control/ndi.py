"""The NDI expert: nonlinear dynamic inversion of the body-rate dynamics of the source F-16, batched.

Body-rate dynamics are written as ``omega_dot = f(x) + G(x) delta`` with ``delta`` the elevator, aileron and
rudder positions (Stevens & Lewis section 5.x). ``G`` is the 3x3 control-effectiveness matrix of the model
itself, by central differences of the compiled derivative (one batched call of 7 N states per control step),
so the inversion holds wherever the tables are locally linear in the surfaces. The commanded angular
acceleration is

    nu = omega_dot_ref + K_p (omega_ref - omega) + K_i * integral(omega_ref - omega)

and ``delta = delta_now + G^-1 (nu - omega_dot(delta_now))``.

Saturation: the surface solution is **clipped** to the travel, and the integrator of an axis whose surface
is clipped is frozen (conditional integration). A prioritised inverse was not needed: in the demo maneuvers
on the source the surfaces saturate rarely and briefly (the sweep reports how often), and clipping keeps the
expert simple and predictable; hedging would matter with a slow actuator, ours is 20.2 rad/s.
Throttle follows the reference throttle profile of the demonstration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft import f16
from pilotcore.aircraft.params import ParamIndex
from pilotcore.aircraft.state import N_STATES, ControlIndex, StateIndex
from pilotcore.data.schema import ObsIndex

FloatArray = npt.NDArray[np.float64]
_SURFACES = (StateIndex.ELEVATOR_DEG, StateIndex.AILERON_DEG, StateIndex.RUDDER_DEG)
_RATES = (StateIndex.P_RPS, StateIndex.Q_RPS, StateIndex.R_RPS)
_LIMITS = (ParamIndex.ELEVATOR_LIMIT_DEG, ParamIndex.AILERON_LIMIT_DEG, ParamIndex.RUDDER_LIMIT_DEG)


@dataclass(frozen=True)
class NDIConfig:
    """``params.yaml: ndi``: gains per axis (p, q, r)."""

    kp_p_rps: float = 8.0
    """Proportional gain K_p on the roll-rate error: rad/s² of commanded acceleration per rad/s, i.e. 1/s."""
    kp_q_rps: float = 8.0
    """Proportional gain K_p on the pitch-rate error, 1/s (rad/s² per rad/s)."""
    kp_r_rps: float = 6.0
    """Proportional gain K_p on the yaw-rate error, 1/s (rad/s² per rad/s)."""
    ki_p: float = 10.0
    """Integral gain K_i on the integrated roll-rate error: rad/s² per rad, i.e. 1/s²."""
    ki_q: float = 10.0
    """Integral gain K_i on the integrated pitch-rate error, 1/s² (rad/s² per rad)."""
    ki_r: float = 6.0
    """Integral gain K_i on the integrated yaw-rate error, 1/s² (rad/s² per rad)."""
    fd_step_deg: float = 0.25
    """Central-difference step on each surface for G, deg."""


class NDIController:
    """Batched NDI body-rate tracker for N source aircraft."""

    def __init__(self, config: NDIConfig, n: int) -> None:
        self.config = config
        self.kp = np.array([config.kp_p_rps, config.kp_q_rps, config.kp_r_rps])
        self.ki = np.array([config.ki_p, config.ki_q, config.ki_r])
        self.integral = np.zeros((n, 3))
        self.saturated_steps = np.zeros(n, dtype=np.int64)

    def surfaces(self, x: FloatArray, p: FloatArray, omega_ref: FloatArray, omega_dot_ref: FloatArray,
                 dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Surface positions (N, 3, deg) that give ``nu``; also ``nu`` (N, 3)."""
        n, h = x.shape[0], self.config.fd_step_deg
        batch = np.repeat(x[:, None, :], 7, axis=1)  # 0: as is; 1..6: +/- h on each surface
        for j, column in enumerate(_SURFACES):
            batch[:, 1 + 2 * j, column] += h
            batch[:, 2 + 2 * j, column] -= h
        flat = batch.reshape(-1, N_STATES)
        # The command only moves the actuators and the engine: irrelevant to omega_dot, so hold the surfaces.
        u = np.zeros((flat.shape[0], 4))
        u[:, ControlIndex.ELEVATOR_DEG : ControlIndex.RUDDER_DEG + 1] = flat[:, list(_SURFACES)]
        xd, nz = np.empty_like(flat), np.empty(flat.shape[0])
        f16.derivatives_batch(flat, u, np.repeat(p, 7, axis=0), xd, nz)
        omega_dot = xd[:, list(_RATES)].reshape(n, 7, 3)
        g = np.stack([(omega_dot[:, 1 + 2 * j] - omega_dot[:, 2 + 2 * j]) / (2 * h) for j in range(3)], axis=2)
        error = omega_ref - x[:, list(_RATES)]
        nu = omega_dot_ref + self.kp * error + self.ki * self.integral
        delta = x[:, list(_SURFACES)] + _solve(g, nu - omega_dot[:, 0])
        limits = p[:, list(_LIMITS)]
        clipped = np.clip(delta, -limits, limits)
        saturated = clipped != delta
        self.saturated_steps += saturated.any(axis=1)
        self.integral += np.where(saturated, 0.0, error * dt_s)
        return clipped, nu

    def commands(self, x: FloatArray, p: FloatArray, omega_ref: FloatArray, omega_dot_ref: FloatArray,
                 throttle_ref: FloatArray, dt_s: float) -> FloatArray:
        """Normalised commands (N, 4): throttle from the reference, surfaces from the inversion."""
        surfaces, _ = self.surfaces(x, p, omega_ref, omega_dot_ref, dt_s)
        out = np.empty((x.shape[0], 4))
        out[:, 0] = np.clip(throttle_ref, 0.0, 1.0)
        out[:, 1:] = surfaces / p[:, list(_LIMITS)]
        return out


def _solve(g: FloatArray, rhs: FloatArray) -> FloatArray:
    """``G^-1 rhs`` per aircraft. Where a row's G is singular (no surface moves omega_dot there, as far off the
    envelope as a departing aircraft flies) its least-squares solution of least norm instead, and where the row's
    state is no longer finite (an aircraft that departed and flies on until its rollout ends) no change."""
    try:
        return np.asarray(np.linalg.solve(g, rhs[..., None])[..., 0])
    except np.linalg.LinAlgError:
        out = np.zeros_like(rhs)
        for i in range(len(g)):
            if not (np.all(np.isfinite(g[i])) and np.all(np.isfinite(rhs[i]))):
                continue
            try:
                out[i] = np.linalg.solve(g[i], rhs[i])
            except np.linalg.LinAlgError:
                out[i] = np.linalg.lstsq(g[i], rhs[i], rcond=None)[0]
        return out


class SourceModelNDI:
    """The NDI expert built on the *source* model, flown on any aircraft from its observations alone (the
    baseline a user would try instead of learning): the source state is filled from the 18 observed columns,
    power from the throttle's gear, actuator positions from the surface columns."""

    def __init__(self, ndi_config: Any, source_params: Any) -> None:
        self.config, self.source_params = ndi_config, source_params
        self.controller: Any = None
        self.p = np.zeros((0, 0))

    def reset(self, aircraft: Any) -> None:
        self.controller = NDIController(self.config, aircraft.n)
        self.p = f16.params_matrix(self.source_params.as_vector(), aircraft.n)

    def __call__(self, aircraft: Any, omega_ref: FloatArray, omega_dot_ref: FloatArray, throttle_ref: FloatArray,
                 dt_s: float) -> tuple[FloatArray, FloatArray]:

        obs = aircraft.observation()
        x = np.zeros((len(obs), N_STATES))
        x[:, StateIndex.VT_FPS : StateIndex.H_FT + 1] = obs[:, ObsIndex.VT_FPS : ObsIndex.H_FT + 1]
        throttle = obs[:, ObsIndex.THROTTLE]
        x[:, StateIndex.POW_PCT] = np.where(throttle <= 0.77, 64.94 * throttle, 217.38 * throttle - 117.38)
        x[:, StateIndex.ELEVATOR_DEG :] = obs[:, ObsIndex.ELEVATOR_DEG :]
        return self.controller.commands(x, self.p, omega_ref, omega_dot_ref, throttle_ref, dt_s), np.zeros(len(obs))
