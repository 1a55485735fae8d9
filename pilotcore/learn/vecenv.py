"""N residual-RL environments in one process: N aircraft of one backend stepped together, the base policy
evaluated for all N in one batched call.

:class:`ManeuverTrackingVecEnv` is the vectorised form of :class:`pilotcore.learn.env.ManeuverTrackingEnv`
(same observation, action, reward and episode end) as a stable-baselines3 ``VecEnv``, which SB3's off-policy
algorithms take as they are: every ``step`` adds N transitions to the replay buffer.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from pilotcore.data.schema import REFERENCE_RATE_DERIVATIVES, REFERENCE_RATES, ObsIndex, ReferenceIndex
from pilotcore.evaluate.rollout import WindowPolicyController, on_step
from pilotcore.learn.env import (
    COMMAND_HIGH,
    COMMAND_LOW,
    EnvConfig,
    ErrorIntegral,
    end_reason,
    observation_vector,
    step_reward,
)

FloatArray = npt.NDArray[np.float64]
_PQR = [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]


class ManeuverTrackingVecEnv(VecEnv):
    """``n_envs`` copies of the maneuver-tracking task on one batched aircraft.

    Each copy resets on its own when its episode ends (SB3's convention: the returned observation is the new
    episode's, the last one is in ``info["terminal_observation"]``). Every ``sync_every`` steps (0: never)
    the episodes still running are cut short as truncated (their value is bootstrapped, not zeroed) and all
    copies start afresh together, so that the whole state is a function of the step count and a seeded
    generator: a training run checkpointed at such a step resumes exactly.

    :param make_aircraft: returns a fresh aircraft whose backend can re-trim single instances
        (``reset_instances``: the JSBSim targets).
    :param reference: rows t, P, Q, R, throttle, P_dot, Q_dot, R_dot (:class:`~pilotcore.data.schema.ReferenceIndex`).
    :param trims: (vt ft/s, h ft) start points, drawn per episode.
    :param base_policy: the frozen window policy, or None to hold the trim command (TD3 from scratch).
    """

    render_mode = None

    def __init__(self, make_aircraft: Callable[[], Any], reference: FloatArray, trims: list[tuple[float, float]],
                 base_policy: Any, config: EnvConfig, n_envs: int, seed: int, sync_every: int = 0) -> None:
        if not trims:
            raise ValueError("trims: at least one (vt_fps, h_ft) start point is needed")
        super().__init__(n_envs, spaces.Box(-1.0, 1.0, (config.n_observations,), np.float32),
                         spaces.Box(-1.0, 1.0, (4,), np.float32))
        self.config, self.sync_every = config, sync_every
        self.aircraft = make_aircraft()
        if n_envs > 1 and not hasattr(self.aircraft, "reset_instances"):
            raise ValueError(f"{self.aircraft.name}: several environments need a backend that re-trims single "
                             "instances (a JSBSim target)")
        self.reference = on_step(np.asarray(reference, dtype=np.float64), self.aircraft.dt_s)
        self.every = max(1, round(config.period_s / self.aircraft.dt_s))
        self.dt = self.every * self.aircraft.dt_s
        self.n_steps = (len(self.reference) - 1) // self.every
        self.trims = np.array([(float(v), float(h)) for v, h in trims])
        self.base = WindowPolicyController(base_policy, config.period_s) if base_policy is not None else None
        self.rng = np.random.default_rng(seed)
        self.reset_rng_state: dict[str, Any] = copy.deepcopy(dict(self.rng.bit_generator.state))
        """The generator before the last reset of all copies: a resumed run replays that reset from it."""
        self.k = np.zeros(n_envs, dtype=int)
        self.integral = ErrorIntegral(config, n_envs)
        self.steps = 0
        self.base_command = np.zeros((n_envs, 4))
        self._actions = np.zeros((n_envs, 4))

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
        rows = self._rows()
        return np.stack([observation_vector(obs[i], rows[i, REFERENCE_RATES], self.base_command[i],
                                            self.k[i] / max(1, self.n_steps), self.integral.scaled(i))
                         if np.all(np.isfinite(obs[i])) else np.zeros(self.config.n_observations, np.float32)
                         for i in range(self.num_envs)])

    def _draw(self, count: int) -> FloatArray:
        return self.trims[self.rng.integers(len(self.trims), size=count)]

    def reset(self) -> VecEnvObs:
        self.reset_rng_state = copy.deepcopy(dict(self.rng.bit_generator.state))
        trims = self._draw(self.num_envs)
        self.aircraft.reset_to(trims[:, 0], trims[:, 1])
        if self.base is not None:
            self.base.reset(self.aircraft)
        self.k[:] = 0
        self.integral.reset()
        self.base_command = self._base_commands()
        return self._observe(self.aircraft.observation())

    def step_async(self, actions: npt.NDArray[Any]) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 4)

    def step_wait(self) -> VecEnvStepReturn:
        residual = np.clip(self._actions, -1.0, 1.0)
        command = np.clip(self.base_command + self.config.c_rl * residual, COMMAND_LOW, COMMAND_HIGH)
        self.aircraft.step(command, self.every)
        self.k += 1
        self.steps += 1
        obs = self.aircraft.observation()
        self.integral.add(self._rows()[:, REFERENCE_RATES], obs, self.dt)
        errors = np.abs(obs[:, _PQR] - self._rows()[:, REFERENCE_RATES])
        reasons = [end_reason(obs[i], errors[i], self.config.pqr_deviation_limit_rps) for i in range(self.num_envs)]
        terminated = np.array([bool(r) for r in reasons])
        truncated = ~terminated & (self.k >= self.n_steps)
        if self.sync_every and self.steps % self.sync_every == 0:
            truncated = ~terminated
        dones = terminated | truncated
        rewards = step_reward(errors, self.dt)
        final = self._observe(obs)
        infos: list[dict[str, Any]] = [
            {"dp": float(errors[i, 0]), "dq": float(errors[i, 1]), "dr": float(errors[i, 2]), "reason": reasons[i],
             "residual": residual[i], "command": command[i], "t_s": float(obs[i, ObsIndex.T_S])}
            for i in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = final[i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i])
        if dones.all():
            new_obs = self.reset()
        else:
            rows = np.flatnonzero(dones)
            if rows.size:
                trims = self._draw(rows.size)
                self.aircraft.reset_instances(rows, trims[:, 0], trims[:, 1])
                if self.base is not None:
                    self.base.reset_rows(self.aircraft, rows)
                self.k[rows] = 0
                self.integral.reset(rows)
            self.base_command = self._base_commands()
            new_obs = self._observe(self.aircraft.observation())
        return new_obs, rewards.astype(np.float32), dones, infos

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
