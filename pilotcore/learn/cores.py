"""How many torch threads a training process uses when it shares the machine's cores with others."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch

from pilotcore import kernels


def torch_threads(requested: int) -> int:
    """``requested`` (params.yaml). With the native kernels it is capped by ``PILOT_TORCH_THREADS`` when this
    process shares the cores with others (the flows' per-maneuver worker processes set it from the core count);
    the portable kernels keep ``requested`` on every machine, since a reduction split over another number of
    threads rounds differently."""
    cap = os.environ.get("PILOT_TORCH_THREADS", "").strip()
    if kernels.portable() or not cap.isdigit():
        return max(1, requested)
    return max(1, min(requested, int(cap)))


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
