"""``pilot bench tl``: fine-tuning with cached frozen layers against the plain forward pass."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pilotcore.data.demos import Limits, read_demo
from pilotcore.learn.policy import load_model
from pilotcore.learn.transfer import TransferConfig, demo_windows, fine_tune


def bench(source_model: Path, demo: Path, epochs: int, threads: int = 2) -> dict[str, Any]:
    """Fine-tuning epochs/s with the cached frozen layers against the plain full forward pass, same process,
    same model and demo; and the projected time of the paper's 2,000 epochs."""
    import resource


    observations, _ = read_demo(demo, Limits(sample_dt_s=0.05, min_samples=100))
    rows: dict[str, Any] = {"demo": str(demo), "epochs": epochs}
    for name, cached in (("plain", False), ("cached", True)):
        model, _ = load_model(source_model)
        train, validation = demo_windows(observations, model.arch.window, 0.15)
        config = TransferConfig(epochs=epochs, patience=epochs + 1)
        result = fine_tune(model, train, validation, config, cached=cached, threads=threads, label=f"bench {name}")
        rows[name] = {"seconds": result["train_seconds"], "epochs_per_s": epochs / result["train_seconds"],
                      "paper_2000_epochs_s": 2000 * result["train_seconds"] / epochs}
    rows["speedup_cached_vs_plain"] = rows["cached"]["epochs_per_s"] / rows["plain"]["epochs_per_s"]
    rows["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return rows
