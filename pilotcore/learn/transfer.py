"""Transfer learning to the target from ONE demonstration (the paper's second step).

The source policy's LSTM layers (encoder and decoder: the learned aircraft dynamics) are frozen and the rest
(the prediction head and the reconstruction layer) fine-tuned on one target demonstration, with early stopping
on a held-out tail of that demonstration. With the LSTMs frozen, the latent code and the decoder's output of
every window never change: they are computed once, and each of the up to 2,000 epochs trains only the small
layers on those cached tensors (:func:`fine_tune`; ``cached=False`` runs the plain full forward pass, the
reference the cached path is tested against).

Beside the TL policy, the comparisons a user needs: the source policy flown zero-shot on the target, the same
architecture trained from scratch on the one demo, the TL policy at the dataset's other target trims, and on
heavier targets (a sweep of the weight increase; +20 % is the updated target of params.yaml, flown by
name in the adapt stage).
"""

from __future__ import annotations

import copy
import hashlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from pilotcore.errors import ConfigError
from pilotcore.learn.bc import Windows, make_windows
from pilotcore.learn.cores import torch_threads
from pilotcore.learn.policy import CompositeLSTMPolicy

FloatArray = npt.NDArray[np.float64]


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

    def validate(self, where: str) -> None:
        if self.source_stage not in ("cdagger", "bc"):
            raise ConfigError(f"{where}.source_stage: expected cdagger or bc, got {self.source_stage!r}")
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
        reconstruction = model.reconstruct(self.decoded[idx])
        return torch.mean((commands - self.y[idx]) ** 2) + weight * torch.mean((reconstruction - x) ** 2)


def _full_loss(model: CompositeLSTMPolicy, windows: Windows, idx: Any, weight: float) -> torch.Tensor:
    x = model.normalise(torch.as_tensor(windows.inputs[idx], dtype=torch.float32))
    y = torch.as_tensor(windows.targets[idx], dtype=torch.float32)
    commands, reconstruction = model(x)
    return torch.mean((commands - y) ** 2) + weight * torch.mean((reconstruction - x) ** 2)


def fine_tune(model: CompositeLSTMPolicy, train: Windows, validation: Windows, config: TransferConfig,
              reconstruction_weight: float = 1.0, cached: bool = True, label: str = "tl",
              threads: int = 2) -> dict[str, Any]:
    """Freeze the LSTMs and fit the rest with Adam on ``train``, early-stopped on ``validation``; the model ends
    with its best weights. ``cached`` runs the frozen layers once (the fast path); False is the plain path."""
    torch.manual_seed(config.seed)
    torch.set_num_threads(torch_threads(threads))
    model.freeze_lstms()
    model.train()
    rng = np.random.default_rng(config.seed)
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.learning_rate)
    train_cache = _Cached(model, train) if cached else None
    val_cache = _Cached(model, validation) if cached else None
    best, best_state, stale, history = float("inf"), copy.deepcopy(model.state_dict()), 0, []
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
            optimiser.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            running += float(loss.detach()) * len(idx)
        with torch.no_grad():
            val = float(val_cache.loss(model, slice(None), reconstruction_weight) if val_cache is not None
                        else _full_loss(model, validation, slice(None), reconstruction_weight))
        history.append({"epoch": epoch + 1, "train_loss": running / n, "validation_loss": val})
        if (epoch + 1) % 100 == 0 or epoch == 0:
            print(f"[{label}] epoch {epoch + 1}/{config.epochs} train {running / n:.5f} val {val:.5f}",
                  file=sys.stderr, flush=True)
        if val < best - 1e-9:
            best, stale = val, 0
            best_state = copy.deepcopy(model.state_dict())
        else:
            stale += 1
            if stale >= config.patience:
                break
    model.load_state_dict(best_state)
    model.eval()
    seconds = time.perf_counter() - start
    return {"history": history, "best_validation_loss": best, "epochs_run": len(history), "train_seconds": seconds,
            "windows": {"train": n, "validation": len(validation.inputs)}}


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


