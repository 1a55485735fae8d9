"""``pilot bench bc``: behaviour-cloning training and inference rates."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from pilotcore import kernels
from pilotcore.learn.bc import BCConfig, Windows, _loss, fit
from pilotcore.learn.policy import N_FEATURES, CompositeLSTMPolicy, PolicyArchitecture, parameter_counts


def _formats(names: tuple[str, str]) -> tuple[tuple[str, bool], ...]:
    """(name, bfloat16?) of the float formats measured: bfloat16 autocast with the native kernels only."""
    float32, bfloat16 = (names[0], False), (names[1], True)
    return (float32, bfloat16) if kernels.bfloat16_allowed() else (float32,)


def fit_rates(architecture: PolicyArchitecture, windows: int, batch_sizes: tuple[int, ...],
              threads: int = 2) -> dict[str, Any]:
    """Windows/s of the pipeline's own training loop (:func:`pilotcore.learn.bc.fit`: batches drawn from the
    training tensor, Adam, the validation loss after the epoch) for one epoch of ``windows`` random windows, per
    batch size in float32 and bfloat16 autocast, each against batch 64 in float32 (the quick profile's setting)
    in the same run."""
    rng = np.random.default_rng(0)
    train = Windows(rng.random((windows, architecture.window, N_FEATURES)), rng.random((windows, 4)), [])
    validation = Windows(train.inputs[: windows // 4], train.targets[: windows // 4], [])
    rows: dict[str, Any] = {}
    for batch in batch_sizes:
        for name, use_bf16 in _formats(("float32", "bfloat16")):
            torch.manual_seed(0)
            model = CompositeLSTMPolicy(architecture, np.zeros(N_FEATURES), np.ones(N_FEATURES))
            config = BCConfig(architecture=architecture, epochs=1, batch_size=batch, bf16=use_bf16, threads=threads)
            result = fit(model, train, validation, config, label=f"bench {name} batch {batch}")
            rows[f"{name}_batch{batch}"] = {"windows_per_s": result["windows_per_s"], "batch_size": batch,
                                            "bf16": use_bf16}
    base = rows.get("float32_batch64", next(iter(rows.values())))["windows_per_s"]
    for row in rows.values():
        row["vs_float32_batch64"] = row["windows_per_s"] / base
    return rows


def bench(architecture: PolicyArchitecture, seconds: float, threads: int = 2,
          batch_sizes: tuple[int, ...] = (64, 256), fit_windows: int = 2048) -> dict[str, Any]:
    """Training windows/s in float32 and bfloat16 autocast (one optimiser step on a fixed batch of 64), epoch
    time for the paper's 39,480 windows, the training loop itself per batch size (:func:`fit_rates`), and policy
    inference for a batch of 56 aircraft; all in this process, on random windows of the right shape."""
    import resource

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = CompositeLSTMPolicy(architecture, np.zeros(N_FEATURES), np.ones(N_FEATURES))
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = torch.rand(64, architecture.window, N_FEATURES)
    y = torch.rand(64, 4)
    rows: dict[str, Any] = {"parameters": parameter_counts(model)}
    rows["bfloat16_autocast"] = None  # native kernels only (kernels.bfloat16_allowed)
    for name, use_bf16 in _formats(("float32", "bfloat16_autocast")):
        done, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds or done == 0:
            loss = _loss(model, x, y, 1.0, use_bf16)
            optimiser.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            done += len(x)
        rate = done / (time.perf_counter() - start)
        rows[name] = {"train_windows_per_s": rate, "paper_epoch_s": 39_480 / rate}
    model.eval()
    batch = torch.rand(56, architecture.window, N_FEATURES)
    calls, start = 0, time.perf_counter()
    with torch.no_grad():
        while time.perf_counter() - start < seconds or calls == 0:
            model(batch)
            calls += 1
    rows["inference_56_aircraft"] = {"policy_calls_per_s": calls / (time.perf_counter() - start),
                                     "aircraft_decisions_per_s": 56 * calls / (time.perf_counter() - start)}
    rows["fit"] = fit_rates(architecture, fit_windows, batch_sizes, threads)
    rows["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rows["kernels"] = kernels.describe(threads)
    rows["speedup_bf16_vs_float32"] = (rows["bfloat16_autocast"]["train_windows_per_s"]
                                       / rows["float32"]["train_windows_per_s"]) if rows["bfloat16_autocast"] else None
    return rows
