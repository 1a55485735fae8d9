"""N residual-RL environments in one process: N aircraft of one backend stepped together, the base policy
evaluated for all N in one batched call.

:class:`ManeuverTrackingVecEnv` is the vectorised form of :class:`pilotcore.learn.env.ManeuverTrackingEnv`
(same observation, action, reward and episode end) as a stable-baselines3 ``VecEnv``, which SB3's off-policy
algorithms take as they are: every ``step`` adds N transitions to the replay buffer.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from pilotcore.aircraft.jsbsim_backend import perturbation
from pilotcore.data.schema import REFERENCE_RATE_DERIVATIVES, REFERENCE_RATES, ObsIndex, ReferenceIndex
from pilotcore.evaluate.rollout import WindowPolicyController, on_step
from pilotcore.learn.env import (
    COMMAND_HIGH,
    COMMAND_LOW,
    TERMINAL_CLIP,
    EnvConfig,
    Observer,
    completion_terms,
    end_reason,
    step_reward,
    terminal_reward,
)
from pilotcore.maneuvers import Criterion

FloatArray = npt.NDArray[np.float64]
_PQR = [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]


@dataclass(frozen=True)
class Design:
    """One aircraft design a training episode may fly: its parameters and the residual's C_RL on it."""

    size: float
    """Size of the design change (0: the target, 1: the updated target)."""
    params: Any
    """The JSBSim target's parameters (a :class:`~pilotcore.aircraft.jsbsim_backend.TargetParams`)."""
    c_rl: float
    """The residual's authority on this design."""


@dataclass(frozen=True)
class Starts:
    """What each training episode starts from, drawn from the environments' generator: a trim uniform in a box,
    one of ``designs`` (uniformly), and with probability ``perturbed_fraction`` a perturbed start."""

    vt_fps: tuple[float, float]
    """Airspeed range (low, high) of the trims, ft/s."""
    h_ft: tuple[float, float]
    """Altitude range (low, high) of the trims, ft."""
    designs: tuple[Design, ...] = ()
    """The designs drawn from; empty: the aircraft's own, at ``EnvConfig.c_rl``."""
    perturbed_fraction: float = 0.0
    """Share of episodes that start perturbed (alpha, bank and body rates, as the evaluator's perturbed starts)."""


class ManeuverTrackingVecEnv(VecEnv):
    """``n_envs`` copies of the maneuver-tracking task on one batched aircraft.

    Each copy resets on its own when its episode ends (SB3's convention: the returned observation is the new
    episode's, the last one is in ``info["terminal_observation"]``). Every ``sync_every`` steps (0: never; -1:
    the reference's length, so that every episode that starts there runs whole) the episodes still running are
    cut short as truncated (their value is bootstrapped, not zeroed) and all copies start afresh together, so
    that the whole state is a function of the step count and a seeded generator: a training run checkpointed at
    such a step resumes exactly. ``info["completed_reference"]`` is True only for an episode flown to the
    reference's end.

    :param make_aircraft: returns a fresh aircraft whose backend can re-trim single instances
        (``reset_instances``: the JSBSim targets).
    :param reference: rows t, P, Q, R, throttle, P_dot, Q_dot, R_dot (:class:`~pilotcore.data.schema.ReferenceIndex`).
    :param trims: (vt ft/s, h ft) start points, drawn per episode (when ``starts`` is None).
    :param base_policy: the frozen window policy, or None to hold the trim command (TD3 from scratch).
    :param starts: trims, designs and perturbations drawn per episode instead of ``trims``.
    :param criterion: the maneuver's completion criterion (needed by the completion reward's terminal term).
    """

    render_mode = None

    def __init__(self, make_aircraft: Callable[[], Any], reference: FloatArray, trims: list[tuple[float, float]],
                 base_policy: Any, config: EnvConfig, n_envs: int, seed: int, sync_every: int = 0,
                 starts: Starts | None = None, criterion: Criterion | None = None) -> None:
        if not trims and starts is None:
            raise ValueError("trims: at least one (vt_fps, h_ft) start point is needed")
        if config.reward == "completion" and criterion is None:
            raise ValueError("the completion reward needs the maneuver's criterion")
        super().__init__(n_envs, spaces.Box(-1.0, 1.0, (config.n_observations,), np.float32),
                         spaces.Box(-1.0, 1.0, (4,), np.float32))
        self.config, self.starts, self.criterion = config, starts, criterion
        self.aircraft = make_aircraft()
        if n_envs > 1 and not hasattr(self.aircraft, "reset_instances"):
            raise ValueError(f"{self.aircraft.name}: several environments need a backend that re-trims single "
                             "instances (a JSBSim target)")
        self.reference = on_step(np.asarray(reference, dtype=np.float64), self.aircraft.dt_s)
        self.every = max(1, round(config.period_s / self.aircraft.dt_s))
        self.dt = self.every * self.aircraft.dt_s
        self.n_steps = (len(self.reference) - 1) // self.every
        self.sync_every = self.n_steps if sync_every < 0 else sync_every
        self.trims = np.array([(float(v), float(h)) for v, h in trims]) if trims else np.zeros((0, 2))
        self.base = WindowPolicyController(base_policy, config.period_s) if base_policy is not None else None
        self.rng = np.random.default_rng(seed)
        self.reset_rng_state: dict[str, Any] = copy.deepcopy(dict(self.rng.bit_generator.state))
        """The generator before the last reset of all copies: a resumed run replays that reset from it."""
        self.k = np.zeros(n_envs, dtype=int)
        self.observer = Observer(config, n_envs)
        self.steps = 0
        self.base_command = np.zeros((n_envs, 4))
        self._actions = np.zeros((n_envs, 4))
        self.sizes = np.zeros(n_envs)
        """The design-change size each copy flies now (0 without ``starts.designs``)."""

    def _rows(self) -> FloatArray:
        return np.asarray(self.reference[np.minimum(self.k * self.every, len(self.reference) - 1)])

    def _base_commands(self) -> FloatArray:
        if self.base is None:
            return np.asarray(self.aircraft.trim_commands, dtype=np.float64)
        rows = self._rows()
        command, _ = self.base(self.aircraft, rows[:, REFERENCE_RATES], rows[:, REFERENCE_RATE_DERIVATIVES],
                               rows[:, ReferenceIndex.THROTTLE_REF], self.dt)
        return np.asarray(command, dtype=np.float64)

    def _observe(self, obs: FloatArray) -> npt.NDArray[np.float32]:
        return self.observer.vectors(obs, self._rows()[:, REFERENCE_RATES], self.base_command,
                                     self.k / max(1, self.n_steps))

    def _draw(self, count: int) -> FloatArray:
        return self.trims[self.rng.integers(len(self.trims), size=count)]

    def _start(self, rows: npt.NDArray[np.int_], everyone: bool) -> None:
        """Draw and build the starts of ``rows`` (all copies when ``everyone``), then start their observers."""
        if self.starts is None:
            trims = self._draw(rows.size)
            if everyone:
                self.aircraft.reset_to(trims[:, 0], trims[:, 1])
            else:
                self.aircraft.reset_instances(rows, trims[:, 0], trims[:, 1])
        else:
            starts = self.starts
            vt = self.rng.uniform(*starts.vt_fps, size=rows.size)
            h = self.rng.uniform(*starts.h_ft, size=rows.size)
            designs = ([starts.designs[i] for i in self.rng.integers(len(starts.designs), size=rows.size)]
                       if starts.designs else [])
            perturbed = self.rng.random(rows.size) < starts.perturbed_fraction
            alpha, phi, pqr = perturbation(int(self.rng.integers(2**31)), rows.size)
            params = [d.params for d in designs] or None
            if everyone:
                self.aircraft.reset_to(vt, h, params=params)
            else:
                self.aircraft.reset_instances(rows, vt, h, params=params)
            if perturbed.any():
                self.aircraft.perturb_instances(rows[perturbed], alpha[perturbed], phi[perturbed], pqr[perturbed])
            if designs:
                self.observer.c_rl[rows] = [d.c_rl for d in designs]
                self.sizes[rows] = [d.size for d in designs]
        self.observer.start(self.aircraft.observation()[rows], rows)

    def reset(self) -> VecEnvObs:
        self.reset_rng_state = copy.deepcopy(dict(self.rng.bit_generator.state))
        self._start(np.arange(self.num_envs), everyone=True)
        if self.base is not None:
            self.base.reset(self.aircraft)
        self.k[:] = 0
        self.base_command = self._base_commands()
        return self._observe(self.aircraft.observation())

    def step_async(self, actions: npt.NDArray[Any]) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 4)

    def step_wait(self) -> VecEnvStepReturn:
        residual = np.clip(self._actions, -1.0, 1.0)
        command = np.clip(self.base_command + self.observer.c_rl[:, None] * residual, COMMAND_LOW, COMMAND_HIGH)
        last = len(self.reference) - 1
        for j in range(self.every):
            self.observer.advance(self.reference[np.minimum(self.k * self.every + j, last)][:, REFERENCE_RATES],
                                  self.aircraft.dt_s)
        self.aircraft.step(command, self.every)
        self.k += 1
        self.steps += 1
        obs = self.aircraft.observation()
        self.observer.add_period(self._rows()[:, REFERENCE_RATES], obs, self.dt)
        errors = np.abs(obs[:, _PQR] - self._rows()[:, REFERENCE_RATES])
        reasons = [end_reason(obs[i], errors[i], self.config.pqr_deviation_limit_rps) for i in range(self.num_envs)]
        terminated = np.array([bool(r) for r in reasons])
        at_end = ~terminated & (self.k >= self.n_steps)
        rewards = step_reward(errors, self.dt)
        if self.config.reward == "completion":
            assert self.criterion is not None
            rewards = rewards + completion_terms(self.observer, obs, self.dt)
            weight = self.config.terminal_weight
            rewards = np.where(at_end, rewards + terminal_reward(self.criterion, self.observer.psi0, obs, weight),
                               rewards)
            rewards = np.where(terminated, rewards - 2.0 * TERMINAL_CLIP * weight, rewards)
            terminated = terminated | at_end
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = at_end
        if self.sync_every and self.steps % self.sync_every == 0:
            truncated = ~terminated
        dones = terminated | truncated
        final = self._observe(obs)
        infos: list[dict[str, Any]] = [
            {"dp": float(errors[i, 0]), "dq": float(errors[i, 1]), "dr": float(errors[i, 2]), "reason": reasons[i],
             "residual": residual[i], "command": command[i], "t_s": float(obs[i, ObsIndex.T_S]),
             "completed_reference": bool(at_end[i]), "change_size": float(self.sizes[i])}
            for i in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = final[i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i])
        if dones.all():
            new_obs = self.reset()
        else:
            rows = np.flatnonzero(dones)
            if rows.size:
                self._start(rows, everyone=False)
                if self.base is not None:
                    self.base.reset_rows(self.aircraft, rows)
                self.k[rows] = 0
            self.base_command = self._base_commands()
            new_obs = self._observe(self.aircraft.observation())
        return new_obs, np.asarray(rewards).astype(np.float32), dones, infos

    def close(self) -> None:
        return None

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper[Any, Any, Any, Any]],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs
