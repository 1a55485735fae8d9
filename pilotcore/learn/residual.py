"""Residual TD3 (the paper's third step): A = A_TL + C_RL A_RL, trained in simulation on the updated target.

stable-baselines3's TD3 with the paper's table as defaults. What differs from SB3 is overridden and nothing
else: target networks are updated every ``target_update_interval`` critic updates (SB3 ties them to the
policy delay), the actor's last layer starts at zero (the residual is exactly 0 before learning), exploration
is an Ornstein-Uhlenbeck process whose standard deviation decays per step (MATLAB's option), and there is no
random warm-up (the first ``adapt.warmup_steps`` transitions only fill the replay buffer and are flown by the
base policy plus the zero residual and noise).

The critic's target uses the replay batch's own discounts (``adapt.n_step`` > 1: SB3's n-step returns), and
``adapt.learner: tqc`` trains the same residual with sb3-contrib's TQC instead, at the same budget.

A trained residual is stored as its actor's state dict (``actor.pt``, loaded with ``weights_only=True``) and a
card with the SHA-256 of every file and of its base policy; the SB3 zip (``td3.zip``) is kept for inspection
and is never unpickled by pilotcore.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import random
import re
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from sb3_contrib import TQC
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import ActionNoise, VectorizedActionNoise
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3.policies import TD3Policy
from torch import nn
from torch.nn import functional

from pilotcore import hold
from pilotcore.aircraft.change import Probe, dynamics_deviation
from pilotcore.closure import code_hash
from pilotcore.data.io import atomic_path, without_wall_clock
from pilotcore.errors import ConfigError, PilotcoreError
from pilotcore.evaluate.rollout import WindowPolicyController, on_step
from pilotcore.learn import checkpoint as checkpoint_store
from pilotcore.learn.cores import torch_threads
from pilotcore.learn.env import (
    COMMAND_HIGH,
    COMMAND_LOW,
    N_OBSERVATIONS,
    OBSERVATIONS,
    REWARDS,
    EnvConfig,
    Observer,
)
from pilotcore.learn.policy import load_verified_state

FloatArray = npt.NDArray[np.float64]
ACTOR_FILE, CARD_FILE, SB3_FILE = "actor.pt", "card.json", "td3.zip"
LEARNERS = ("td3", "tqc")


@dataclass(frozen=True)
class ManeuverSteps:
    """``adapt.maneuver_timesteps``: a maneuver's own budget of environment steps (0: ``adapt.timesteps``)."""

    split_s: int = 0
    """The Split-S's environment steps, one per ``env.period_s`` (0.05 s; 0: ``adapt.timesteps``)."""
    chandelle: int = 0
    """The Chandelle's environment steps, one per ``env.period_s`` (0.05 s; 0: ``adapt.timesteps``)."""


@dataclass(frozen=True)
class AdaptConfig:
    """``params.yaml: adapt`` (defaults: the paper's TD3 table)."""

    aircraft: str = "updated_target"
    """The JSBSim target the residual is trained on and flown on: ``target`` or ``updated_target``."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The tracking environment (``adapt.env``): C_RL, the period the agent acts at, termination, observation."""
    timesteps: int = 10000
    """Environment steps per maneuver (the agent acts every 0.05 s), summed over the ``n_envs`` copies."""
    maneuver_timesteps: ManeuverSteps = field(default_factory=ManeuverSteps)
    """A maneuver's own budget in place of ``timesteps`` (TL + TD3 and TD3 from scratch alike), where set."""
    n_envs: int = 1
    """Copies of the environment stepped together in one process (one batched aircraft, one batched base-policy
    call): every step of the batch adds ``n_envs`` transitions."""
    updates_per_step: float = 1.0
    """Gradient steps per environment step (the batch takes ``round(updates_per_step * n_envs)``, at least 1)."""
    eval_every: int = 2000
    """Every this many steps the actor is evaluated (by the stage: TL + the residual flown through the evaluator)
    and the residual handed on is the best of these (the zero residual, i.e. the base policy alone, included);
    with several environments they also restart together at these steps."""
    critic_only_updates: int = 0
    """Critic updates before the actor's first update (the actor, hence the residual, stays at zero meanwhile)."""
    warmup_steps: int = 1000
    """Steps that only fill the replay buffer before learning, flown by the base policy plus the (zero) residual
    and exploration noise — never random actions."""
    learning_rate: float = 1e-3
    """Adam's step size for the actor and both critics."""
    gamma: float = 0.99
    """Discount factor per agent step (one ``env.period_s``)."""
    n_step: int = 1
    """Steps of reward summed into each critic target before bootstrapping (SB3's n-step replay buffer; each
    sample carries its own discount, gamma to the steps it spans): the reference's end reaches the critic's
    estimates n times faster."""
    batch_size: int = 128
    """Replay transitions per gradient step."""
    tau: float = 0.05
    """Target smoothing factor."""
    policy_delay: int = 8
    """The actor is updated every this many critic updates."""
    target_update_interval: int = 4
    """The target networks are updated every this many critic updates."""
    noise_std: float = 0.1
    """Initial standard deviation of the Ornstein-Uhlenbeck exploration noise, in normalised action units."""
    noise_decay: float = 1e-5
    """Per-step decay of the OU standard deviation (MATLAB's StandardDeviationDecayRate)."""
    noise_theta: float = 0.15
    """Mean-reversion rate of the Ornstein-Uhlenbeck noise, per second (integrated at ``env.period_s``)."""
    net_arch: tuple[int, ...] = (256, 256)
    """Hidden-layer widths of the actor and of each critic (SB3's ``net_arch``)."""
    buffer_size: int = 200000
    """Replay buffer capacity, transitions."""
    layer_norm_critic: bool = False
    """A LayerNorm after each hidden layer of both critics (the paper's critic has none)."""
    residual_penalty: float = 0.0
    """Weight of the mean squared residual action in the actor's loss (0: the paper's -Q alone): the residual
    moves from zero only where the critic's gain outweighs it."""
    c_rl_per_deviation: float = 0.0
    """The paper's rule for C_RL, a larger change gets a larger C_RL: ``C_RL = clip(c_rl_per_deviation x D,
    c_rl_min, 1)`` with D the measured deviation of the updated target's dynamics from the target's
    (:func:`pilotcore.aircraft.change.dynamics_deviation`). 0: ``env.c_rl`` as given."""
    c_rl_min: float = 0.05
    """Lower bound of C_RL under the rule of ``c_rl_per_deviation``."""
    scratch_c_rl: float = 1.0
    """TD3 from scratch (the baseline without a base policy) needs the full authority."""
    change_sweep: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    """Sizes of the design change (0: the target, 1: the updated target) TL and TL + TD3 are flown at."""
    restart: str = "whole"
    """When the ``n_envs`` copies restart together (what keeps a resumed run exact): ``whole``, at every
    multiple of the reference's length, so every episode that starts there is flown whole; ``eval``, every
    ``eval_every / n_envs`` steps (episodes longer than that are cut)."""
    c_rl_rule: str = "slope"
    """``slope``: ``clip(c_rl_per_deviation x D, c_rl_min, 1)``. ``shortfall``: the command the base policy lacks
    on a design whose response is (1 - D) of the target's is D / (1 - D) of its own excursion from trim, so
    ``clip(u x D / (1 - min(D, 0.9)), c_rl_min, 1)`` with u the base policy's largest surface excursion from
    trim flying the maneuver on the target (measured)."""
    c_rl_per_size: bool = True
    """Each design along the change gets the C_RL of its own measured deviation (False: every design gets the
    updated target's, as a residual trained for it alone would be flown)."""
    train_change: tuple[float, ...] = ()
    """Design-change sizes a training episode draws from, uniformly (empty: ``aircraft`` only)."""
    train_vt_fps: tuple[float, float] = (0.0, 0.0)
    """Airspeed range of the training trims, ft/s ((0, 0): the demo trim's)."""
    train_h_ft: tuple[float, float] = (0.0, 0.0)
    """Altitude range of the training trims, ft ((0, 0): the demo trim's)."""
    perturbed_fraction: float = 0.0
    """Share of training episodes started perturbed (alpha, bank, body rates as the evaluator's)."""
    learner: str = "td3"
    """The off-policy learner: ``td3`` (the paper's, with this config's changes) or ``tqc`` (sb3-contrib's
    Truncated Quantile Critics at the same budget: its own entropy-driven exploration, the residual's mean
    starting at zero with a standard deviation of ``noise_std``; no training checkpoints)."""
    validation_starts: int = 0
    """Checkpoints are chosen on this many seeded starts (trims in the training box, sizes of ``train_change``,
    half perturbed) that the test starts never share (0: on the demo trim alone, as the paper's flow did)."""
    validation_on_updated: bool = False
    """Two of every three validation starts on the updated target itself (size 1), the third on a training size
    (False: every one on a training size)."""
    validation_seed: int = 31
    """Seeds the validation starts (fixed: every training seed is selected on the same starts)."""
    seed: int = 0
    """Seeds torch, SB3's TD3, the exploration noise and the environments' trims."""
    threads: int = 2
    """Torch threads for training, as :func:`pilotcore.learn.cores.torch_threads` grants them."""

    def for_maneuver(self, maneuver_id: str) -> AdaptConfig:
        """This config with ``timesteps`` the maneuver's own budget (``maneuver_timesteps``), where set."""
        steps = getattr(self.maneuver_timesteps, maneuver_id, 0)
        return dataclasses.replace(self, timesteps=steps) if steps else self

    @property
    def gradient_steps(self) -> int:
        """Gradient steps per step of the batch of environments."""
        return max(1, round(self.updates_per_step * self.n_envs))

    @property
    def sync_every(self) -> int:
        """Steps of the batch between two common restarts of all copies (0: one copy, it never needs one; -1:
        the reference's length, see ``restart``)."""
        if self.n_envs == 1:
            return 0
        return -1 if self.restart == "whole" else self.eval_every // self.n_envs

    def validate(self, where: str) -> None:
        if self.warmup_steps < 0:
            raise ConfigError(f"{where}.warmup_steps: must be >= 0, got {self.warmup_steps}")
        if self.aircraft not in ("target", "updated_target"):
            raise ConfigError(f"{where}.aircraft: expected target or updated_target (a JSBSim target), got "
                              f"{self.aircraft!r}")
        if not 0.0 < self.env.c_rl <= 1.0:
            raise ConfigError(f"{where}.env.c_rl: must be in (0, 1], got {self.env.c_rl!r}")
        if self.c_rl_per_deviation < 0.0 or not 0.0 < self.c_rl_min <= 1.0:
            raise ConfigError(f"{where}: c_rl_per_deviation must be >= 0 and c_rl_min in (0, 1], got "
                              f"{self.c_rl_per_deviation}, {self.c_rl_min}")
        if any(not 0.0 <= size <= 2.0 for size in self.change_sweep):
            raise ConfigError(f"{where}.change_sweep: sizes must be in [0, 2], got {list(self.change_sweep)}")
        for name, steps in dataclasses.asdict(self.maneuver_timesteps).items():
            if steps < 0:
                raise ConfigError(f"{where}.maneuver_timesteps.{name}: must be >= 0 (0: timesteps), got {steps}")
        for name in ("timesteps", "batch_size", "policy_delay", "target_update_interval", "buffer_size", "threads",
                     "eval_every", "n_envs", "n_step"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{where}.{name}: must be >= 1, got {getattr(self, name)}")
        if self.eval_every % self.n_envs:
            raise ConfigError(f"{where}.eval_every: must be a multiple of n_envs ({self.n_envs}), got "
                              f"{self.eval_every}")
        if not 0.0 < self.updates_per_step <= 16.0:
            raise ConfigError(f"{where}.updates_per_step: must be in (0, 16], got {self.updates_per_step}")
        for name, value, allowed in (("restart", self.restart, ("whole", "eval")),
                                     ("c_rl_rule", self.c_rl_rule, ("slope", "shortfall")),
                                     ("learner", self.learner, LEARNERS),
                                     ("env.observation", self.env.observation, OBSERVATIONS),
                                     ("env.reward", self.env.reward, REWARDS)):
            if value not in allowed:
                raise ConfigError(f"{where}.{name}: expected one of {', '.join(allowed)}, got {value!r}")
        if any(not 0.0 <= size <= 2.0 for size in self.train_change) or not 0.0 <= self.perturbed_fraction <= 1.0:
            raise ConfigError(f"{where}: train_change sizes must be in [0, 2] and perturbed_fraction in [0, 1], got "
                              f"{list(self.train_change)}, {self.perturbed_fraction}")
        if self.validation_starts < 0:
            raise ConfigError(f"{where}.validation_starts: must be >= 0, got {self.validation_starts}")
        if not 0.0 < self.gamma < 1.0 or not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"{where}: gamma must be in (0, 1) and tau in (0, 1], got {self.gamma}, {self.tau}")


class DecayingOUNoise(VectorizedActionNoise):
    """Ornstein-Uhlenbeck exploration, mean 0, one independent process per environment copy (``n_envs``
    rows, from one generator); its standard deviation decays by ``decay`` per environment step.

    A ``VectorizedActionNoise`` only so that SB3 takes it as it is (SB3 would otherwise copy one process per
    copy, generator included: every copy would explore alike)."""

    def __init__(self, size: int, std: float, theta: float, dt: float, decay: float, seed: int,
                 n_envs: int = 1) -> None:
        ActionNoise.__init__(self)
        self.size, self.std, self.theta, self.dt, self.decay = size, std, theta, dt, decay
        self.n_envs = n_envs
        self.rng = np.random.default_rng(seed)
        self.state = np.zeros((n_envs, size)) if n_envs > 1 else np.zeros(size)
        self.steps = 0

    def __call__(self) -> npt.NDArray[np.float64]:
        sigma = self.std * (1.0 - self.decay) ** (self.steps * self.n_envs)
        self.state = (self.state - self.theta * self.state * self.dt
                      + sigma * np.sqrt(self.dt) * self.rng.standard_normal(self.state.shape))
        self.steps += 1
        return self.state.copy()

    def reset(self, indices: Any = None) -> None:
        if indices is None or self.n_envs == 1:
            self.state = np.zeros_like(self.state)
        else:
            self.state[indices] = 0.0

    def __repr__(self) -> str:
        return f"DecayingOUNoise(std={self.std}, theta={self.theta}, decay={self.decay}, n_envs={self.n_envs})"


class ResidualTD3(TD3):
    """TD3 whose target networks update every ``target_update_interval`` critic updates, independently of the
    actor's ``policy_delay``, and whose warm-up (``learning_starts``) flies the actor plus noise instead of
    SB3's uniformly random actions (a random residual would fly the base policy off the maneuver)."""

    def __init__(self, *args: Any, target_update_interval: int = 4, critic_only_updates: int = 0,
                 residual_penalty: float = 0.0, **kwargs: Any) -> None:
        self.target_update_interval, self.critic_only_updates = target_update_interval, critic_only_updates
        self.residual_penalty = residual_penalty
        super().__init__(*args, **kwargs)

    def _sample_action(self, learning_starts: int, action_noise: ActionNoise | None = None,
                       n_envs: int = 1) -> tuple[npt.NDArray[Any], npt.NDArray[Any]]:
        return super()._sample_action(0, action_noise, n_envs)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        actor_losses, critic_losses = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            with torch.no_grad():
                smoothing = (torch.randn_like(batch.actions) * self.target_policy_noise).clamp(
                    -self.target_noise_clip, self.target_noise_clip)
                next_actions = (self.actor_target(batch.next_observations) + smoothing).clamp(-1.0, 1.0)
                next_q = torch.min(torch.cat(self.critic_target(batch.next_observations, next_actions), dim=1),
                                   dim=1, keepdim=True).values
                discounts = batch.discounts if batch.discounts is not None else self.gamma
                target_q = batch.rewards + (1.0 - batch.dones) * discounts * next_q
            critic_loss = sum(functional.mse_loss(q, target_q) for q in self.critic(batch.observations, batch.actions))
            assert isinstance(critic_loss, torch.Tensor)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()  # type: ignore[no-untyped-call]
            self.critic.optimizer.step()
            critic_losses.append(float(critic_loss.detach()))
            if self._n_updates > self.critic_only_updates and self._n_updates % self.policy_delay == 0:
                action = self.actor(batch.observations)
                actor_loss = (-self.critic.q1_forward(batch.observations, action).mean()
                              + self.residual_penalty * action.pow(2).mean())
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()
                actor_losses.append(float(actor_loss.detach()))
            if self._n_updates % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", float(np.mean(actor_losses)))
        self.logger.record("train/critic_loss", float(np.mean(critic_losses)))


class LayerNormTD3Policy(TD3Policy):
    """SB3's TD3 policy whose critics have a LayerNorm after each hidden layer."""

    def make_critic(self, features_extractor: Any = None) -> ContinuousCritic:
        critic = super().make_critic(features_extractor)
        for index, net in enumerate(critic.q_networks):
            modules = list(net.children())
            last = [m for m in modules if isinstance(m, nn.Linear)][-1]
            layers: list[nn.Module] = []
            for module in modules:
                layers.append(module)
                if isinstance(module, nn.Linear) and module is not last:
                    layers.append(nn.LayerNorm(module.out_features))
            normed = nn.Sequential(*layers).to(self.device)
            critic.add_module(f"qf{index}", normed)
            critic.q_networks[index] = normed
        return critic


def zero_last_layer(model: TD3) -> None:
    """The actor's output layer (and its target's) at exactly zero: tanh(0) = 0, the residual starts at 0."""
    last = [m for m in model.actor.mu if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    model.actor_target.load_state_dict(model.actor.state_dict())


class CurveCallback(BaseCallback):
    """Per episode of every environment copy: return, length, and Q0 = Q1(s0, actor(s0)) at the episode's first
    observation. Every ``eval_every`` steps the actor is evaluated: by ``score(actor)`` when given (the
    evaluator's PQR-MSE and completion of TL + this residual), else by one deterministic episode on
    ``eval_env`` (its return); the best actor is kept and restored at the end — the first that completes the
    maneuver with the lowest PQR-MSE when scored, else the highest return."""

    def __init__(self, label: str, total: int, eval_env: Any = None, eval_every: int = 0,
                 score: Callable[[nn.Module], dict[str, Any]] | None = None, keep_start: bool = True) -> None:
        super().__init__()
        self.label, self.total, self.eval_env, self.eval_every, self.score = label, total, eval_env, eval_every, score
        self.keep_start = keep_start
        """False: the actor is never kept before its first update (TD3 from scratch: its zero actor holds the trim
        command, which is no policy)."""
        self.rows: list[dict[str, float]] = []
        self.evaluations: list[dict[str, Any]] = []
        self.start = time.perf_counter()
        self._first_obs: Any = None
        self._returns = np.zeros(0)
        self._lengths = np.zeros(0, dtype=int)
        self._best: tuple[tuple[float, ...], Any] | None = None
        self._next_eval = eval_every
        self.on_boundary: Any = None
        """Called at the first step boundary after every copy's episode ended together (a clean point to
        checkpoint: the environments' state is a function of the step count and their generator)."""
        self.every_s = 0.0
        self._at_boundary, self._saved_at, self.resumed = False, time.perf_counter(), False

    def state(self) -> dict[str, Any]:
        return {"rows": self.rows, "evaluations": self.evaluations, "best": self._best, "next_eval": self._next_eval}

    def restore(self, state: dict[str, Any], seconds: float) -> None:
        self.rows, self.evaluations, self._best = state["rows"], state["evaluations"], state["best"]
        self._next_eval = state["next_eval"]
        self.start, self.resumed = time.perf_counter() - seconds, True

    def _on_rollout_start(self) -> None:
        if self._at_boundary and self.on_boundary is not None and time.perf_counter() - self._saved_at >= self.every_s:
            self.on_boundary()
            self._saved_at = time.perf_counter()
        self._at_boundary = False

    def _rank(self, evaluation: dict[str, Any]) -> tuple[float, ...]:
        return rank_of(self.score is not None)(evaluation)

    def _episode(self) -> dict[str, Any]:
        obs = self.eval_env.reset()
        total, done, length = 0.0, False, 0
        while not done:
            action, _ = self.model.predict(obs, deterministic=True)
            obs, reward, dones, _ = self.eval_env.step(action)
            total, length, done = total + float(reward[0]), length + 1, bool(dones[0])
        return {"eval_reward": total, "eval_length": length}

    def _evaluate(self) -> None:
        if self.eval_env is None and self.score is None:
            return
        model: Any = self.model
        found = self.score(deterministic_actor(model)) if self.score is not None else self._episode()
        delay, warm = getattr(model, "policy_delay", 1), getattr(model, "critic_only_updates", 0)
        first_update = (warm // delay + 1) * delay
        evaluation: dict[str, Any] = {"timesteps": self.num_timesteps, "actor_moved": model._n_updates >= first_update,
                                      **found}
        self.evaluations.append(evaluation)
        if (self.keep_start or evaluation["actor_moved"]) and (self._best is None
                                                                or self._rank(evaluation) > self._best[0]):
            self._best = (self._rank(evaluation), {k: v.detach().clone() for k, v in model.actor.state_dict().items()})
        completed = evaluation.get("completed")
        ending = (f"completed {completed:.0%}" if isinstance(completed, float) else
                  "completed" if completed else "not completed")
        said = (f"PQR-MSE {evaluation['pqr_mse']:.3g}, {ending}" if self.score is not None
                else f"return {evaluation['eval_reward']:.3f}")
        print(f"[{self.label}] evaluation at step {self.num_timesteps}/{self.total}: {said}", file=sys.stderr,
              flush=True)

    def _on_training_start(self) -> None:
        self._first_obs = self.model._last_obs.copy()  # type: ignore[union-attr]
        self._returns = np.zeros(len(self._first_obs))
        self._lengths = np.zeros(len(self._first_obs), dtype=int)
        if not self.resumed:
            self._evaluate()  # the zero residual: the base policy alone

    def _on_training_end(self) -> None:
        if not self.evaluations or self.evaluations[-1]["timesteps"] != self.num_timesteps:
            self._evaluate()
        if self._best is not None:
            model: Any = self.model
            model.actor.load_state_dict(self._best[1])
            best = kept_evaluation(self.evaluations, self.score is not None, self.keep_start)
            print(f"[{self.label}] kept the actor of step {best['timesteps']}", file=sys.stderr, flush=True)

    def _on_step(self) -> bool:
        rewards, dones = self.locals["rewards"], self.locals["dones"]
        self._returns += rewards
        self._lengths += 1
        if self.eval_every and self.num_timesteps >= self._next_eval:
            self._evaluate()
            self._next_eval += self.eval_every
        new_obs = self.locals["new_obs"]
        for i in np.flatnonzero(dones):
            with torch.no_grad():
                obs = torch.as_tensor(self._first_obs[i : i + 1], dtype=torch.float32)
                model: Any = self.model
                q0 = first_value(model, obs)
            info = self.locals["infos"][i]
            self.rows.append({"episode": len(self.rows) + 1, "timesteps": self.num_timesteps,
                              "episode_reward": float(self._returns[i]), "episode_length": int(self._lengths[i]),
                              "q0": q0, "completed_reference": float(bool(info.get("completed_reference", False)))})
            self._first_obs[i] = new_obs[i]
            self._returns[i], self._lengths[i] = 0.0, 0
        if dones.any():
            last = self.rows[-1]
            print(f"[{self.label}] step {self.num_timesteps}/{self.total} episode {len(self.rows)} "
                  f"reward {last['episode_reward']:.3f} length {last['episode_length']} Q0 {last['q0']:.3f} "
                  f"({self.num_timesteps / (time.perf_counter() - self.start):.0f} steps/s)",
                  file=sys.stderr, flush=True)
        self._at_boundary = bool(dones.all())
        return True


def kept_evaluation(evaluations: list[dict[str, Any]], scored: bool, keep_start: bool = True) -> dict[str, Any]:
    """The evaluation whose actor :func:`train` kept (the first of the best: later equals do not replace it)."""
    eligible = [e for e in evaluations if keep_start or e["actor_moved"]] or evaluations[-1:]  # else: the last
    best = max(rank_of(scored)(e) for e in eligible)
    return next(e for e in eligible if rank_of(scored)(e) == best)


def rank_of(scored: bool) -> Callable[[dict[str, Any]], tuple[float, ...]]:
    """How evaluations are ordered (higher is better): completed first, then the lowest PQR-MSE when they were
    scored by the evaluator, else the return of the deterministic episode."""
    if scored:
        return lambda e: (float(e["completed"]), -e["pqr_mse"])
    return lambda e: (e["eval_reward"],)


class ResidualTQC(TQC):
    """sb3-contrib's TQC whose warm-up flies the actor (the base policy plus the residual's own exploration)
    instead of uniformly random actions, as :class:`ResidualTD3`'s does."""

    def _sample_action(self, learning_starts: int, action_noise: ActionNoise | None = None,
                       n_envs: int = 1) -> tuple[npt.NDArray[Any], npt.NDArray[Any]]:
        return super()._sample_action(0, action_noise, n_envs)


def deterministic_actor(model: Any) -> nn.Module:
    """The learner's deterministic residual as the network of :func:`actor_network` (TD3's ``mu``; TQC's mean
    layers, squashed)."""
    if isinstance(model, TD3):
        return model.actor.mu
    actor = model.actor
    return nn.Sequential(*actor.latent_pi, actor.mu, nn.Tanh())


def first_value(model: Any, obs: torch.Tensor) -> float:
    """The critic's value of the actor's action at ``obs`` (TD3: Q1; TQC: the mean of every quantile)."""
    action = deterministic_actor(model)(obs)
    if isinstance(model, TD3):
        return float(model.critic.q1_forward(obs, action).mean())
    return float(model.critic(obs, action).mean())


def make_learner(env: Any, config: AdaptConfig) -> Any:
    """:func:`make_td3`, or for ``config.learner`` tqc the same budget in sb3-contrib's TQC."""
    if config.learner == "td3":
        return make_td3(env, config)
    torch.manual_seed(config.seed)
    torch.set_num_threads(torch_threads(config.threads))
    model = ResidualTQC("MlpPolicy", env, learning_rate=config.learning_rate, buffer_size=config.buffer_size,
                        learning_starts=config.warmup_steps, batch_size=config.batch_size, tau=config.tau,
                        gamma=config.gamma, train_freq=1, gradient_steps=config.gradient_steps, n_steps=config.n_step,
                        target_update_interval=config.target_update_interval,
                        policy_kwargs={"net_arch": list(config.net_arch)}, seed=config.seed, device="cpu", verbose=0)
    actor: Any = model.actor
    with torch.no_grad():
        actor.mu.weight.zero_()
        actor.mu.bias.zero_()
        actor.log_std.weight.zero_()
        actor.log_std.bias.fill_(float(np.log(config.noise_std)))
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def make_td3(env: Any, config: AdaptConfig) -> ResidualTD3:
    torch.manual_seed(config.seed)
    torch.set_num_threads(torch_threads(config.threads))
    noise = DecayingOUNoise(4, config.noise_std, config.noise_theta, config.env.period_s, config.noise_decay,
                            config.seed, getattr(env, "num_envs", 1))
    policy = LayerNormTD3Policy if config.layer_norm_critic else "MlpPolicy"
    model = ResidualTD3(policy, env, learning_rate=config.learning_rate, buffer_size=config.buffer_size,
                        learning_starts=config.warmup_steps, batch_size=config.batch_size, tau=config.tau,
                        gamma=config.gamma, train_freq=1, gradient_steps=config.gradient_steps, n_steps=config.n_step,
                        action_noise=noise, policy_delay=config.policy_delay,
                        target_update_interval=config.target_update_interval,
                        critic_only_updates=config.critic_only_updates, residual_penalty=config.residual_penalty,
                        policy_kwargs={"net_arch": list(config.net_arch)}, seed=config.seed, device="cpu",
                        verbose=0)
    zero_last_layer(model)
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes an empty /tmp/SB3-* folder
    return model


def train(make_env: Callable[[int, int, int], Any], config: AdaptConfig, label: str, checkpoint: Path | None = None,
          key: str = "", checkpoint_every_s: float = 30.0, score: Callable[[nn.Module], dict[str, Any]] | None = None,
          keep_start: bool = True) -> tuple[ResidualTD3, dict[str, Any], float]:
    """Train for ``config.timesteps`` on ``make_env(n_envs, seed, sync_every)`` (a ``VecEnv``, see
    :class:`pilotcore.learn.vecenv.ManeuverTrackingVecEnv`); ``make_env(1, seed, 0)`` flies the periodic
    deterministic evaluations, and ``score`` rates each evaluated actor (see :class:`CurveCallback`; with
    ``keep_start`` False the step-0 actor is never the one kept). Returns
    the model holding the best evaluated actor, the curves (``episodes``, ``evaluations``) and the wall time.

    With ``checkpoint``, the whole training state (networks, optimisers, replay buffer, noise, every RNG, the
    environments' generator and step count, the curves) is saved at a step where every copy restarted together,
    at most every ``checkpoint_every_s`` and once finished; a killed run resumes from it to the same actor as an
    uninterrupted run. ``key`` names what the run depends on beyond ``config`` and ``label`` (base policy,
    aircraft, reference).
    """
    model = make_learner(make_env(config.n_envs, config.seed, config.sync_every), config)
    if config.learner != "td3":
        checkpoint = None
    callback = CurveCallback(label, config.timesteps, make_env(1, config.seed, 0) if score is None else None,
                             config.eval_every, score, keep_start)
    run_key = checkpoint_store.run_key([dataclasses.asdict(config), label, key,
                                        code_hash(__name__)]) if checkpoint else ""
    saved = checkpoint_store.load(checkpoint, run_key, label)
    before = 0.0
    if saved is not None:
        before = saved["seconds"]
        _restore_training(model, callback, saved)
        if saved["finished"]:
            print(f"[{label}] already trained ({checkpoint})", file=sys.stderr, flush=True)
            return model, {"episodes": callback.rows, "evaluations": callback.evaluations}, before
        print(f"[{label}] resumed from {checkpoint} at step {model.num_timesteps}", file=sys.stderr, flush=True)
    start = time.perf_counter()

    def save(finished: bool = False) -> None:
        assert checkpoint is not None
        checkpoint_store.save(checkpoint, run_key, _training_state(
            model, callback, before + time.perf_counter() - start, finished))
        hold.point("td3-step", model.num_timesteps)

    if checkpoint is not None:
        callback.on_boundary, callback.every_s = save, checkpoint_every_s
    model.learn(total_timesteps=config.timesteps - model.num_timesteps, callback=callback,
                reset_num_timesteps=saved is None)
    seconds = before + time.perf_counter() - start
    if checkpoint is not None:
        save(finished=True)
    return model, {"episodes": callback.rows, "evaluations": callback.evaluations}, seconds


_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _training_state(model: ResidualTD3, callback: CurveCallback, seconds: float, finished: bool) -> dict[str, Any]:
    """Everything the next steps of training depend on, as plain tensors and numbers (``weights_only``)."""
    buffer: Any = model.replay_buffer
    filled = buffer.buffer_size if buffer.full else buffer.pos
    noise: Any = model.action_noise
    env: Any = model.get_env()
    return {
        "policy": model.policy.state_dict(), "actor_optimiser": model.actor.optimizer.state_dict(),
        "critic_optimiser": model.critic.optimizer.state_dict(),
        "buffer": {"pos": buffer.pos, "full": buffer.full,
                   **{name: torch.from_numpy(getattr(buffer, name)[:filled].copy()) for name in _BUFFER_FIELDS}},
        "num_timesteps": model.num_timesteps, "n_updates": model._n_updates, "episode_num": model._episode_num,
        "noise": {"rng": noise.rng.bit_generator.state, "state": torch.from_numpy(noise.state.copy()),
                  "steps": noise.steps},
        "torch_rng": torch.get_rng_state(), "numpy_rng": checkpoint_store.numpy_global_state(),
        "python_rng": random.getstate(), "env_rng": env.reset_rng_state, "env_steps": env.steps,
        "callback": callback.state(), "seconds": seconds, "finished": finished,
    }


def _restore_training(model: ResidualTD3, callback: CurveCallback, state: dict[str, Any]) -> None:
    """The inverse of :func:`_training_state`; the environment is reset exactly as at the saved boundary."""
    model.policy.load_state_dict(state["policy"])
    model.actor.optimizer.load_state_dict(state["actor_optimiser"])
    model.critic.optimizer.load_state_dict(state["critic_optimiser"])
    buffer: Any = model.replay_buffer
    saved = state["buffer"]
    for name in _BUFFER_FIELDS:
        rows = saved[name].numpy()
        getattr(buffer, name)[: len(rows)] = rows
    buffer.pos, buffer.full = saved["pos"], saved["full"]
    model.num_timesteps, model._n_updates, model._episode_num = (
        state["num_timesteps"], state["n_updates"], state["episode_num"])
    noise: Any = model.action_noise
    noise.rng.bit_generator.state = state["noise"]["rng"]
    noise.state, noise.steps = state["noise"]["state"].numpy().copy(), state["noise"]["steps"]
    vec: Any = model.get_env()
    vec.rng.bit_generator.state = state["env_rng"]
    model._last_obs = vec.reset()  # the episodes that began at the saved boundary, drawn again
    vec.steps = state["env_steps"]
    callback.restore(state["callback"], state["seconds"])
    torch.set_rng_state(state["torch_rng"])
    checkpoint_store.set_numpy_global_state(state["numpy_rng"])
    random.setstate(state["python_rng"])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def actor_network(net_arch: tuple[int, ...], n_observations: int = N_OBSERVATIONS) -> nn.Sequential:
    """The layout of SB3's TD3 actor (``mu``): Linear-ReLU ... Linear-Tanh, for loading its state dict."""
    layers: list[nn.Module] = []
    width = n_observations
    for hidden in net_arch:
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    layers += [nn.Linear(width, 4), nn.Tanh()]
    return nn.Sequential(*layers)


SB3_WALL_CLOCK = ("start_time", "ep_info_buffer", "ep_success_buffer")
_ADDRESS = re.compile(rb" at 0x[0-9a-f]+")
"""What an SB3 save would hold of the wall clock: the start time and the episode buffers' times."""


def td3_zip_bytes(model: TD3) -> bytes:
    """SB3's zip with the same bytes for the same model: no wall-clock fields, no memory addresses in the readable
    descriptions of its ``data`` entry (SB3 loads the pickled ``:serialized:`` values beside them), entries sorted
    and dated 1980-01-01, and a system-info entry naming the library versions only (SB3's names this machine's
    kernel)."""
    import gymnasium
    import stable_baselines3

    versions = (f"- Stable-Baselines3: {stable_baselines3.__version__}\n- PyTorch: {torch.__version__}\n"
                f"- Numpy: {np.__version__}\n- Gymnasium: {gymnasium.__version__}\n")
    out = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="pilot-td3-") as work:
        raw = Path(work) / "raw.zip"
        model.save(str(raw), exclude=list(SB3_WALL_CLOCK))
        with zipfile.ZipFile(raw) as source, zipfile.ZipFile(out, "w") as target:
            for name in sorted(source.namelist()):
                data = versions.encode() if name == "system_info.txt" else source.read(name)
                if name == "data":  # the readable descriptions beside each pickled class name memory addresses
                    data = _ADDRESS.sub(b"", data)
                target.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), data,
                                compress_type=zipfile.ZIP_DEFLATED)
    return out.getvalue()


@dataclass(frozen=True)
class ResidualWeights:
    """A trained residual in memory, exactly what :func:`save_weights` writes of it."""

    actor_state: dict[str, torch.Tensor]
    """The residual actor's state dict (the network of :func:`actor_network`)."""
    td3_zip: bytes
    """SB3's zip of the whole TD3 (:func:`td3_zip_bytes`)."""

    def actor(self, net_arch: tuple[int, ...], env: EnvConfig) -> nn.Sequential:
        """The actor as :func:`load_residual` gives it from the written directory."""
        actor = actor_network(net_arch, env.n_observations)
        actor.load_state_dict(self.actor_state)
        actor.eval()
        return actor


def residual_weights(model: TD3) -> ResidualWeights:
    """What of a trained TD3 is saved: the actor's state dict and SB3's zip."""
    return ResidualWeights(deterministic_actor(model).state_dict(), td3_zip_bytes(model))


def save_weights(weights: ResidualWeights, directory: Path, card: dict[str, Any]) -> Path:
    """The actor's state dict, SB3's zip and a card with both SHA-256s; the same training gives the same bytes."""
    directory.mkdir(parents=True, exist_ok=True)
    with atomic_path(directory / ACTOR_FILE) as tmp:
        torch.save(weights.actor_state, tmp)
    with atomic_path(directory / SB3_FILE) as tmp:
        tmp.write_bytes(weights.td3_zip)
    full = {**without_wall_clock(card), "actor_sha256": _sha256(directory / ACTOR_FILE),
            "td3_zip_sha256": _sha256(directory / SB3_FILE)}
    with atomic_path(directory / CARD_FILE) as tmp:
        tmp.write_text(json.dumps(full, indent=2, sort_keys=True, default=str) + "\n")
    return directory


def load_residual(directory: Path) -> tuple[nn.Sequential, dict[str, Any]]:
    """The residual actor of a model directory, after checking its SHA-256 against the card."""
    state, card = load_verified_state(directory, ACTOR_FILE, "actor_sha256", "residual model")
    actor = actor_network(tuple(card["net_arch"]), EnvConfig(**card["env"]).n_observations)
    actor.load_state_dict(state)
    actor.eval()
    return actor, card


def load_td3(directory: Path, models_root: Path = Path("models")) -> TD3:
    """The SB3 TD3 of a residual model directory, to continue training or inspect it in SB3.

    An SB3 zip holds pickled objects, which run code when loaded: only one inside the project's own
    ``models_root`` whose SHA-256 matches its card is opened. pilotcore itself never calls this to fly a
    policy (``actor.pt`` is loaded with ``weights_only=True``)."""
    path, card_path = directory / SB3_FILE, directory / CARD_FILE
    if not path.resolve().is_relative_to(models_root.resolve()):
        raise PilotcoreError(f"{path}: refused, SB3 files are opened only from the project's {models_root}/ "
                             "(unpickling runs code)")
    if not path.exists() or not card_path.exists():
        raise PilotcoreError(f"{directory}: not a residual model directory (needs {CARD_FILE} and {SB3_FILE})")
    if _sha256(path) != json.loads(card_path.read_text()).get("td3_zip_sha256"):
        raise PilotcoreError(f"{path}: SHA-256 does not match {card_path}; refusing a modified model file")
    return ResidualTD3.load(path, device="cpu")


class ResidualController:
    """Base policy + C_RL x residual actor as an evaluator :class:`Controller` (the same observation and
    timing as :class:`pilotcore.learn.vecenv.ManeuverTrackingVecEnv`); a None base holds the trim command.
    ``c_rl`` gives each aircraft row its own C_RL (None: ``config.c_rl`` for all)."""

    def __init__(self, base_policy: Any, actor: nn.Module | None, reference: FloatArray, config: EnvConfig,
                 c_rl: Any = None) -> None:
        self.base = WindowPolicyController(base_policy, config.period_s) if base_policy is not None else None
        self.actor, self.raw_reference, self.config = actor, reference, config
        self.c_rl_rows = None if c_rl is None else np.asarray(c_rl, dtype=np.float64)
        self.every, self.n_steps, self.step = 1, 1, 0
        self.observer = Observer(config, 0)
        self.held = np.zeros((0, 4))
        self.trim = np.zeros((0, 4))

    def reset(self, aircraft: Any) -> None:
        reference = on_step(self.raw_reference, aircraft.dt_s)
        self.every = max(1, round(self.config.period_s / aircraft.dt_s))
        self.n_steps = max(1, (len(reference) - 1) // self.every)
        if self.base is not None:
            self.base.reset(aircraft)
        self.trim = aircraft.trim_commands
        self.held = self.trim.copy()
        self.observer = Observer(self.config, aircraft.n)
        if self.c_rl_rows is not None:
            if len(self.c_rl_rows) != aircraft.n:
                raise ValueError(f"c_rl: {len(self.c_rl_rows)} values for {aircraft.n} aircraft")
            self.observer.c_rl[:] = self.c_rl_rows
        self.observer.start(aircraft.observation())
        self.step = 0

    def __call__(self, aircraft: Any, omega_ref: FloatArray, omega_dot_ref: FloatArray, throttle_ref: FloatArray,
                 dt_s: float) -> tuple[FloatArray, FloatArray]:
        if self.base is not None:
            base, _ = self.base(aircraft, omega_ref, omega_dot_ref, throttle_ref, dt_s)
        else:
            base = self.trim
        if self.step % self.every == 0:
            obs = aircraft.observation()
            if self.step > 0:
                self.observer.add_period(omega_ref, obs, self.every * dt_s)
            progress = (self.step // self.every) / self.n_steps
            if self.actor is None:
                residual = np.zeros_like(base)
            else:
                vectors = self.observer.vectors(obs, omega_ref, base, np.full(len(obs), progress))
                with torch.no_grad():
                    residual = self.actor(torch.as_tensor(vectors)).numpy().astype(np.float64)
            self.held = np.clip(base + self.observer.c_rl[:, None] * residual, COMMAND_LOW, COMMAND_HIGH)
        self.observer.advance(omega_ref, dt_s)
        self.step += 1
        return self.held, np.ones(len(self.held))


def c_rl_for(deviation: float, config: AdaptConfig, excursion: float = 1.0) -> float:
    """C_RL by ``config.c_rl_rule`` from the measured deviation of the dynamics (``env.c_rl`` when
    ``c_rl_per_deviation`` is 0 under the slope rule); ``excursion``: the base policy's largest surface command
    excursion from trim (the shortfall rule's u)."""
    if config.c_rl_rule == "shortfall":
        return float(np.clip(excursion * deviation / (1.0 - min(deviation, 0.9)), config.c_rl_min, 1.0))
    if config.c_rl_per_deviation == 0.0:
        return config.env.c_rl
    return float(np.clip(config.c_rl_per_deviation * deviation, config.c_rl_min, 1.0))


def c_rl_rule(config: AdaptConfig, excursion: float = 1.0) -> str:
    """:func:`c_rl_for`'s rule in words."""
    if config.c_rl_rule == "shortfall":
        return f"clip({excursion:.3g} x deviation / (1 - deviation), {config.c_rl_min:g}, 1)"
    return ("fixed: adapt.env.c_rl" if config.c_rl_per_deviation == 0.0 else
            f"clip({config.c_rl_per_deviation:g} x deviation, {config.c_rl_min:g}, 1)")


def measured_c_rl(fleet: Any, config: AdaptConfig, vt_fps: float, h_ft: float, excursion: float = 1.0
                  ) -> dict[str, Any]:
    """The deviation of ``config.aircraft``'s dynamics from the target's at the trim (vt_fps, h_ft), per surface
    and overall, and the C_RL :func:`c_rl_for` gives for it, with the rule in words."""
    deviation = dynamics_deviation(fleet.targets["target"], fleet.targets[config.aircraft],
                                   Probe(vt_fps=vt_fps, h_ft=h_ft))
    return {**deviation, "c_rl": c_rl_for(deviation["deviation"], config, excursion),
            "rule": c_rl_rule(config, excursion)}


def replace_env(config: AdaptConfig, **changes: Any) -> AdaptConfig:
    return dataclasses.replace(config, env=dataclasses.replace(config.env, **changes))
