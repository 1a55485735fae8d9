"""One stage run twice in one command: its maneuvers in turn in one process (``PILOT_WORKERS=1``), then side by
side in worker processes (the default): wall time of each, the ratio, and whether the two wrote the same weights
and the same metrics (wall times and file paths aside).

    infra/with-prefect-server python benchmarks/stage_workers.py tl      # or: adapt

Reads the pipeline's inputs (``dvc repro`` first); writes only under a temporary folder."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SKIPPED_KEYS = ("seconds", "steps_per_s", "recording")
"""Metric names that differ by construction: a wall time or a rate from one (``train_seconds``, ...), and the
recording's path (each run writes under its own folder)."""


def command(stage: str, out: Path) -> list[str]:
    if stage == "tl":
        return ["pilot", "tl", "--models", str(out / "models"), "--metrics", str(out / "tl.json"),
                "--recording", str(out / "tl.rrd"), "--reports", str(out / "reports")]
    if stage == "adapt":
        return ["pilot", "adapt", "--models", str(out / "models"), "--metrics", str(out / "adapt.json"),
                "--recording", str(out / "adapt.rrd"), "--reports", str(out / "reports"), "--plots", str(out / "plots")]
    raise SystemExit(f"stage: expected tl or adapt, got '{stage}'")


def weights(out: Path) -> dict[str, str]:
    """SHA-256 of every weights file the stage wrote (``weights.pt``, ``actor.pt``; cards and SB3 zips hold wall
    times)."""
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((out / "models").rglob("*.pt"))}


def differences(a: Any, b: Any, where: str = "") -> list[str]:
    """Dotted names of the metrics that differ, :data:`SKIPPED_KEYS` aside."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) if not k.endswith(SKIPPED_KEYS)
                for d in differences(a.get(k), b.get(k), f"{where}.{k}")]
    return [] if a == b else [where]


def run(stage: str, workers: str, out: Path) -> float:
    start = time.perf_counter()
    subprocess.run(command(stage, out), check=True, env={**os.environ, "PILOT_WORKERS": workers},
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main(stage: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        one, two = Path(tmp) / "one", Path(tmp) / "two"
        in_turn = run(stage, "1", one)
        side_by_side = run(stage, str(min(2, os.cpu_count() or 1)), two)
        metrics = [json.loads((d / f"{stage}.json").read_text()) for d in (one, two)]
        print(json.dumps({
            "stage": stage, "cpus": os.cpu_count(), "in_turn_s": round(in_turn, 1),
            "side_by_side_s": round(side_by_side, 1), "speedup": round(in_turn / side_by_side, 2),
            "weights_files": len(weights(one)), "same_weights": weights(one) == weights(two),
            "metrics_that_differ": differences(*metrics),
        }, indent=1))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tl")
