"""Residual TD3 (the paper's third step): A = A_TL + C_RL A_RL, trained in simulation on the updated target.

stable-baselines3's TD3 with the paper's table as defaults. What differs from SB3 is overridden and nothing
else: target networks are updated every ``target_update_interval`` critic updates (SB3 ties them to the
policy delay), the actor's last layer starts at zero (the residual is exactly 0 before learning), exploration
is an Ornstein-Uhlenbeck process whose standard deviation decays per step (MATLAB's option), and there is no
random warm-up (the first ``adapt.warmup_steps`` transitions only fill the replay buffer and are flown by the
base policy plus the zero residual and noise).

A trained residual is stored as its actor's state dict (``actor.pt``, loaded with ``weights_only=True``) and a
card with the SHA-256 of every file and of its base policy; the SB3 zip (``td3.zip``) is kept for inspection
and is never unpickled by pilotcore.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.utils import polyak_update
from torch import nn
from torch.nn import functional

from pilotcore import hold
from pilotcore.closure import code_hash
from pilotcore.data.io import atomic_path
from pilotcore.errors import ConfigError, PilotcoreError
from pilotcore.evaluate.rollout import WindowPolicyController, on_step
from pilotcore.learn import checkpoint as checkpoint_store
from pilotcore.learn.cores import torch_threads
from pilotcore.learn.env import COMMAND_HIGH, COMMAND_LOW, N_OBSERVATIONS, EnvConfig, observation_vector
from pilotcore.learn.policy import load_verified_state

FloatArray = npt.NDArray[np.float64]
ACTOR_FILE, CARD_FILE, SB3_FILE = "actor.pt", "card.json", "td3.zip"


@dataclass(frozen=True)
class AdaptConfig:
    """``params.yaml: adapt`` (defaults: the paper's TD3 table)."""

    aircraft: str = "updated_target"
    env: EnvConfig = field(default_factory=EnvConfig)
    timesteps: int = 10000
    """Environment steps per maneuver (the agent acts every 0.05 s)."""
    eval_every: int = 2000
    """Every this many steps one deterministic episode is flown on a separate copy of the environment; the
    residual handed on is the best of these (the zero residual, i.e. the base policy alone, included)."""
    critic_only_updates: int = 0
    """Critic updates before the actor's first update (the actor, hence the residual, stays at zero meanwhile)."""
    warmup_steps: int = 1000
    """Steps that only fill the replay buffer before learning, flown by the base policy plus the (zero) residual
    and exploration noise — never random actions."""
    learning_rate: float = 1e-3
    gamma: float = 0.99
    batch_size: int = 128
    tau: float = 0.05
    """Target smoothing factor."""
    policy_delay: int = 8
    """The actor is updated every this many critic updates."""
    target_update_interval: int = 4
    """The target networks are updated every this many critic updates."""
    noise_std: float = 0.1
    noise_decay: float = 1e-5
    """Per-step decay of the OU standard deviation (MATLAB's StandardDeviationDecayRate)."""
    noise_theta: float = 0.15
    net_arch: tuple[int, ...] = (256, 256)
    buffer_size: int = 200000
    scratch_c_rl: float = 1.0
    """TD3 from scratch (the baseline without a base policy) needs the full authority."""
    weight_sweep: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4)
    seed: int = 0
    threads: int = 2

    def validate(self, where: str) -> None:
        if self.warmup_steps < 0:
            raise ConfigError(f"{where}.warmup_steps: must be >= 0, got {self.warmup_steps}")
        if self.aircraft not in ("target", "updated_target", "source"):
            raise ConfigError(f"{where}.aircraft: expected target, updated_target or source, got {self.aircraft!r}")
        if not 0.0 < self.env.c_rl <= 1.0:
            raise ConfigError(f"{where}.env.c_rl: must be in (0, 1], got {self.env.c_rl!r}")
        for name in ("timesteps", "batch_size", "policy_delay", "target_update_interval", "buffer_size", "threads",
                     "eval_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{where}.{name}: must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.gamma < 1.0 or not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"{where}: gamma must be in (0, 1) and tau in (0, 1], got {self.gamma}, {self.tau}")


class DecayingOUNoise(ActionNoise):
    """Ornstein-Uhlenbeck exploration, mean 0; its standard deviation decays by ``decay`` per step."""

    def __init__(self, size: int, std: float, theta: float, dt: float, decay: float, seed: int) -> None:
        super().__init__()
        self.size, self.std, self.theta, self.dt, self.decay = size, std, theta, dt, decay
        self.rng = np.random.default_rng(seed)
        self.state = np.zeros(size)
        self.steps = 0

    def __call__(self) -> npt.NDArray[np.float64]:
        sigma = self.std * (1.0 - self.decay) ** self.steps
        self.state = (self.state - self.theta * self.state * self.dt
                      + sigma * np.sqrt(self.dt) * self.rng.standard_normal(self.size))
        self.steps += 1
        return self.state.copy()

    def reset(self) -> None:
        self.state = np.zeros(self.size)


class ResidualTD3(TD3):
    """TD3 whose target networks update every ``target_update_interval`` critic updates, independently of the
    actor's ``policy_delay``, and whose warm-up (``learning_starts``) flies the actor plus noise instead of
    SB3's uniformly random actions (a random residual would fly the base policy off the maneuver)."""

    def __init__(self, *args: Any, target_update_interval: int = 4, critic_only_updates: int = 0,
                 **kwargs: Any) -> None:
        self.target_update_interval, self.critic_only_updates = target_update_interval, critic_only_updates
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
                target_q = batch.rewards + (1.0 - batch.dones) * self.gamma * next_q
            critic_loss = sum(functional.mse_loss(q, target_q) for q in self.critic(batch.observations, batch.actions))
            assert isinstance(critic_loss, torch.Tensor)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()  # type: ignore[no-untyped-call]
            self.critic.optimizer.step()
            critic_losses.append(float(critic_loss.detach()))
            if self._n_updates > self.critic_only_updates and self._n_updates % self.policy_delay == 0:
                actor_loss = -self.critic.q1_forward(batch.observations, self.actor(batch.observations)).mean()
                self.actor.optimizer.zero_grad()
                actor_loss.backward()  # type: ignore[no-untyped-call]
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


def zero_last_layer(model: TD3) -> None:
    """The actor's output layer (and its target's) at exactly zero: tanh(0) = 0, the residual starts at 0."""
    last = [m for m in model.actor.mu if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    model.actor_target.load_state_dict(model.actor.state_dict())


class CurveCallback(BaseCallback):
    """Per episode: return, length, and Q0 = Q1(s0, actor(s0)) at the episode's first observation; every
    ``eval_every`` steps a deterministic episode on ``eval_env``, keeping the best actor (restored at the end)."""

    def __init__(self, label: str, total: int, eval_env: Any = None, eval_every: int = 0) -> None:
        super().__init__()
        self.label, self.total, self.eval_env, self.eval_every = label, total, eval_env, eval_every
        self.rows: list[dict[str, float]] = []
        self.evaluations: list[dict[str, float]] = []
        self.start = time.perf_counter()
        self._first_obs: Any = None
        self._return = 0.0
        self._length = 0
        self._best: tuple[float, Any] | None = None
        self.on_boundary: Any = None
        """Called at the first step boundary after an episode ended (a clean point to checkpoint)."""
        self.every_s = 0.0
        self._at_boundary, self._saved_at, self.resumed = False, time.perf_counter(), False

    def state(self) -> dict[str, Any]:
        return {"rows": self.rows, "evaluations": self.evaluations, "best": self._best}

    def restore(self, state: dict[str, Any], seconds: float) -> None:
        self.rows, self.evaluations, self._best = state["rows"], state["evaluations"], state["best"]
        self.start, self.resumed = time.perf_counter() - seconds, True

    def _on_rollout_start(self) -> None:
        if self._at_boundary and self.on_boundary is not None and time.perf_counter() - self._saved_at >= self.every_s:
            self.on_boundary()
            self._saved_at = time.perf_counter()
        self._at_boundary = False

    def _evaluate(self) -> None:
        if self.eval_env is None:
            return
        obs, _ = self.eval_env.reset(seed=0)
        total, done, length = 0.0, False, 0
        while not done:
            action, _ = self.model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = self.eval_env.step(action)
            total, length, done = total + float(reward), length + 1, terminated or truncated
        self.evaluations.append({"timesteps": self.num_timesteps, "eval_reward": total, "eval_length": length})
        model: Any = self.model
        if self._best is None or total > self._best[0]:
            self._best = (total, {k: v.detach().clone() for k, v in model.actor.state_dict().items()})

    def _on_training_start(self) -> None:
        self._first_obs = self.model._last_obs.copy()  # type: ignore[union-attr]
        if not self.resumed:
            self._evaluate()  # the zero residual: the base policy alone

    def _on_training_end(self) -> None:
        self._evaluate()
        if self._best is not None:
            model: Any = self.model
            model.actor.load_state_dict(self._best[1])
            best = max(self.evaluations, key=lambda e: e["eval_reward"])
            print(f"[{self.label}] kept the actor of step {best['timesteps']} (eval reward {best['eval_reward']:.3f})",
                  file=sys.stderr, flush=True)

    def _on_step(self) -> bool:
        self._return += float(self.locals["rewards"][0])
        self._length += 1
        if self.eval_every and self.num_timesteps % self.eval_every == 0:
            self._evaluate()
        if self.locals["dones"][0]:
            with torch.no_grad():
                obs = torch.as_tensor(self._first_obs, dtype=torch.float32)
                model: Any = self.model
                q0 = float(model.critic.q1_forward(obs, model.actor(obs)).mean())
            info = self.locals["infos"][0]
            self.rows.append({"episode": len(self.rows) + 1, "timesteps": self.num_timesteps,
                              "episode_reward": self._return, "episode_length": self._length, "q0": q0,
                              "completed_reference": float(bool(info.get("TimeLimit.truncated", False)
                                                               or not info.get("reason")))})
            print(f"[{self.label}] step {self.num_timesteps}/{self.total} episode {len(self.rows)} "
                  f"reward {self._return:.3f} length {self._length} Q0 {q0:.3f} "
                  f"({self.num_timesteps / (time.perf_counter() - self.start):.0f} steps/s)",
                  file=sys.stderr, flush=True)
            self._return, self._length = 0.0, 0
            self._first_obs = self.locals["new_obs"].copy()
            self._at_boundary = True
        return True


def make_td3(env: Any, config: AdaptConfig) -> ResidualTD3:
    torch.manual_seed(config.seed)
    torch.set_num_threads(torch_threads(config.threads))
    noise = DecayingOUNoise(4, config.noise_std, config.noise_theta, config.env.period_s, config.noise_decay,
                            config.seed)
    model = ResidualTD3("MlpPolicy", env, learning_rate=config.learning_rate, buffer_size=config.buffer_size,
                        learning_starts=config.warmup_steps, batch_size=config.batch_size, tau=config.tau,
                        gamma=config.gamma,
                        train_freq=1, gradient_steps=1, action_noise=noise, policy_delay=config.policy_delay,
                        target_update_interval=config.target_update_interval,
                        critic_only_updates=config.critic_only_updates,
                        policy_kwargs={"net_arch": list(config.net_arch)}, seed=config.seed, device="cpu",
                        verbose=0)
    zero_last_layer(model)
    return model


def train(make_env: Any, config: AdaptConfig, label: str, checkpoint: Path | None = None, key: str = "",
          checkpoint_every_s: float = 30.0) -> tuple[ResidualTD3, dict[str, Any], float]:
    """Train on ``make_env()`` for ``config.timesteps`` (a second ``make_env()`` for the periodic deterministic
    evaluations); returns the model holding the best evaluated actor, the curves (``episodes``,
    ``evaluations``) and the wall time.

    With ``checkpoint``, the whole training state (networks, optimisers, replay buffer, noise, every RNG, the
    environment's generator, the curves) is saved at an episode boundary at most every ``checkpoint_every_s``
    and once finished; a killed run resumes from it to the same actor as an uninterrupted run. ``key`` names
    what the run depends on beyond ``config`` and ``label`` (base policy, aircraft, reference).
    """
    from stable_baselines3.common.monitor import Monitor

    model = make_td3(Monitor(make_env()), config)
    callback = CurveCallback(label, config.timesteps, make_env(), config.eval_every)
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
    env: Any = model.get_env().envs[0].unwrapped  # type: ignore[union-attr]
    return {
        "policy": model.policy.state_dict(), "actor_optimiser": model.actor.optimizer.state_dict(),
        "critic_optimiser": model.critic.optimizer.state_dict(),
        "buffer": {"pos": buffer.pos, "full": buffer.full,
                   **{name: torch.from_numpy(getattr(buffer, name)[:filled].copy()) for name in _BUFFER_FIELDS}},
        "num_timesteps": model.num_timesteps, "n_updates": model._n_updates, "episode_num": model._episode_num,
        "noise": {"rng": noise.rng.bit_generator.state, "state": torch.from_numpy(noise.state.copy()),
                  "steps": noise.steps},
        "torch_rng": torch.get_rng_state(), "numpy_rng": checkpoint_store.numpy_global_state(),
        "python_rng": random.getstate(), "env_rng": env.reset_rng_state,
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
    vec.reset()  # spends the seed SB3 gave the environment at construction
    vec.envs[0].unwrapped.np_random.bit_generator.state = state["env_rng"]
    obs, _ = vec.envs[0].reset()  # the episode that began at the saved boundary, drawn again
    model._last_obs = np.asarray(obs)[None].copy()
    callback.restore(state["callback"], state["seconds"])
    torch.set_rng_state(state["torch_rng"])
    checkpoint_store.set_numpy_global_state(state["numpy_rng"])
    random.setstate(state["python_rng"])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def actor_network(net_arch: tuple[int, ...]) -> nn.Sequential:
    """The layout of SB3's TD3 actor (``mu``): Linear-ReLU ... Linear-Tanh, for loading its state dict."""
    layers: list[nn.Module] = []
    width = N_OBSERVATIONS
    for hidden in net_arch:
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    layers += [nn.Linear(width, 4), nn.Tanh()]
    return nn.Sequential(*layers)


def save_residual(model: TD3, directory: Path, card: dict[str, Any]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    with atomic_path(directory / ACTOR_FILE) as tmp:
        torch.save(model.actor.mu.state_dict(), tmp)
    with atomic_path(directory / SB3_FILE) as tmp:
        model.save(str(tmp.with_suffix(".zip")))
        tmp.with_suffix(".zip").replace(tmp)
    full = {**card, "actor_sha256": _sha256(directory / ACTOR_FILE), "td3_zip_sha256": _sha256(directory / SB3_FILE)}
    with atomic_path(directory / CARD_FILE) as tmp:
        tmp.write_text(json.dumps(full, indent=2, sort_keys=True, default=str) + "\n")
    return directory


def load_residual(directory: Path) -> tuple[nn.Sequential, dict[str, Any]]:
    """The residual actor of a model directory, after checking its SHA-256 against the card."""
    state, card = load_verified_state(directory, ACTOR_FILE, "actor_sha256", "residual model")
    actor = actor_network(tuple(card["net_arch"]))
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
    """Base policy + ``c_rl`` x residual actor as an evaluator :class:`Controller` (the same observation and
    timing as :class:`pilotcore.learn.env.ManeuverTrackingEnv`); a None base holds the trim command."""

    def __init__(self, base_policy: Any, actor: nn.Module | None, reference: FloatArray, config: EnvConfig) -> None:
        self.base = WindowPolicyController(base_policy, config.period_s) if base_policy is not None else None
        self.actor, self.raw_reference, self.config = actor, reference, config
        self.every, self.n_steps, self.step = 1, 1, 0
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
        self.step = 0

    def __call__(self, aircraft: Any, omega_ref: FloatArray, omega_dot_ref: FloatArray, throttle_ref: FloatArray,
                 dt_s: float) -> tuple[FloatArray, FloatArray]:
        if self.base is not None:
            base, _ = self.base(aircraft, omega_ref, omega_dot_ref, throttle_ref, dt_s)
        else:
            base = self.trim
        if self.step % self.every == 0:
            obs = aircraft.observation()
            progress = (self.step // self.every) / self.n_steps
            if self.actor is None:
                residual = np.zeros_like(base)
            else:
                vectors = np.stack([observation_vector(obs[i], omega_ref[i], base[i], progress)
                                    for i in range(len(obs))])
                with torch.no_grad():
                    residual = self.actor(torch.as_tensor(vectors)).numpy().astype(np.float64)
            self.held = np.clip(base + self.config.c_rl * residual, COMMAND_LOW, COMMAND_HIGH)
        self.step += 1
        return self.held, np.ones(len(self.held))


def replace_env(config: AdaptConfig, **changes: Any) -> AdaptConfig:
    return dataclasses.replace(config, env=dataclasses.replace(config.env, **changes))
