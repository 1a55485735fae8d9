"""The paper's pilot policy: a composite LSTM autoencoder (after Laptev et al. 2017) with a prediction head.

An LSTM encoder compresses a window of 50 samples into a latent code (its last hidden state); an LSTM
decoder reconstructs the window from the code (the reconstruction loss makes the code carry the aircraft's
dynamics); a fully connected head maps the code and the current sample to the next normalised commands
(throttle, elevator, aileron, rudder). Transfer learning freezes the LSTM layers and fine-tunes the rest.

Inputs at sample j are the 13 flight states of the 18-column table and the commands of sample j-1
(normalised to [0, 1] with training-split statistics stored in the model): the command being predicted is
never an input. With the paper-sized defaults the model has 1,111,317 parameters, 105,749 of them outside the
LSTMs (paper: 1,080,214 and 103,812; +2.9 % and +1.9 %).
"""

from __future__ import annotations

import hashlib
import json
import typing
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from pilotcore import kernels
from pilotcore.data.io import atomic_path, without_wall_clock
from pilotcore.data.schema import ObsIndex
from pilotcore.errors import PilotcoreError

kernels.hold_torch(torch)

FloatArray = npt.NDArray[np.float64]
STATE_FEATURES = tuple(range(ObsIndex.VT_FPS, ObsIndex.NZ_G + 1))  # vt ... h, nz: 13 columns
N_FEATURES = len(STATE_FEATURES) + 4  # plus the previous normalised commands
N_COMMANDS = 4
WEIGHTS_FILE, CARD_FILE = "weights.pt", "card.json"


@dataclass(frozen=True)
class PolicyArchitecture:
    """Sizes of the composite autoencoder (``params.yaml: bc.architecture``)."""

    window: int = 50
    """Samples per input window (the encoder's sequence length)."""
    encoder_hidden: int = 256
    """Width of the encoder LSTM, which is also the size of the latent code."""
    encoder_layers: int = 2
    """Stacked layers of the encoder LSTM."""
    decoder_hidden: int = 128
    """Width of the decoder LSTM (one layer) that reconstructs the window from the code."""
    head_hidden: tuple[int, ...] = (256, 128)
    """Widths of the head's hidden layers (tanh), from the code and current sample to the four commands."""


class CompositeLSTMPolicy(nn.Module):
    """Window (B, T, F) in [0, 1] -> (next commands (B, 4), reconstruction (B, T, F))."""

    def __init__(self, arch: PolicyArchitecture, feature_min: FloatArray, feature_span: FloatArray) -> None:
        super().__init__()
        self.arch = arch
        self.encoder = nn.LSTM(N_FEATURES, arch.encoder_hidden, num_layers=arch.encoder_layers, batch_first=True)
        self.decoder = nn.LSTM(arch.encoder_hidden, arch.decoder_hidden, batch_first=True)
        self.reconstruct = nn.Linear(arch.decoder_hidden, N_FEATURES)
        layers: list[nn.Module] = []
        width = arch.encoder_hidden + N_FEATURES
        for hidden in arch.head_hidden:
            layers += [nn.Linear(width, hidden), nn.Tanh()]
            width = hidden
        layers.append(nn.Linear(width, N_COMMANDS))
        self.head = nn.Sequential(*layers)
        self.register_buffer("feature_min", torch.as_tensor(feature_min, dtype=torch.float32))
        self.register_buffer("feature_span", torch.as_tensor(feature_span, dtype=torch.float32))

    def forward(self, window: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        latent = self.encoder(window)[0][:, -1]
        repeated = latent[:, None, :].expand(-1, window.shape[1], -1)
        decoded, _ = self.decoder(repeated)
        reconstruction = self.reconstruct(decoded)
        return self._head(latent, window), reconstruction

    def commands(self, window: torch.Tensor) -> torch.Tensor:
        """The commands of :meth:`forward` (the same bits) without the reconstruction: what flying needs."""
        return self._head(self.encoder(window)[0][:, -1], window)

    def _head(self, latent: torch.Tensor, window: torch.Tensor) -> torch.Tensor:
        return typing.cast(torch.Tensor, self.head(torch.cat([latent, window[:, -1]], dim=1)))

    def normalise(self, features: torch.Tensor) -> torch.Tensor:
        lo = typing.cast(torch.Tensor, self.feature_min)
        span = typing.cast(torch.Tensor, self.feature_span)
        return (features - lo) / span

    def freeze_lstms(self) -> None:
        for module in (self.encoder, self.decoder):
            for parameter in module.parameters():
                parameter.requires_grad_(False)


def parameter_counts(model: nn.Module) -> dict[str, int]:
    """total / trainable / frozen, and how many sit in LSTM layers (what transfer learning freezes)."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    lstm = sum(p.numel() for m in model.modules() if isinstance(m, nn.LSTM) for p in m.parameters())
    return {"total": total, "trainable": trainable, "frozen": total - trainable, "lstm": lstm}


def features_from_table(table: FloatArray, limits_deg: FloatArray) -> FloatArray:
    """(K, F) model inputs of an observation table: states, and the previous sample's normalised commands."""
    features: FloatArray = features_from_windows(table[None], limits_deg)[0]
    return features


def features_from_windows(windows: FloatArray, limits_deg: FloatArray) -> FloatArray:
    """:func:`features_from_table` of every window of a batch (N, K, 18) at once."""
    commands = normalised_commands(windows, limits_deg)
    previous = np.concatenate([commands[:, :1], commands[:, :-1]], axis=1)
    return np.concatenate([windows[:, :, list(STATE_FEATURES)], previous], axis=2)


def normalised_commands(table: FloatArray, limits_deg: FloatArray) -> FloatArray:
    """Throttle, and the surfaces over their limits, of a table (..., K, 18): the last axis holds the columns."""
    out = table[..., ObsIndex.THROTTLE : ObsIndex.RUDDER_DEG + 1].copy()
    out[..., 1:] /= limits_deg
    return out


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_model(model: CompositeLSTMPolicy, directory: Path, card: dict[str, Any]) -> Path:
    """State dict (loaded with ``weights_only=True``) and a JSON card that records the weights' SHA-256 (and no
    wall-clock measurement: the same training gives the same card)."""
    directory.mkdir(parents=True, exist_ok=True)
    with atomic_path(directory / WEIGHTS_FILE) as tmp:
        torch.save(model.state_dict(), tmp)
    full = {**without_wall_clock(card), "architecture": asdict(model.arch),
            "weights_sha256": _sha256(directory / WEIGHTS_FILE),
            "kernels": kernels.settings(),
            "parameters": {k: v for k, v in parameter_counts(model).items() if k != "lstm"}}
    with atomic_path(directory / CARD_FILE) as tmp:
        tmp.write_text(json.dumps(full, indent=2, sort_keys=True) + "\n")
    return directory


def load_verified_state(directory: Path, weights_name: str, sha_key: str,
                        what: str = "model") -> tuple[dict[str, Any], dict[str, Any]]:
    """The state dict ``directory/weights_name`` and the card, after checking its SHA-256 against
    ``card[sha_key]``; loaded with ``weights_only=True``: a tampered or pickle-based file is refused."""
    card_path, weights_path = directory / CARD_FILE, directory / weights_name
    if not card_path.exists() or not weights_path.exists():
        raise PilotcoreError(f"{directory}: not a {what} directory (needs {CARD_FILE} and {weights_name})")
    card = json.loads(card_path.read_text())
    if _sha256(weights_path) != card.get(sha_key):
        raise PilotcoreError(f"{weights_path}: SHA-256 does not match {card_path}; refusing a modified model file")
    try:
        state = torch.load(weights_path, weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises UnpicklingError (and others) for anything but plain tensors
        raise PilotcoreError(f"{weights_path}: refused, not a plain state dict ({type(exc).__name__})") from exc
    return state, card


def load_model(directory: Path) -> tuple[CompositeLSTMPolicy, dict[str, Any]]:
    """Load a model directory; a tampered or pickle-based weights file is refused with a clear error."""
    state, card = load_verified_state(directory, WEIGHTS_FILE, "weights_sha256")
    arch = card["architecture"]
    model = CompositeLSTMPolicy(PolicyArchitecture(**{**arch, "head_hidden": tuple(arch["head_hidden"])}),
                                np.zeros(N_FEATURES), np.ones(N_FEATURES))
    model.load_state_dict(state)
    model.eval()
    return model, card
