"""How many torch threads a training process uses when it shares the machine's cores with others."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch


def torch_threads(requested: int) -> int:
    """``requested`` (params.yaml), capped by ``PILOT_TORCH_THREADS`` when this process shares the cores with
    others (the flows' per-maneuver worker processes set it). The quick-profile policy trains to the same bits on
    one and two threads (measured), so the cap changes the speed, not the weights."""
    cap = os.environ.get("PILOT_TORCH_THREADS", "").strip()
    return max(1, min(requested, int(cap))) if cap.isdigit() else requested


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Torch on one thread inside the block: policy inference gives the same bits in every process layout (for a
    batch of 10 aircraft two threads differ from one in the 8th digit, measured, and C-DAgger amplifies it)."""
    before = torch.get_num_threads()
    if before != 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if before != 1:
            torch.set_num_threads(before)
