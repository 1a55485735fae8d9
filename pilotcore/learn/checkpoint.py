"""Training checkpoints that let a killed run resume to the same result as an uninterrupted one.

A checkpoint is one ``torch.save`` file of plain state (state dicts, RNG states, counters), written
atomically and read back with ``weights_only=True``; it carries a ``key`` (a hash of everything the run
depends on) and is ignored when the key differs, so a changed config or dataset never resumes from a stale
file. Checkpoints live under ``.checkpoints/`` (not a DVC output: DVC empties outputs before a stage runs).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pilotcore.data.io import atomic_path

CHECKPOINT_ROOT = Path(".checkpoints")


def run_key(config: Any, *arrays: np.ndarray) -> str:
    """SHA-256 of a JSON-able config and the bytes of the arrays a run trains on."""
    digest = hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode())
    for array in arrays:
        digest.update(str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def save(path: Path, key: str, state: dict[str, Any]) -> None:
    """Write ``state`` under ``key`` atomically (temporary name, fsync, rename)."""
    with atomic_path(path) as tmp:
        torch.save({"key": key, **state}, tmp)


def load(path: Path | None, key: str, label: str) -> dict[str, Any] | None:
    """The checkpoint at ``path`` if it exists and was written for ``key``; else None (a fresh start)."""
    if path is None or not path.exists():
        return None
    state = torch.load(path, weights_only=True)
    if not isinstance(state, dict) or state.get("key") != key:
        print(f"[{label}] checkpoint {path} is from another config or dataset: starting afresh",
              file=sys.stderr, flush=True)
        return None
    return state


def numpy_global_state() -> dict[str, Any]:
    """``np.random.get_state()`` as plain types (``weights_only`` loads them)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002 (SB3 uses it)
    return {"name": name, "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached": float(cached)}


def set_numpy_global_state(state: dict[str, Any]) -> None:
    keys = state["keys"].numpy().astype(np.uint32)
    np.random.set_state((state["name"], keys, state["pos"], state["has_gauss"], state["cached"]))  # noqa: NPY002
