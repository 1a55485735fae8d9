"""The source aircraft as a batch simulator: reset to trims, step normalised commands, observe.

This is the interface every aircraft backend offers (the JSBSim target follows it too), so learning code
never knows which aircraft it flies. Commands are normalised: throttle in [0, 1], elevator, aileron and
rudder in [-1, 1], mapped to each aircraft's own surface limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft import f16
from pilotcore.aircraft.envelope import departure_reason
from pilotcore.aircraft.params import N_PARAMS, AircraftParams, ParamIndex
from pilotcore.aircraft.state import N_CONTROLS, N_STATES, ControlIndex, StateIndex
from pilotcore.aircraft.trim import TrimResult, trim
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.errors import ConfigError, DepartureError

FloatArray = npt.NDArray[np.float64]

DEFAULT_DT_S = 0.01
_SURFACE_LIMITS = (ParamIndex.ELEVATOR_LIMIT_DEG, ParamIndex.AILERON_LIMIT_DEG, ParamIndex.RUDDER_LIMIT_DEG)


def normalise_controls(controls: FloatArray, p: FloatArray) -> FloatArray:
    """Physical controls (throttle, surfaces in deg) to normalised commands, per aircraft row of ``p``."""
    out = np.array(controls, dtype=np.float64, copy=True)
    for column, limit in zip(range(1, N_CONTROLS), _SURFACE_LIMITS, strict=True):
        out[:, column] = out[:, column] / p[:, limit]
    return out


def physical_controls(commands: FloatArray, p: FloatArray) -> FloatArray:
    """Normalised commands to throttle and surface degrees (clipped as the aircraft clips them)."""
    out = np.empty_like(commands, dtype=np.float64)
    out[:, ControlIndex.THROTTLE] = np.clip(commands[:, 0], 0.0, 1.0)
    for column, limit in zip(range(1, N_CONTROLS), _SURFACE_LIMITS, strict=True):
        out[:, column] = np.clip(commands[:, column], -1.0, 1.0) * p[:, limit]
    return out


class SourceAircraft:
    """N independent Stevens & Lewis F-16s integrated with fixed-step RK4.

    :param params: design parameters shared by the batch (a trim may override the CG per aircraft).
    :param dt_s: integration step; ``step`` advances ``n_steps`` of it.
    """

    name = "f16"

    def __init__(self, params: AircraftParams, dt_s: float = DEFAULT_DT_S) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.params = params
        self.dt_s = float(dt_s)
        self.t_s = 0.0
        self._x = np.zeros((0, N_STATES))
        self._p = np.zeros((0, N_PARAMS))
        self._u = np.zeros((0, N_CONTROLS))
        self._trim_commands = self._u
        self._nz = np.zeros(0)
        self._work = f16.new_work(0)
        self._stepper = f16.step_serial

    @property
    def n(self) -> int:
        return int(self._x.shape[0])

    @property
    def state(self) -> FloatArray:
        """Current (N, 16) states (a copy)."""
        return self._x.copy()

    @property
    def param_matrix(self) -> FloatArray:
        return self._p.copy()

    def reset(self, trims: TrimResult) -> FloatArray:
        """Start every aircraft at its trim (all must have converged); returns the first observation."""
        trims.require_all()
        self.reset_states(trims.states, normalise_controls(trims.controls, trims.params), trims.params)
        return self.observation()

    def reset_to(self, vt_fps: npt.ArrayLike, h_ft: npt.ArrayLike, params: FloatArray | None = None) -> FloatArray:
        """Trim wings level at each (vt, h) and start there, each row on its own parameter row of ``params``
        when given (None: ``self.params`` for all); raises TrimError for an untrimmable point."""
        return self.reset(trim(self.params, vt_fps, h_ft, matrix=params))

    @property
    def trim_commands(self) -> FloatArray:
        """Normalised commands at the last reset (those that hold the trims)."""
        return self._trim_commands.copy()

    def reset_states(self, states: FloatArray, commands: FloatArray, params: FloatArray | None = None) -> None:
        """Start from arbitrary states and normalised commands (for replays and tests)."""
        if states.ndim != 2 or states.shape[1] != N_STATES:
            raise ValueError(f"states must have shape (N, {N_STATES}), got {states.shape}")
        n = states.shape[0]
        self._x = np.ascontiguousarray(states, dtype=np.float64).copy()
        default = f16.params_matrix(self.params.as_vector(), n)
        self._p = default if params is None else np.array(params, dtype=np.float64)
        self._u = np.ascontiguousarray(commands, dtype=np.float64).reshape(n, N_CONTROLS).copy()
        self._trim_commands = self._u.copy()
        self._nz = np.array([f16.load_factor_row(self._x[i], self._p[i]) for i in range(n)])
        self._work = f16.new_work(n)
        self._stepper = f16.step_parallel if n >= f16.PARALLEL_MIN_BATCH else f16.step_serial
        self.t_s = 0.0

    def step(self, commands: FloatArray, n_steps: int = 1) -> None:
        """Hold the normalised ``commands`` (N, 4) for ``n_steps`` RK4 steps, in place."""
        if commands.shape != self._u.shape:
            raise ValueError(f"commands must have shape {self._u.shape}, got {commands.shape}")
        self._u[:] = commands
        self._stepper(self._x, self._u, self._p, self.dt_s, n_steps, self._work, self._nz)
        self.t_s += self.dt_s * n_steps

    def advance(self, commands: FloatArray, duration_s: float) -> None:
        """Hold ``commands`` for ``duration_s`` with equal RK4 steps no longer than ``dt_s``."""
        n_steps = max(1, int(np.ceil(duration_s / self.dt_s - 1e-9)))
        self._u[:] = commands
        self._stepper(self._x, self._u, self._p, duration_s / n_steps, n_steps, self._work, self._nz)
        self.t_s += duration_s

    def hold(self, commands: FloatArray) -> None:
        """Set the commands that the next observation reports and the next step applies."""
        self._u[:] = commands

    def observation(self) -> FloatArray:
        """The (N, 18) observation in the column order of :data:`OBSERVATION_COLUMNS`.

        Controls are the commands being applied (throttle and surface degrees), not actuator positions.
        """
        obs = np.empty((self.n, N_OBSERVATION_COLUMNS))
        obs[:, ObsIndex.T_S] = self.t_s
        obs[:, ObsIndex.VT_FPS : ObsIndex.H_FT + 1] = self._x[:, StateIndex.VT_FPS : StateIndex.H_FT + 1]
        obs[:, ObsIndex.NZ_G] = self._nz
        obs[:, ObsIndex.THROTTLE :] = physical_controls(self._u, self._p)
        return obs


def replay(
    aircraft: SourceAircraft, trims: TrimResult, t_s: FloatArray, controls: FloatArray
) -> FloatArray:
    """Open-loop replay of one control time series from one trim.

    ``controls`` are throttle and surface degrees at the times ``t_s``, held constant until the next
    sample (zero-order hold); each interval is integrated with as many RK4 steps as needed to keep the
    step at most ``aircraft.dt_s``. Returns the (K, 18) observations at the input's sample times.
    """
    if len(trims) != 1:
        raise ValueError(f"replay flies one aircraft, got {len(trims)} trims")
    aircraft.reset(trims)
    commands = normalise_controls(controls, aircraft.param_matrix.repeat(len(t_s), axis=0))
    out = np.empty((len(t_s), N_OBSERVATION_COLUMNS))
    for k in range(len(t_s)):
        aircraft.t_s = float(t_s[k])
        aircraft.hold(commands[k : k + 1])
        out[k] = aircraft.observation()[0]
        if k + 1 == len(t_s):
            break
        aircraft.advance(commands[k : k + 1], float(t_s[k + 1] - t_s[k]))
        # An open-loop replay may fly slow or steep on purpose: only a state the model cannot mean stops it.
        reason = departure_reason(aircraft.observation()[0], min_airspeed_fps=50.0, max_alpha_deg=90.0)
        if reason:
            raise DepartureError(f"aircraft {reason} between t={t_s[k]:g} s and t={t_s[k + 1]:g} s")
    return out


@dataclass(frozen=True)
class SimConfig:
    """Integration settings of the source simulator."""

    dt_s: float = 0.01
    """Fixed RK4 step, seconds."""

    def validate(self, where: str) -> None:
        if not 0.0 < self.dt_s <= 0.05:
            raise ConfigError(f"{where}.dt_s: must be in (0, 0.05] s, got {self.dt_s!r}")
