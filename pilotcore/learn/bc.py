"""Behaviour cloning on the sweep lake: windows, a 70/25/5 split by rollout, Adam, early stopping, a card.

Windows come straight from the Parquet lake through polars (no pandas): every rollout of a maneuver gives
one window per sample (the first ``window - 1`` samples excepted), the target being that sample's command.
The split is by rollout, so no window of a validation or test rollout is ever trained on. Loss: MSE of the
predicted normalised commands plus ``reconstruction_weight`` times the MSE of the window reconstruction.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl
import torch

from pilotcore import hold, kernels
from pilotcore.data.schema import N_LABELLED_COLUMNS, OBSERVATION_COMMANDS, ROLLOUT_LABELS
from pilotcore.errors import ConfigError
from pilotcore.learn import checkpoint as checkpoint_store
from pilotcore.learn import cores
from pilotcore.learn.policy import (
    N_FEATURES,
    CompositeLSTMPolicy,
    PolicyArchitecture,
    features_from_table,
    features_from_windows,
    parameter_counts,
)

FloatArray = npt.NDArray[np.float64]
SOURCE_LIMITS_DEG = np.array([25.0, 21.5, 30.0])
LABELLED_WIDTH = N_LABELLED_COLUMNS
"""Rollout columns (18 + 4 references/lambda) plus 4 expert-label columns."""


@dataclass(frozen=True)
class BCConfig:
    """``params.yaml: bc``."""

    architecture: PolicyArchitecture = field(default_factory=PolicyArchitecture)
    """Sizes of the composite autoencoder (``bc.architecture``)."""
    epochs: int = 30
    """Most training passes over the windows; early stopping (``patience``) may end sooner."""
    batch_size: int = 64
    """Windows per Adam step."""
    learning_rate: float = 1e-3
    """Adam's step size."""
    patience: int = 4
    """Early stopping: epochs without a better validation loss."""
    reconstruction_weight: float = 1.0
    """Weight of the window-reconstruction MSE added to the command MSE in the loss."""
    seed: int = 0
    """Seeds the split by rollout, the initial weights and the order of the windows in each epoch."""
    bf16: bool = False
    """bfloat16 autocast (AMX on these CPUs), with the native kernels only; measured in ``pilot bench bc``."""
    threads: int = 1
    """Torch threads for training (fixed: another count rounds differently)."""


@dataclass
class Windows:
    inputs: FloatArray
    """(W, T, F) raw features."""
    targets: FloatArray
    """(W, 4) normalised commands."""
    rollouts: list[str]
    """The rollout id of each window, one per row of ``inputs``."""


def load_rollouts(lake: Path, maneuver: str) -> dict[str, FloatArray]:
    """Rollout id -> (K, 22) table of one maneuver, in time order."""
    frame = (pl.scan_parquet(str(lake / f"maneuver={maneuver}" / "**" / "*.parquet"), hive_partitioning=False)
             .sort(["rollout_id", "t_s"]).collect())
    numeric = [c for c in frame.columns if c != "rollout_id"]
    out = {}
    for (rollout_id,), group in frame.group_by("rollout_id", maintain_order=True):
        out[str(rollout_id)] = group.select(numeric).to_numpy().astype(np.float64)
    return out


def data_hash(lake: Path, maneuver: str) -> str:
    digest = hashlib.sha256()
    for path in sorted((lake / f"maneuver={maneuver}").rglob("*.parquet")):
        digest.update(str(path.relative_to(lake)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def split_rollouts(ids: list[str], seed: int) -> dict[str, list[str]]:
    """70/25/5 by rollout (at least one rollout in validation; test only when there are enough)."""
    order = list(np.random.default_rng(seed).permutation(sorted(ids)))
    n = len(order)
    n_test = round(0.05 * n) if n >= 10 else (1 if n >= 5 else 0)
    n_val = max(1, round(0.25 * n))
    return {"test": order[:n_test], "validation": order[n_test:n_test + n_val], "train": order[n_test + n_val:]}


def make_windows(tables: dict[str, FloatArray], ids: list[str], window: int) -> Windows:
    inputs, targets, owners = [], [], []
    for rollout_id in ids:
        table = tables[rollout_id]
        if len(table) < window:
            continue
        features = features_from_table(table, SOURCE_LIMITS_DEG)
        view = np.lib.stride_tricks.sliding_window_view(features, window, axis=0).transpose(0, 2, 1)
        inputs.append(view)
        # C-DAgger tables carry the expert's labels after the 22 rollout columns; BC tables are the expert's own.
        labelled = table.shape[1] >= LABELLED_WIDTH
        commands = table[:, ROLLOUT_LABELS] if labelled else table[:, OBSERVATION_COMMANDS]
        targets.append((commands / np.array([1.0, *SOURCE_LIMITS_DEG]))[window - 1 :])
        owners += [rollout_id] * len(view)
    if not inputs:
        return Windows(np.zeros((0, window, N_FEATURES)), np.zeros((0, 4)), [])
    return Windows(np.concatenate(inputs), np.concatenate(targets), owners)


def training_device() -> torch.device:
    """Where :func:`fit` trains: ``PILOT_DEVICE`` (``cpu``, ``cuda``, ``cuda:1``) or, when it is unset, the
    first GPU torch sees, else the CPU. The trained model always comes back on the CPU (rollouts run there)."""
    name = os.environ.get("PILOT_DEVICE", "").strip()
    if not name:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"PILOT_DEVICE: '{name}' is not a torch device (cpu, cuda, cuda:0)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"PILOT_DEVICE: '{name}' asked for, but torch sees no GPU on this machine")
    return device


def _loss(model: CompositeLSTMPolicy, x: torch.Tensor, y: torch.Tensor, weight: float, bf16: bool) -> torch.Tensor:
    with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=bf16):
        commands, reconstruction = model(x)
    prediction = torch.mean((commands.float() - y) ** 2)
    return prediction + weight * torch.mean((reconstruction.float() - x) ** 2)


def evaluate_loss(model: CompositeLSTMPolicy, windows: Windows, config: BCConfig) -> float:
    if not len(windows.inputs):
        return float("nan")
    model.eval()
    device = next(model.parameters()).device
    total = 0.0
    with torch.no_grad():
        for start in range(0, len(windows.inputs), 1024):
            x = model.normalise(torch.as_tensor(windows.inputs[start : start + 1024], dtype=torch.float32,
                                                device=device))
            y = torch.as_tensor(windows.targets[start : start + 1024], dtype=torch.float32, device=device)
            total += float(_loss(model, x, y, config.reconstruction_weight, config.bf16)) * len(x)
    return total / len(windows.inputs)


def fit(model: CompositeLSTMPolicy, train: Windows, validation: Windows, config: BCConfig,
        label: str = "bc", checkpoint: Path | None = None) -> dict[str, Any]:
    """Adam with early stopping on the validation loss; the model ends with its best weights.

    With ``checkpoint``, the state after every epoch (weights, optimiser, RNGs, history) is saved there and
    a run killed part-way resumes from the last epoch to the same weights as an uninterrupted run.
    """
    if config.bf16 and not kernels.bfloat16_allowed():
        print(f"[{label}] bfloat16 autocast needs the native kernels ({kernels.MODE_VARIABLE}=native); "
              "training in float32", file=sys.stderr, flush=True)
        config = dataclasses.replace(config, bf16=False)
    torch.manual_seed(config.seed)
    torch.set_num_threads(cores.torch_threads(config.threads))
    device = training_device()
    model.to(device)
    rng = np.random.default_rng(config.seed)
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.learning_rate)
    x_all = model.normalise(torch.as_tensor(train.inputs, dtype=torch.float32, device=device))
    y_all = torch.as_tensor(train.targets, dtype=torch.float32, device=device)
    best, best_state, stale, history, seconds_before = float("inf"), None, 0, [], 0.0
    finished = False
    key = checkpoint_store.run_key([dataclasses.asdict(config), label, model.arch.__dict__], train.inputs,
                                   train.targets, validation.inputs, validation.targets) if checkpoint else ""
    saved = checkpoint_store.load(checkpoint, key, label)
    if saved is not None:
        model.load_state_dict(saved["model"])
        optimiser.load_state_dict(saved["optimiser"])
        rng.bit_generator.state = saved["rng"]
        torch.set_rng_state(saved["torch_rng"])
        best, best_state, stale = saved["best"], saved["best_state"], saved["stale"]
        history, seconds_before, finished = saved["history"], saved["seconds"], saved["finished"]
        print(f"[{label}] resumed from {checkpoint} after epoch {len(history)}", file=sys.stderr, flush=True)
    start = time.perf_counter()
    for epoch in range(len(history), 0 if finished else config.epochs):
        model.train()
        order = torch.as_tensor(rng.permutation(len(x_all)), device=device)
        running = 0.0
        for b in range(0, len(order), config.batch_size):
            idx = order[b : b + config.batch_size]
            loss = _loss(model, x_all[idx], y_all[idx], config.reconstruction_weight, config.bf16)
            optimiser.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            running += float(loss.detach()) * len(idx)
        val = evaluate_loss(model, validation, config)
        history.append({"epoch": epoch + 1, "train_loss": running / len(x_all), "validation_loss": val})
        print(f"[{label}] epoch {epoch + 1}/{config.epochs} train {running / len(x_all):.5f} val {val:.5f}",
              file=sys.stderr, flush=True)
        if val < best - 1e-7:
            best, stale = val, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
        finished = stale >= config.patience or epoch + 1 == config.epochs
        if checkpoint is not None:
            checkpoint_store.save(checkpoint, key, {
                "model": model.state_dict(), "optimiser": optimiser.state_dict(), "rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(), "best": best, "best_state": best_state, "stale": stale,
                "history": history, "seconds": seconds_before + time.perf_counter() - start,
                "finished": finished})
            hold.point("bc-epoch", len(history))
        if finished:
            break
    if best_state is not None:
        model.load_state_dict(best_state)
    model.to("cpu")
    seconds = seconds_before + time.perf_counter() - start
    return {"history": history, "best_validation_loss": best, "epochs_run": len(history), "train_seconds": seconds,
            "windows_per_s": len(x_all) * len(history) / max(seconds, 1e-9), "device": str(device)}


def normaliser(train: Windows) -> tuple[FloatArray, FloatArray]:
    """Per-feature min and span of the training windows (span 1 for a constant feature)."""
    flat = train.inputs.reshape(-1, N_FEATURES)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    span = np.where(hi - lo > 1e-9, hi - lo, 1.0)
    return lo, span


def train_policy(lake: Path, maneuver: str, config: BCConfig,
                 checkpoint: Path | None = None) -> tuple[CompositeLSTMPolicy, dict[str, Any]]:
    """Windows from the lake, split by rollout, fit (resumable at ``checkpoint``); the model and its card."""
    tables = load_rollouts(lake, maneuver)
    split = split_rollouts(list(tables), config.seed)
    if not split["train"]:
        raise ConfigError(f"sweep.grid: {len(tables)} completed {maneuver} rollout(s) in {lake}; behaviour cloning "
                          "splits by rollout and needs at least 2 (one to train on, one to validate)")
    window = config.architecture.window
    data = {name: make_windows(tables, ids, window) for name, ids in split.items()}
    lo, span = normaliser(data["train"])
    torch.manual_seed(config.seed)
    model = CompositeLSTMPolicy(config.architecture, lo, span)
    result = fit(model, data["train"], data["validation"], config, label=f"bc {maneuver}", checkpoint=checkpoint)
    result["test_loss"] = evaluate_loss(model, data["test"], config)
    card = {
        "stage": "bc", "maneuver": maneuver, "data_hash": data_hash(lake, maneuver), "split": split,
        "windows": {k: len(v.inputs) for k, v in data.items()},
        "normalisation": {"feature_min": lo.tolist(), "feature_span": span.tolist()},
        "params": dataclasses.asdict(config), "training": result, "counts": parameter_counts(model),
    }
    return model, card


class TorchPolicy:
    """A trained model as the evaluator's policy: observation windows (N, T+1, 18) -> commands (N, 4)."""

    def __init__(self, model: CompositeLSTMPolicy, limits_deg: FloatArray = SOURCE_LIMITS_DEG) -> None:
        self.model = model.eval()
        self.limits = limits_deg
        self.window_rows = model.arch.window + 1

    def __call__(self, observations: FloatArray) -> FloatArray:
        feats = features_from_windows(observations, self.limits)[:, 1:]
        with torch.no_grad(), cores.one_thread():
            commands = self.model.commands(self.model.normalise(torch.as_tensor(feats, dtype=torch.float32)))
        return np.asarray(commands.numpy(), dtype=np.float64)

    def rows(self, observations: FloatArray, rows: npt.NDArray[np.intp]) -> FloatArray:
        """The commands of ``rows`` (sorted) of the batch, each bit for bit what the whole batch gives it
        (:func:`~pilotcore.learn.cores.row_subset_layout`), for the cost of those rows only."""
        layout = cores.row_subset_layout(len(observations), rows)
        if layout is None:
            return self(observations)[rows]
        stack, size = layout
        out = self(observations[stack])
        blocked = len(observations) - len(observations) % 4
        head = rows < blocked
        picked = np.empty((len(rows), out.shape[1]))
        picked[head] = out[: int(head.sum())]
        picked[~head] = out[size + rows[~head] - blocked]
        return picked


