"""How many torch threads a training process uses when it shares the machine's cores with others."""

from __future__ import annotations

import os


def torch_threads(requested: int) -> int:
    """``requested`` (params.yaml), capped by ``PILOT_TORCH_THREADS`` when this process shares the cores with
    others (the flows' per-maneuver worker processes set it). The quick-profile policy trains to the same bits on
    one and two threads (measured), so the cap changes the speed, not the weights."""
    cap = os.environ.get("PILOT_TORCH_THREADS", "").strip()
    return max(1, min(requested, int(cap))) if cap.isdigit() else requested
