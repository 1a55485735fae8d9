"""How torch runs here: the threads a process uses when it shares the machine's cores with others, and how a
batch is cut to the rows still needed without changing a bit of them."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt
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


def row_subset_layout(n: int, rows: npt.NDArray[np.intp]) -> tuple[npt.NDArray[np.intp], int] | None:
    """How to run a torch model on only ``rows`` (sorted) of an ``n``-row batch so that each row gets the very bits
    it gets in the whole batch: ``(stack, size)``, the rows of the batch to stack in order, and ``size``, where the
    whole batch's last ``n % 4`` rows begin in the stack when they are in it. The output for a needed row ``r`` is
    then stack row ``rows[rows < n - n % 4].index(r)`` below ``size`` and ``size + r - (n - n % 4)`` above. None when
    the whole batch is to be run: the native kernels, a batch under 8 rows, or no rows saved.

    Measured on the portable kernels (the test suite checks it for the policy's layers): torch's matrix products
    and oneDNN's LSTM at AVX2 take a batch's rows in blocks of 4 and its last ``n % 4`` rows by another path, and in
    a batch of at least 8 rows a row of a full block gets the same bits wherever it sits. So the needed rows of the
    full blocks, repeated up to a multiple of 4 (at least 8), then the whole batch's tail when one of its rows is
    needed, reproduce the whole batch row for row."""
    if not kernels.portable() or n < 8:
        return None
    blocked = 4 * (n // 4)
    head = rows[rows < blocked]
    size = max(8, 4 * -(-len(head) // 4))
    padded = np.concatenate([head, np.full(size - len(head), head[0] if len(head) else 0, dtype=np.intp)])
    stack = np.concatenate([padded, np.arange(blocked, n)]) if (rows >= blocked).any() else padded
    return (stack.astype(np.intp), size) if len(stack) < n else None
