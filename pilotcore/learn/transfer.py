"""Transfer learning to the target from ONE demonstration (the paper's second step).

The source policy's LSTM layers (encoder and decoder: the learned aircraft dynamics) are frozen and the rest
(the prediction head and the reconstruction layer) fine-tuned on one target demonstration, with early stopping
on a held-out tail of that demonstration. With the LSTMs frozen, the latent code and the decoder's output of
every window never change: they are computed once, and each of the up to 2,000 epochs trains only the small
layers on those cached tensors (:func:`fine_tune`; ``cached=False`` runs the plain full forward pass, the
reference the cached path is tested against).

Options beyond the paper's table, each off by default (``params.yaml: tl``): a per-channel scale and offset between
the source policy's commands and the target's (:class:`AdaptedPolicy`: for a target whose surfaces act more or
less per unit command; with ``adapter: tied`` the frozen encoder also sees the target's past commands mapped back
to the source's), the top encoder LSTM layer unfrozen (held near the source weights by an L2 penalty), and, with
``stop_on: flight``, the whole demo fitted and the epoch kept chosen by closed-loop flights of the target from
validation trims (the caller's ``score``) rather than by a held-out tail.

Beside the TL policy, the comparisons a user needs: the source policy flown zero-shot on the target, the same
architecture trained from scratch on the one demo, the TL policy at the dataset's other target trims, and on
heavier targets (a sweep of the weight increase; +20 % is the updated target of params.yaml, flown by
name in the adapt stage).
"""

from __future__ import annotations

import copy
import hashlib
import json
import sys
import time
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from pilotcore.errors import ConfigError, PilotcoreError
from pilotcore.learn.bc import Windows, make_windows
from pilotcore.learn.cores import torch_threads
from pilotcore.learn.policy import (
    N_COMMANDS,
    N_FEATURES,
    WEIGHTS_FILE,
    CompositeLSTMPolicy,
    PolicyArchitecture,
    load_model,
    load_verified_state,
)

FloatArray = npt.NDArray[np.float64]
ADAPTERS = ("none", "output", "tied")
COMMAND_COLUMNS = slice(N_FEATURES - N_COMMANDS, N_FEATURES)
"""Where the previous sample's commands sit among the model's input features."""


@dataclass(frozen=True)
class TransferConfig:
    """``params.yaml: tl`` (defaults: the paper's table)."""

    source_stage: str = "cdagger"
    """Which source policy is transferred: ``models/<source_stage>/<maneuver>`` (cdagger or bc)."""
    learning_rate: float = 5e-5
    """Adam's step size for fine-tuning the layers outside the frozen LSTMs."""
    batch_size: int = 64
    """Windows per Adam step (fine-tuning)."""
    epochs: int = 2000
    """Most fine-tuning passes over the demo's windows; early stopping (``patience``) may end sooner."""
    patience: int = 200
    """Early stopping: epochs without a better loss on the held-out tail."""
    validation_fraction: float = 0.15
    """The demo's last samples held out for early stopping (a window's length further is dropped as a gap)."""
    scratch_learning_rate: float = 2e-3
    """Adam's step size for the comparison trained from scratch on the one demo (all layers, BC's loop)."""
    scratch_epochs: int = 300
    """Most epochs of the from-scratch comparison."""
    scratch_patience: int = 30
    """Early stopping of the from-scratch comparison: epochs without a better loss on the held-out tail."""
    weight_sweep: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4)
    """Weight increases (fraction of the target's gross weight; inertias scaled alike) the TL policy is flown at."""
    seed: int = 0
    """Seeds torch and the order of the windows in each epoch, for fine-tuning and the from-scratch comparison."""
    adapter: str = "none"
    """``output``: the commands the policy gives are scaled and offset per channel (target = scale x source +
    offset, trained from the identity); ``tied``: also the previous commands it reads are mapped back by the
    inverse (the encoder sees source-like commands); ``none``: the paper's TL."""
    adapter_learning_rate: float = 0.003
    """Adam's step size for the adapter's log-scales and offsets (a scale of 4 is 1.4 in log)."""
    unfreeze: str = "none"
    """``top``: the top layer of the encoder LSTM is fine-tuned too, held near the source by ``unfreeze_penalty``."""
    unfreeze_penalty: float = 1.0
    """Weight of the squared distance of the unfrozen weights from the source's, added to the loss."""
    stop_on: str = "tail"
    """``tail``: early stopping on the demo's held-out tail (the paper's); ``flight``: the whole demo is fitted and
    every ``flight_every`` epochs the policy flies the target from ``flight_trims`` validation trims; the epoch
    kept completes the most of them, then has the lowest median PQR-MSE (epoch 0, the source policy, included)."""
    flight_every: int = 10
    """Epochs between the closed-loop flights of ``stop_on: flight``."""
    flight_patience: int = 20
    """``stop_on: flight``: flights without a better one before fine-tuning stops."""
    flight_trims: int = 4
    """Validation trims of ``stop_on: flight``, drawn in the evaluation envelope with ``flight_seed``."""
    flight_seed: int = 13
    """Seeds the validation trims (apart from the evaluation's off-grid trims, which are the test)."""

    def validate(self, where: str) -> None:
        if self.source_stage not in ("cdagger", "bc"):
            raise ConfigError(f"{where}.source_stage: expected cdagger or bc, got {self.source_stage!r}")
        choices = {"adapter": ADAPTERS, "unfreeze": ("none", "top"), "stop_on": ("tail", "flight")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{where}.{name}: expected one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        for name in ("flight_every", "flight_patience", "flight_trims"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{where}.{name}: must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.adapter_learning_rate < 1.0:
            raise ConfigError(f"{where}.adapter_learning_rate: must be in (0, 1), got {self.adapter_learning_rate!r}")
        if self.unfreeze_penalty < 0.0:
            raise ConfigError(f"{where}.unfreeze_penalty: must be >= 0, got {self.unfreeze_penalty!r}")
        if not 0.05 <= self.validation_fraction <= 0.5:
            raise ConfigError(f"{where}.validation_fraction: must be in [0.05, 0.5], got {self.validation_fraction!r}")
        for name in ("batch_size", "epochs", "patience", "scratch_epochs", "scratch_patience"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{where}.{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("learning_rate", "scratch_learning_rate"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ConfigError(f"{where}.{name}: must be in (0, 1), got {getattr(self, name)!r}")
        if any(not 0.0 <= w <= 1.0 for w in self.weight_sweep):
            raise ConfigError(f"{where}.weight_sweep: fractions must be in [0, 1], got {list(self.weight_sweep)}")


def validation_trims(config: TransferConfig, vt_fps: tuple[float, float], h_ft: tuple[float, float]
                     ) -> list[tuple[float, float]]:
    """``config.flight_trims`` (vt, h) trims uniform in the given ranges (rounded to 1 ft/s and 10 ft), drawn with
    ``config.flight_seed``: where ``stop_on: flight`` chooses the epoch kept."""
    rng = np.random.default_rng(config.flight_seed)
    vt, h = rng.uniform(*vt_fps, config.flight_trims), rng.uniform(*h_ft, config.flight_trims)
    return [(float(round(v)), float(round(a, -1))) for v, a in zip(vt, h, strict=True)]


def demo_windows(observations: FloatArray, window: int, validation_fraction: float) -> tuple[Windows, Windows]:
    """Train windows from the head of one demo, validation windows from its tail (no shared samples)."""
    n = len(observations)
    split = round(n * (1.0 - validation_fraction))
    if split < window + 1 or n - split < window // 2:
        raise ValueError(f"demo of {n} samples is too short for windows of {window} and a held-out tail")
    train = make_windows({"demo": observations[:split]}, ["demo"], window)
    # The tail's windows reach back into the head by up to window - 1 samples: their targets are all unseen.
    validation = make_windows({"demo": observations[split - window + 1 :]}, ["demo"], window)
    return train, validation


def fit_windows(observations: FloatArray, window: int, config: TransferConfig) -> tuple[Windows, Windows | None]:
    """What :func:`fine_tune` fits and stops on: the whole demo and no held-out windows (``stop_on: flight``), else
    :func:`demo_windows`' head and tail."""
    if config.stop_on == "flight":
        return make_windows({"demo": observations}, ["demo"], window), None
    return demo_windows(observations, window, config.validation_fraction)


class CommandAdapter(nn.Module):
    """Per command channel (throttle, elevator, aileron, rudder): target = exp(log_scale) x source + offset."""

    def __init__(self) -> None:
        super().__init__()
        self.log_scale = nn.Parameter(torch.zeros(N_COMMANDS))
        self.offset = nn.Parameter(torch.zeros(N_COMMANDS))

    def to_target(self, commands: torch.Tensor) -> torch.Tensor:
        return torch.exp(self.log_scale) * commands + self.offset

    def to_source(self, commands: torch.Tensor) -> torch.Tensor:
        return (commands - self.offset) * torch.exp(-self.log_scale)


class AdaptedPolicy(CompositeLSTMPolicy):
    """A composite LSTM policy flying the target through a :class:`CommandAdapter`: its commands go out scaled and
    offset, and (``tied``) the previous commands in its window come in mapped back to the source's."""

    def __init__(self, arch: PolicyArchitecture, feature_min: FloatArray, feature_span: FloatArray,
                 mode: str) -> None:
        super().__init__(arch, feature_min, feature_span)
        if mode not in ADAPTERS[1:]:
            raise ValueError(f"adapter: expected output or tied, got {mode!r}")
        self.mode = mode
        self.adapter = CommandAdapter()

    def source_window(self, window: torch.Tensor) -> torch.Tensor:
        """The normalised window as the source policy would see it (the identity but for ``tied``)."""
        if self.mode != "tied":
            return window
        lo = typing.cast(torch.Tensor, self.feature_min)[COMMAND_COLUMNS]
        span = typing.cast(torch.Tensor, self.feature_span)[COMMAND_COLUMNS]
        mapped = (self.adapter.to_source(window[..., COMMAND_COLUMNS] * span + lo) - lo) / span
        return torch.cat([window[..., : COMMAND_COLUMNS.start], mapped], dim=-1)

    def forward(self, window: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        commands, reconstruction = super().forward(self.source_window(window))
        return self.adapter.to_target(commands), reconstruction

    def commands(self, window: torch.Tensor) -> torch.Tensor:
        return self.adapter.to_target(super().commands(self.source_window(window)))


def with_adapter(model: CompositeLSTMPolicy, mode: str) -> AdaptedPolicy:
    """``model``'s weights in an :class:`AdaptedPolicy` whose adapter starts at the identity."""
    buffers = dict(model.named_buffers())
    adapted = AdaptedPolicy(model.arch, buffers["feature_min"].numpy(), buffers["feature_span"].numpy(), mode)
    missing, unexpected = adapted.load_state_dict(model.state_dict(), strict=False)
    assert not unexpected and all(name.startswith("adapter.") for name in missing)
    adapted.train(model.training)
    return adapted


def load_transferred(directory: Path) -> tuple[CompositeLSTMPolicy, dict[str, Any]]:
    """:func:`~pilotcore.learn.policy.load_model`, also for a TL policy with a command adapter (its card's
    ``command_adapter``); the weights' SHA-256 checked and loaded with ``weights_only=True`` alike."""
    mode = _card_adapter(directory)
    if mode is None:
        return load_model(directory)
    state, card = load_verified_state(directory, WEIGHTS_FILE, "weights_sha256")
    arch = card["architecture"]
    model = AdaptedPolicy(PolicyArchitecture(**{**arch, "head_hidden": tuple(arch["head_hidden"])}),
                          np.zeros(N_FEATURES), np.ones(N_FEATURES), mode)
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise PilotcoreError(f"{directory}: its weights do not match its card's architecture and adapter "
                             f"({str(exc).splitlines()[0]})") from None
    model.eval()
    return model, card


def _card_adapter(directory: Path) -> str | None:
    path = directory / "card.json"
    if not path.is_file():
        return None  # load_model names what is missing
    try:
        mode = json.loads(path.read_text()).get("command_adapter")
    except json.JSONDecodeError as exc:
        raise PilotcoreError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if mode is not None and mode not in ADAPTERS[1:]:
        raise PilotcoreError(f"{path}: command_adapter must be output or tied, got {mode!r}")
    return typing.cast(str | None, mode)


def adapter_summary(model: CompositeLSTMPolicy) -> dict[str, list[float]] | None:
    """The fitted adapter's scale and offset per command channel (None without one)."""
    if not isinstance(model, AdaptedPolicy):
        return None
    with torch.no_grad():
        return {"scale": torch.exp(model.adapter.log_scale).tolist(), "offset": model.adapter.offset.tolist()}


def trainable_names(model: CompositeLSTMPolicy) -> list[str]:
    return [name for name, p in model.named_parameters() if p.requires_grad]


class _Cached:
    """The frozen part's outputs for a set of windows: latent code, decoder output, and the normalised input."""

    def __init__(self, model: CompositeLSTMPolicy, windows: Windows) -> None:
        with torch.no_grad():
            self.x = model.normalise(torch.as_tensor(windows.inputs, dtype=torch.float32))
            encoded, _ = model.encoder(self.x)
            self.latent = encoded[:, -1].contiguous()
            repeated = self.latent[:, None, :].expand(-1, self.x.shape[1], -1)
            self.decoded, _ = model.decoder(repeated)
        self.y = torch.as_tensor(windows.targets, dtype=torch.float32)

    def loss(self, model: CompositeLSTMPolicy, idx: torch.Tensor | slice, weight: float) -> torch.Tensor:
        x = self.x[idx]
        commands = model.head(torch.cat([self.latent[idx], x[:, -1]], dim=1))
        if isinstance(model, AdaptedPolicy):
            commands = model.adapter.to_target(commands)
        reconstruction = model.reconstruct(self.decoded[idx])
        return torch.mean((commands - self.y[idx]) ** 2) + weight * torch.mean((reconstruction - x) ** 2)


def _full_loss(model: CompositeLSTMPolicy, windows: Windows, idx: Any, weight: float) -> torch.Tensor:
    x = model.normalise(torch.as_tensor(windows.inputs[idx], dtype=torch.float32))
    y = torch.as_tensor(windows.targets[idx], dtype=torch.float32)
    commands, reconstruction = model(x)
    seen = model.source_window(x).detach() if isinstance(model, AdaptedPolicy) else x
    return torch.mean((commands - y) ** 2) + weight * torch.mean((reconstruction - seen) ** 2)


def transfer_model(source: CompositeLSTMPolicy, config: TransferConfig) -> CompositeLSTMPolicy:
    """The model :func:`fine_tune` trains: ``source`` itself, or in an :class:`AdaptedPolicy` (``config.adapter``)."""
    return source if config.adapter == "none" else with_adapter(source, config.adapter)


def _top_layer(model: CompositeLSTMPolicy) -> list[nn.Parameter]:
    suffix = f"_l{model.arch.encoder_layers - 1}"
    return [p for name, p in model.encoder.named_parameters() if name.endswith(suffix)]


def _ranked(found: dict[str, Any]) -> tuple[float, float]:
    pqr = float(found["pqr_mse"])
    return float(found["completed"]), -pqr if np.isfinite(pqr) else -float("inf")


def fine_tune(model: CompositeLSTMPolicy, train: Windows, validation: Windows | None, config: TransferConfig,
              reconstruction_weight: float = 1.0, cached: bool = True, label: str = "tl", threads: int = 2,
              score: Callable[[CompositeLSTMPolicy], dict[str, Any]] | None = None) -> dict[str, Any]:
    """Freeze the LSTMs (but the top encoder layer with ``unfreeze: top``) and fit the rest with Adam on ``train``;
    the model ends with its best weights. Early stopping on ``validation`` (``stop_on: tail``) or on ``score``
    (``stop_on: flight``: ``score(model)`` flies it and gives ``completed``, a rate, and ``pqr_mse``). ``cached``
    runs the frozen layers once where nothing before the head trains (the fast path); False is the plain path."""
    by_flight = config.stop_on == "flight"
    if by_flight and score is None:
        raise ValueError("stop_on: flight needs a score")
    if not by_flight and validation is None:
        raise ValueError("stop_on: tail needs validation windows")
    torch.manual_seed(config.seed)
    torch.set_num_threads(torch_threads(threads))
    model.freeze_lstms()
    unfrozen = _top_layer(model) if config.unfreeze == "top" else []
    for parameter in unfrozen:
        parameter.requires_grad_(True)
    anchors = [p.detach().clone() for p in unfrozen]
    model.train()
    rng = np.random.default_rng(config.seed)
    adapter = list(model.adapter.parameters()) if isinstance(model, AdaptedPolicy) else []
    rest = [p for p in model.parameters() if p.requires_grad and all(p is not a for a in adapter)]
    groups: list[dict[str, Any]] = [{"params": rest, "lr": config.learning_rate}]
    if adapter:
        groups.append({"params": adapter, "lr": config.adapter_learning_rate})
    optimiser = torch.optim.Adam(groups)
    cacheable = cached and not unfrozen and not (isinstance(model, AdaptedPolicy) and model.mode == "tied")
    train_cache = _Cached(model, train) if cacheable else None
    val_cache = _Cached(model, validation) if cacheable and validation is not None else None
    best: tuple[float, ...] = (-float("inf"),)
    best_state, stale, history, flights = copy.deepcopy(model.state_dict()), 0, [], []

    def fly(epoch: int) -> bool:
        """Score the model as it is; True when it is the best so far."""
        assert score is not None
        model.eval()
        found = score(model)
        model.train()
        flights.append({"epoch": epoch, "completed": float(found["completed"]), "pqr_mse": float(found["pqr_mse"])})
        print(f"[{label}] flight at epoch {epoch}: completed {found['completed']:.0%}, "
              f"PQR-MSE {found['pqr_mse']:.4g}", file=sys.stderr, flush=True)
        return _ranked(found) > best

    if by_flight and fly(0):
        best = _ranked(flights[-1])
    start = time.perf_counter()
    n = len(train.inputs)
    for epoch in range(config.epochs):
        order = torch.as_tensor(rng.permutation(n))
        running = 0.0
        for b in range(0, n, config.batch_size):
            idx = order[b : b + config.batch_size]
            if train_cache is not None:
                loss = train_cache.loss(model, idx, reconstruction_weight)
            else:
                loss = _full_loss(model, train, idx.numpy(), reconstruction_weight)
            if anchors:
                loss = loss + config.unfreeze_penalty * sum(
                    torch.sum((p - a) ** 2) for p, a in zip(unfrozen, anchors, strict=True))
            optimiser.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            running += float(loss.detach()) * len(idx)
        val = float("nan")
        if validation is not None and len(validation.inputs):
            with torch.no_grad():
                val = float(val_cache.loss(model, slice(None), reconstruction_weight) if val_cache is not None
                            else _full_loss(model, validation, slice(None), reconstruction_weight))
        history.append({"epoch": epoch + 1, "train_loss": running / n, "validation_loss": val})
        if (epoch + 1) % 100 == 0 or epoch == 0:
            print(f"[{label}] epoch {epoch + 1}/{config.epochs} train {running / n:.5f} val {val:.5f}",
                  file=sys.stderr, flush=True)
        if by_flight:
            if (epoch + 1) % config.flight_every and epoch + 1 != config.epochs:
                continue
            improved = fly(epoch + 1)
            rank: tuple[float, ...] = _ranked(flights[-1])
        else:
            rank = (-val,)
            improved = rank[0] > best[0] + 1e-9
        if improved:
            best, stale = rank, 0
            best_state = copy.deepcopy(model.state_dict())
        else:
            stale += 1
            if stale >= (config.flight_patience if by_flight else config.patience):
                break
    model.load_state_dict(best_state)
    model.eval()
    seconds = time.perf_counter() - start
    kept = max(flights, key=_ranked) if flights else None
    out = {"history": history, "best_validation_loss": -best[0] if not by_flight else float("nan"),
           "epochs_run": len(history), "train_seconds": seconds,
           "windows": {"train": n, "validation": 0 if validation is None else len(validation.inputs)}}
    if by_flight:
        out |= {"flights": flights, "kept_epoch": kept["epoch"] if kept else 0}
    if unfrozen:
        out["unfrozen_distance"] = float(sum(torch.sum((p.detach() - a) ** 2) for p, a in zip(unfrozen, anchors,
                                                                                              strict=True)))
    summary = adapter_summary(model)
    if summary is not None:
        out["adapter"] = summary
    return out


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


