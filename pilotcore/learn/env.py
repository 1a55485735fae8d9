"""The residual-RL environment: a maneuver's P/Q/R reference flown by a frozen base policy plus a residual.

Registered as ``pilotcore/ManeuverTracking-v0`` (see :func:`register`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from pilotcore.aircraft.envelope import departure_reason
from pilotcore.data.schema import REFERENCE_RATE_DERIVATIVES, REFERENCE_RATES, ObsIndex, ReferenceIndex
from pilotcore.evaluate.rollout import WindowPolicyController, on_step
from pilotcore.learn.attitude import IdealAttitude
from pilotcore.maneuvers import Criterion

FloatArray = npt.NDArray[np.float64]
ENV_ID = "pilotcore/ManeuverTracking-v0"
COMMAND_LOW = np.array([0.0, -1.0, -1.0, -1.0])
COMMAND_HIGH = np.ones(4)

STATE_LIMITS: tuple[tuple[int, float, float], ...] = (
    (ObsIndex.VT_FPS, 150.0, 1200.0), (ObsIndex.ALPHA_RAD, -0.5, 0.8), (ObsIndex.BETA_RAD, -0.35, 0.35),
    (ObsIndex.PHI_RAD, -np.pi, np.pi), (ObsIndex.THETA_RAD, -np.pi / 2, np.pi / 2),
    (ObsIndex.P_RPS, -4.0, 4.0), (ObsIndex.Q_RPS, -2.0, 2.0), (ObsIndex.R_RPS, -1.0, 1.0),
    (ObsIndex.H_FT, 0.0, 40000.0), (ObsIndex.NZ_G, -4.0, 9.0),
)
"""(column, low, high) of the aircraft states the agent sees, mapped linearly onto (-1, 1) and clipped."""
RATE_LIMITS = np.array([4.0, 2.0, 1.0])
N_OBSERVATIONS = len(STATE_LIMITS) + 3 + 3 + 4 + 1
_LINEAR_STATES = tuple(limit for limit in STATE_LIMITS if limit[0] not in (ObsIndex.PHI_RAD, ObsIndex.THETA_RAD))
"""The completion observation's linearly mapped states: the attitude is given as the gravity vector instead."""
N_COMPLETION_OBSERVATIONS = len(_LINEAR_STATES) + 3 + 3 + 3 + 4 + 1 + 3 + 1 + 1
OBSERVATIONS = ("paper", "completion")
REWARDS = ("paper", "completion")
TERMINAL_CLIP = 3.0
"""A completion margin counts at most this many tolerances below zero in the terminal reward (and a flight
ended early counts as every margin at this floor)."""
REWARD_ERROR_CAP_RPS = 10.0
"""A rate error counts at most this much in the reward (a diverging simulation must not swamp the critic)."""


@dataclass(frozen=True)
class EnvConfig:
    """The environment's settings (``params.yaml: adapt.env``)."""

    c_rl: float = 0.1
    """Authority of the residual: applied = base + c_rl * action."""
    pqr_deviation_limit_rps: float = 1.0
    """Terminated when any of |dP|, |dQ|, |dR| exceeds this, rad/s."""
    period_s: float = 0.05
    """Period the agent (and the base policy) act at, s; the command is held in between."""
    integral_scale_rad: float = 0.0
    """0: the paper's observation. Above 0, the observation also holds the P, Q, R errors integrated over the
    episode (rad: how far the attitude has drifted from the reference's), divided by this and clipped."""
    observation: str = "paper"
    """``paper``: states, reference rates, rate errors, base command, progress. ``completion``: the same but the
    attitude as the gravity vector in body axes (no jump at +-180 deg of bank), plus the errors that decide
    completion: the rotation from the aircraft's attitude to the one the reference rates lead to from its start
    (:class:`~pilotcore.learn.attitude.IdealAttitude`), the heading still to turn, and the residual's C_RL."""
    reward: str = "paper"
    """``paper``: ``dt - dt (|dP| + |dQ| + |dR|)``, the reference's end a truncation. ``completion``: that minus
    ``dt x attitude_weight x`` the attitude error (rad), and the reference's end terminates the episode with
    ``terminal_weight x`` the heading and exit-bank margins of the maneuver's criterion, each in tolerances,
    clipped to [-3, 1] (an episode ended early gets -3 on both)."""
    attitude_weight: float = 1.0
    """Reward per second and per rad of attitude error under the completion reward (a rate error of 1 rad/s
    costs 1 per second)."""
    terminal_weight: float = 2.0
    """Weight of each completion margin (in tolerances) in the completion reward's terminal term."""
    attitude_scale_rad: float = 0.5
    """The completion observation's attitude and heading errors are divided by this (rad) and clipped to
    [-1, 1]."""

    @property
    def n_observations(self) -> int:
        """The length of the observation vector under these settings."""
        base = N_COMPLETION_OBSERVATIONS if self.observation == "completion" else N_OBSERVATIONS
        return base + (3 if self.integral_scale_rad > 0.0 else 0)


def observation_vector(obs: FloatArray, omega_ref: FloatArray, base_command: FloatArray,
                       progress: float, integral: FloatArray | None = None) -> npt.NDArray[np.float32]:
    """The agent's input in [-1, 1]: scaled states, reference rates, rate errors, the base policy's command,
    and the fraction of the reference flown (what the residual needs to correct the base); then, when given,
    ``integral`` (the integrated rate errors already divided by their scale)."""
    states = [2.0 * (obs[c] - lo) / (hi - lo) - 1.0 for c, lo, hi in STATE_LIMITS]
    rates = obs[[ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]]
    parts = [states, omega_ref / RATE_LIMITS, (omega_ref - rates) / RATE_LIMITS, _command_scaled(base_command),
             [2.0 * progress - 1.0]]
    vector = np.concatenate(parts if integral is None else [*parts, integral])
    return np.asarray(np.clip(vector, -1.0, 1.0), dtype=np.float32)


class ErrorIntegral:
    """The P, Q, R errors (reference minus aircraft) integrated at the agent's period, per aircraft, scaled by
    ``EnvConfig.integral_scale_rad``; :meth:`scaled` is None when the setting is off."""

    def __init__(self, config: EnvConfig, n: int) -> None:
        self.scale, self.value = config.integral_scale_rad, np.zeros((n, 3))

    def reset(self, rows: Any = slice(None)) -> None:
        self.value[rows] = 0.0

    def add(self, omega_ref: FloatArray, obs: FloatArray, dt_s: float) -> None:
        """Add one period's errors; ``omega_ref`` (n, 3), ``obs`` (n, 18) at the end of the period."""
        if self.scale > 0.0:
            self.value += (omega_ref - obs[:, [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]]) * dt_s

    def scaled(self, row: int) -> FloatArray | None:
        return self.value[row] / self.scale if self.scale > 0.0 else None


class Observer:
    """What the observation needs beyond the aircraft's outputs, per aircraft row: the integrated rate errors,
    the ideal attitude and each row's C_RL. :meth:`start` at a row's first observation, :meth:`advance` once per
    aircraft step with that step's reference rates, :meth:`add_period` once per agent period."""

    def __init__(self, config: EnvConfig, n: int) -> None:
        self.config = config
        self.integral = ErrorIntegral(config, n)
        self.ideal = IdealAttitude(n)
        self.c_rl = np.full(n, config.c_rl)
        self.psi0 = np.zeros(n)

    def start(self, first: FloatArray, rows: Any = slice(None)) -> None:
        """Rows ``rows`` start afresh at their first observations ``first`` (k, 18)."""
        self.integral.reset(rows)
        self.ideal.start(first[:, ObsIndex.PHI_RAD], first[:, ObsIndex.THETA_RAD], first[:, ObsIndex.PSI_RAD], rows)
        self.psi0[rows] = first[:, ObsIndex.PSI_RAD]

    def advance(self, omega_ref: FloatArray, dt_s: float) -> None:
        if self.config.observation == "completion" or self.config.reward == "completion":
            self.ideal.advance(omega_ref, dt_s)

    def add_period(self, omega_ref: FloatArray, obs: FloatArray, dt_s: float) -> None:
        self.integral.add(omega_ref, obs, dt_s)

    def attitude_error(self, obs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(N, 3) rotation to the ideal attitude and (N,) the heading still to turn, rad."""
        return self.ideal.errors(obs[:, ObsIndex.PHI_RAD], obs[:, ObsIndex.THETA_RAD], obs[:, ObsIndex.PSI_RAD])

    def vectors(self, obs: FloatArray, omega_ref: FloatArray, base_command: FloatArray, progress: FloatArray
                ) -> npt.NDArray[np.float32]:
        """(N, n_observations) observations; a row whose aircraft state is not finite gets zeros."""
        n = len(obs)
        if self.config.observation != "completion":
            out = np.stack([observation_vector(obs[i], omega_ref[i], base_command[i], float(progress[i]),
                                               self.integral.scaled(i)) for i in range(n)])
        else:
            states = [2.0 * (obs[:, c] - lo) / (hi - lo) - 1.0 for c, lo, hi in _LINEAR_STATES]
            phi, theta = obs[:, ObsIndex.PHI_RAD], obs[:, ObsIndex.THETA_RAD]
            gravity = np.stack([-np.sin(theta), np.sin(phi) * np.cos(theta), np.cos(phi) * np.cos(theta)], axis=1)
            rates = obs[:, [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]]
            command = np.array(base_command, dtype=np.float64)
            command[:, 0] = 2.0 * command[:, 0] - 1.0
            rotation, heading = self.attitude_error(obs)
            scale = self.config.attitude_scale_rad
            parts = [np.stack(states, axis=1), gravity, omega_ref / RATE_LIMITS, (omega_ref - rates) / RATE_LIMITS,
                     command, 2.0 * np.asarray(progress)[:, None] - 1.0, rotation / scale, heading[:, None] / scale,
                     2.0 * self.c_rl[:, None] - 1.0]
            if self.integral.scale > 0.0:
                parts.append(self.integral.value / self.integral.scale)
            out = np.asarray(np.clip(np.concatenate(parts, axis=1), -1.0, 1.0), dtype=np.float32)
        finite = np.all(np.isfinite(obs), axis=1)
        out[~finite] = 0.0
        return out


def completion_terms(observer: Observer, obs: FloatArray, dt_s: float) -> FloatArray:
    """(N,) the completion reward's per-step attitude term, ``-dt x attitude_weight x |rotation|`` (NaN: the cap)."""
    rotation, _ = observer.attitude_error(obs)
    angle = np.nan_to_num(np.linalg.norm(rotation, axis=1), nan=np.pi)
    return np.asarray(-dt_s * observer.config.attitude_weight * angle)


def terminal_reward(criterion: Criterion, psi0: FloatArray, obs: FloatArray, weight: float) -> FloatArray:
    """(N,) the completion reward's term at the reference's end: ``weight x`` (heading margin + exit-bank margin),
    each in tolerances of ``criterion`` and clipped to [-3, 1]."""
    heading = np.degrees(np.abs(obs[:, ObsIndex.PSI_RAD] - psi0))
    bank = np.degrees(np.abs((obs[:, ObsIndex.PHI_RAD] + np.pi) % (2.0 * np.pi) - np.pi))
    margins = [(criterion.heading_tolerance_deg - np.abs(heading - criterion.heading_change_deg))
               / criterion.heading_tolerance_deg,
               (criterion.exit_bank_within_deg - bank) / criterion.exit_bank_within_deg]
    total = sum(np.clip(np.nan_to_num(m, nan=-TERMINAL_CLIP), -TERMINAL_CLIP, 1.0) for m in margins)
    return np.asarray(weight * total)


def step_reward(errors: FloatArray, dt_s: float) -> Any:
    """The paper's reward ``dt - dt (|dP| + |dQ| + |dR|)`` from the absolute errors (last axis P, Q, R), each
    capped at :data:`REWARD_ERROR_CAP_RPS` and NaN counted as the cap."""
    capped = np.minimum(np.nan_to_num(errors, nan=REWARD_ERROR_CAP_RPS), REWARD_ERROR_CAP_RPS)
    return dt_s - dt_s * np.sum(capped, axis=-1)


def end_reason(obs: FloatArray, errors: FloatArray, limit_rps: float) -> str:
    """Why an episode ends after a step ("" when it goes on): a departure, non-finite rates, or a P/Q/R error
    (``errors``: absolute P, Q, R errors in rad/s) above ``limit_rps``."""
    reason = departure_reason(obs)
    if not reason and not np.all(np.isfinite(errors)):
        reason = "non-finite P/Q/R"
    if not reason and errors.max() > limit_rps:
        reason = f"P/Q/R deviation {errors.max():.2f} rad/s > {limit_rps:g}"
    return reason


def _command_scaled(command: FloatArray) -> FloatArray:
    out = np.array(command, dtype=np.float64)
    out[0] = 2.0 * out[0] - 1.0  # throttle [0, 1] -> [-1, 1]; surfaces are already in [-1, 1]
    return out


class ManeuverTrackingEnv(gym.Env[npt.NDArray[np.float32], npt.NDArray[np.float32]]):
    """
    ## Description

    One maneuver's body-rate reference (P, Q, R from a pilot demonstration) flown on an aircraft by a frozen
    base policy (the transferred pilot model) whose command is corrected by a residual: the applied command is
    ``A = clip(A_base + c_rl * a)``, as in the paper's A_TL+RL = A_TL + C_RL A_RL. The aircraft is any backend of
    :class:`pilotcore.aircraft.interface.Aircraft` (JSBSim target, updated target, the source F-16). Without a
    base policy (``base_policy=None``) the base command is the trim command held, which is TD3 from scratch.

    ## Action Space

    ``Box(-1, 1, (4,), float32)``: the residual on the normalised throttle, elevator, aileron and rudder
    commands, scaled by ``c_rl``; the sum is clipped to throttle [0, 1] and surfaces [-1, 1].

    ## Observation Space

    ``observation: paper``: ``Box(-1, 1, (21,), float32)``: ten aircraft states (vt, alpha, beta, phi, theta, p,
    q, r, h, nz) mapped linearly from :data:`STATE_LIMITS` onto (-1, 1); the reference P, Q, R and the errors
    P_ref - P, ... divided by (4, 2, 1) rad/s; the base policy's command (throttle mapped onto [-1, 1]); the
    fraction of the reference flown, mapped onto [-1, 1]. ``observation: completion``: ``(27,)``: the same but
    bank and pitch, which become the gravity vector in body axes (no jump at +-180 deg of bank); then the
    rotation from the aircraft's attitude to the one the reference rates lead to from its start and the heading
    still to turn (divided by ``attitude_scale_rad``), and the residual's C_RL mapped onto [-1, 1]. With
    ``integral_scale_rad`` > 0, three more: the errors P_ref - P, ... integrated over the episode, divided by
    it. Everything is clipped to [-1, 1].

    ## Rewards

    ``reward: paper``: ``R_t = dt - dt (|dP| + |dQ| + |dR|)`` with ``dt`` the agent's period (0.05 s) and the
    errors in rad/s after the step (each capped at :data:`REWARD_ERROR_CAP_RPS`, NaN counted as the cap, so a
    diverging simulation cannot swamp the critic). ``reward: completion``: that minus ``dt x attitude_weight x``
    the attitude error (rad); at the reference's end ``terminal_weight x`` the heading and exit-bank margins of
    the maneuver's criterion in tolerances (each clipped to [-3, 1]); an episode ended early loses ``6 x
    terminal_weight``. ``info`` carries ``dp``, ``dq``, ``dr``, ``base_command``, ``residual``, ``command`` and
    ``completed_reference``.

    ## Starting State

    The aircraft trimmed wings-level at one of ``trims`` (chosen with the environment's ``np_random``, so the
    same seed gives the same episode; JSBSim and the source model are deterministic).

    ## Episode End

    ``terminated``: any P/Q/R deviation exceeds ``pqr_deviation_limit_rps``, or the aircraft departs
    controlled flight (:func:`pilotcore.aircraft.envelope.departure_reason`, given in ``info["reason"]``); under
    the completion reward also the end of the reference (its terminal term is the episode's last reward).
    ``truncated``: the end of the reference under the paper's reward.

    ## Arguments

    ``make_aircraft`` (a callable returning a fresh aircraft), ``reference`` (rows t, P, Q, R, throttle,
    P_dot, Q_dot, R_dot: :class:`~pilotcore.data.schema.ReferenceIndex`), ``trims`` (list of (vt ft/s, h ft)),
    ``base_policy`` (a window policy as used by :class:`WindowPolicyController`, or None), ``config``
    (:class:`EnvConfig`), ``criterion`` (the maneuver's :class:`~pilotcore.maneuvers.Criterion`, needed by the
    completion reward).
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium declares it as an instance attribute)

    def __init__(self, make_aircraft: Callable[[], Any], reference: FloatArray, trims: list[tuple[float, float]],
                 base_policy: Any = None, config: EnvConfig | None = None, criterion: Criterion | None = None) -> None:
        super().__init__()
        if not trims:
            raise ValueError("trims: at least one (vt_fps, h_ft) start point is needed")
        self.config = config or EnvConfig()
        if self.config.reward == "completion" and criterion is None:
            raise ValueError("the completion reward needs the maneuver's criterion")
        self.criterion = criterion
        self.aircraft = make_aircraft()
        self.reference = on_step(np.asarray(reference, dtype=np.float64), self.aircraft.dt_s)
        self.every = max(1, round(self.config.period_s / self.aircraft.dt_s))
        self.dt = self.every * self.aircraft.dt_s
        self.n_steps = (len(self.reference) - 1) // self.every
        self.trims = [(float(v), float(h)) for v, h in trims]
        self.base = WindowPolicyController(base_policy, self.config.period_s) if base_policy is not None else None
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.observation_space = spaces.Box(-1.0, 1.0, (self.config.n_observations,), np.float32)
        self.observer = Observer(self.config, 1)
        self.k = 0
        self.base_command = np.zeros(4)
        self.trim = self.trims[0]

    def _row(self) -> FloatArray:
        return np.asarray(self.reference[min(self.k * self.every, len(self.reference) - 1)])

    def _base_command(self) -> FloatArray:
        row = self._row()
        if self.base is None:
            return np.asarray(self.aircraft.trim_commands[0], dtype=np.float64)
        command, _ = self.base(self.aircraft, row[None, REFERENCE_RATES], row[None, REFERENCE_RATE_DERIVATIVES],
                               np.array([row[ReferenceIndex.THROTTLE_REF]]), self.dt)
        return np.asarray(command[0], dtype=np.float64)

    def _observe(self) -> npt.NDArray[np.float32]:
        vectors = self.observer.vectors(self.aircraft.observation(), self._row()[None, REFERENCE_RATES],
                                        self.base_command[None], np.array([self.k / max(1, self.n_steps)]))
        return np.asarray(vectors[0], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        self.reset_rng_state = copy.deepcopy(self.np_random.bit_generator.state)
        """The generator before this episode's draws: a resumed training run replays the reset from it."""
        self.trim = self.trims[int(self.np_random.integers(len(self.trims)))]
        self.aircraft.reset_to([self.trim[0]], [self.trim[1]])
        if self.base is not None:
            self.base.reset(self.aircraft)
        self.k = 0
        self.observer.start(self.aircraft.observation())
        self.base_command = self._base_command()
        return self._observe(), {"trim": self.trim}

    def step(self, action: npt.ArrayLike) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        residual = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        command = np.clip(self.base_command + self.observer.c_rl[0] * residual, COMMAND_LOW, COMMAND_HIGH)
        last = len(self.reference) - 1
        for j in range(self.every):
            self.observer.advance(self.reference[None, min(self.k * self.every + j, last), REFERENCE_RATES],
                                  self.aircraft.dt_s)
        self.aircraft.step(command[None, :], self.every)
        self.k += 1
        obs = self.aircraft.observation()[0]
        ref = self._row()
        self.observer.add_period(ref[None, REFERENCE_RATES], obs[None], self.dt)
        errors = np.abs(obs[[ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]] - ref[REFERENCE_RATES])
        reason = end_reason(obs, errors, self.config.pqr_deviation_limit_rps)
        terminated = bool(reason)
        at_end = not terminated and self.k >= self.n_steps
        reward = float(step_reward(errors, self.dt))
        if self.config.reward == "completion":
            assert self.criterion is not None
            reward += float(completion_terms(self.observer, obs[None], self.dt)[0])
            if at_end:
                reward += float(terminal_reward(self.criterion, self.observer.psi0, obs[None],
                                                self.config.terminal_weight)[0])
            if terminated:
                reward -= 2.0 * TERMINAL_CLIP * self.config.terminal_weight
            terminated, truncated = terminated or at_end, False
        else:
            truncated = at_end
        info = {"dp": float(errors[0]), "dq": float(errors[1]), "dr": float(errors[2]), "reason": reason,
                "base_command": self.base_command.copy(), "residual": residual, "command": command,
                "t_s": float(obs[ObsIndex.T_S]), "completed_reference": at_end}
        if not (terminated or truncated):
            self.base_command = self._base_command()
        return self._observe(), reward, terminated, truncated, info


def register() -> None:
    """Register :data:`ENV_ID` with gymnasium (idempotent); ``gym.make(ENV_ID, make_aircraft=..., ...)``."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="pilotcore.learn.env:ManeuverTrackingEnv")

