"""Transfer learning to the target from ONE demonstration (the paper's second step).

The source policy's LSTM layers (encoder and decoder: the learned aircraft dynamics) are frozen and the rest
(the prediction head and the reconstruction layer) fine-tuned on one target demonstration, with early stopping
on a held-out tail of that demonstration. With the LSTMs frozen, the latent code and the decoder's output of
every window never change: they are computed once, and each of the up to 2,000 epochs trains only the small
layers on those cached tensors (:func:`fine_tune`; ``cached=False`` runs the plain full forward pass, the
reference the cached path is tested against).

Beside the TL policy, the comparisons a user needs: the source policy flown zero-shot on the target, the same
architecture trained from scratch on the one demo, the TL policy at the dataset's other target trims, and on
heavier targets (a sweep of the weight increase; +20 % is the updated target of params.yaml, flown by
name in the adapt stage).
"""

from __future__ import annotations

import copy
import hashlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from pilotcore.data.schema import ObsIndex
from pilotcore.learn.bc import Windows, make_windows
from pilotcore.learn.cores import torch_threads
from pilotcore.learn.policy import CompositeLSTMPolicy

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TransferConfig:
    """``params.yaml: tl`` (defaults: the paper's table)."""

    source_stage: str = "cdagger"
    """Which source policy is transferred: ``models/<source_stage>/<maneuver>`` (cdagger or bc)."""
    learning_rate: float = 5e-5
    batch_size: int = 64
    epochs: int = 2000
    patience: int = 200
    """Early stopping: epochs without a better loss on the held-out tail."""
    validation_fraction: float = 0.15
    """The demo's last samples held out for early stopping (a window's length further is dropped as a gap)."""
    scratch_learning_rate: float = 2e-3
    scratch_epochs: int = 300
    scratch_patience: int = 30
    weight_sweep: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4)
    """Weight increases (fraction of the target's gross weight; inertias scaled alike) the TL policy is flown at."""
    seed: int = 0

    def validate(self, where: str) -> None:
        from pilotcore.errors import ConfigError

        if self.source_stage not in ("cdagger", "bc"):
            raise ConfigError(f"{where}.source_stage: expected cdagger or bc, got {self.source_stage!r}")
        if not 0.05 <= self.validation_fraction <= 0.5:
            raise ConfigError(f"{where}.validation_fraction: must be in [0.05, 0.5], got {self.validation_fraction!r}")
        for name in ("batch_size", "epochs", "patience", "scratch_epochs", "scratch_patience"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{where}.{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("learning_rate", "scratch_learning_rate"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ConfigError(f"{where}.{name}: must be in (0, 1), got {getattr(self, name)!r}")
        if any(not 0.0 <= w <= 1.0 for w in self.weight_sweep):
            raise ConfigError(f"{where}.weight_sweep: fractions must be in [0, 1], got {list(self.weight_sweep)}")


def demo_windows(observations: FloatArray, window: int, validation_fraction: float) -> tuple[Windows, Windows]:
    """Train windows from the head of one demo, validation windows from its tail (no shared samples)."""
    n = len(observations)
    split = round(n * (1.0 - validation_fraction))
    if split < window + 1 or n - split < window // 2:
        raise ValueError(f"demo of {n} samples is too short for windows of {window} and a held-out tail")
    train = make_windows({"demo": observations[:split]}, ["demo"], window)
    # The tail's windows reach back into the head by up to window - 1 samples: their targets are all unseen.
    validation = make_windows({"demo": observations[split - window + 1 :]}, ["demo"], window)
    return train, validation


def trainable_names(model: CompositeLSTMPolicy) -> list[str]:
    return [name for name, p in model.named_parameters() if p.requires_grad]


class _Cached:
    """The frozen part's outputs for a set of windows: latent code, decoder output, and the normalised input."""

    def __init__(self, model: CompositeLSTMPolicy, windows: Windows) -> None:
        with torch.no_grad():
            self.x = model.normalise(torch.as_tensor(windows.inputs, dtype=torch.float32))
            encoded, _ = model.encoder(self.x)
            self.latent = encoded[:, -1].contiguous()
            repeated = self.latent[:, None, :].expand(-1, self.x.shape[1], -1)
            self.decoded, _ = model.decoder(repeated)
        self.y = torch.as_tensor(windows.targets, dtype=torch.float32)

    def loss(self, model: CompositeLSTMPolicy, idx: torch.Tensor | slice, weight: float) -> torch.Tensor:
        x = self.x[idx]
        commands = model.head(torch.cat([self.latent[idx], x[:, -1]], dim=1))
        reconstruction = model.reconstruct(self.decoded[idx])
        return torch.mean((commands - self.y[idx]) ** 2) + weight * torch.mean((reconstruction - x) ** 2)


def _full_loss(model: CompositeLSTMPolicy, windows: Windows, idx: Any, weight: float) -> torch.Tensor:
    x = model.normalise(torch.as_tensor(windows.inputs[idx], dtype=torch.float32))
    y = torch.as_tensor(windows.targets[idx], dtype=torch.float32)
    commands, reconstruction = model(x)
    return torch.mean((commands - y) ** 2) + weight * torch.mean((reconstruction - x) ** 2)


def fine_tune(model: CompositeLSTMPolicy, train: Windows, validation: Windows, config: TransferConfig,
              reconstruction_weight: float = 1.0, cached: bool = True, label: str = "tl",
              threads: int = 2) -> dict[str, Any]:
    """Freeze the LSTMs and fit the rest with Adam on ``train``, early-stopped on ``validation``; the model ends
    with its best weights. ``cached`` runs the frozen layers once (the fast path); False is the plain path."""
    torch.manual_seed(config.seed)
    torch.set_num_threads(torch_threads(threads))
    model.freeze_lstms()
    model.train()
    rng = np.random.default_rng(config.seed)
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.learning_rate)
    train_cache = _Cached(model, train) if cached else None
    val_cache = _Cached(model, validation) if cached else None
    best, best_state, stale, history = float("inf"), copy.deepcopy(model.state_dict()), 0, []
    start = time.perf_counter()
    n = len(train.inputs)
    for epoch in range(config.epochs):
        order = torch.as_tensor(rng.permutation(n))
        running = 0.0
        for b in range(0, n, config.batch_size):
            idx = order[b : b + config.batch_size]
            if train_cache is not None:
                loss = train_cache.loss(model, idx, reconstruction_weight)
            else:
                loss = _full_loss(model, train, idx.numpy(), reconstruction_weight)
            optimiser.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            running += float(loss.detach()) * len(idx)
        with torch.no_grad():
            val = float(val_cache.loss(model, slice(None), reconstruction_weight) if val_cache is not None
                        else _full_loss(model, validation, slice(None), reconstruction_weight))
        history.append({"epoch": epoch + 1, "train_loss": running / n, "validation_loss": val})
        if (epoch + 1) % 100 == 0 or epoch == 0:
            print(f"[{label}] epoch {epoch + 1}/{config.epochs} train {running / n:.5f} val {val:.5f}",
                  file=sys.stderr, flush=True)
        if val < best - 1e-9:
            best, stale = val, 0
            best_state = copy.deepcopy(model.state_dict())
        else:
            stale += 1
            if stale >= config.patience:
                break
    model.load_state_dict(best_state)
    model.eval()
    seconds = time.perf_counter() - start
    return {"history": history, "best_validation_loss": best, "epochs_run": len(history), "train_seconds": seconds,
            "windows": {"train": n, "validation": len(validation.inputs)}}


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def heavier(params: Any, fraction: float, gross_weight_lbf: float, base: dict[str, float]) -> Any:
    """``params`` (a TargetParams) made heavier by ``fraction`` of ``gross_weight_lbf``, on the empty weight,
    with the empty-aircraft inertias (``base``: the model's own) scaled by ``1 + fraction``."""
    import dataclasses

    if fraction == 0.0:
        return params
    scale = 1.0 + fraction
    return dataclasses.replace(params, empty_weight_lbf=base["emptywt"] + fraction * gross_weight_lbf,
                               ixx_slugft2=base["ixx"] * scale, iyy_slugft2=base["iyy"] * scale,
                               izz_slugft2=base["izz"] * scale, ixz_slugft2=base["ixz"] * scale)


def _evaluate(aircraft: Any, model: CompositeLSTMPolicy, reference: FloatArray, maneuver: Any, project: Any,
              point: tuple[float, float]) -> Any:
    from pilotcore.evaluate.rollout import WindowPolicyController, fly_point
    from pilotcore.learn.bc import TorchPolicy

    controller = WindowPolicyController(TorchPolicy(model), project.evaluate.sample_dt_s)
    return fly_point(aircraft, controller, reference, maneuver, project.evaluate, point)


def transfer_maneuver(project: Any, maneuver_id: str, source_model: Path, demos: Path, references: Path,
                      models: Path) -> dict[str, Any]:
    """TL, zero-shot and from-scratch for one maneuver; flown on the target, the updated target and the weight
    sweep. Returns metrics (``rows``) and the rollouts to record and plot."""
    import dataclasses

    from pilotcore import maneuvers
    from pilotcore.aircraft.factory import make_aircraft
    from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, gross_weight_lbf, model_mass_balance
    from pilotcore.config import target_params
    from pilotcore.control.recording import demo_name
    from pilotcore.data.demos import Limits, read_demo
    from pilotcore.evaluate.rollout import eval_record
    from pilotcore.learn.bc import fit, normaliser
    from pilotcore.learn.policy import load_model, parameter_counts, save_model
    from pilotcore.learn.sweep import load_reference

    config: TransferConfig = project.tl
    maneuver = maneuvers.get(maneuver_id)
    limits = Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples)
    point = (project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
    demo_path = demos / f"{demo_name(maneuver_id, *point)}.parquet"
    observations, _ = read_demo(demo_path, limits)
    reference = load_reference(references / demo_path.name)
    source, source_card = load_model(source_model)
    train, validation = demo_windows(observations, source.arch.window, config.validation_fraction)

    tl, _ = load_model(source_model)
    training = fine_tune(tl, train, validation, config, project.bc.reconstruction_weight,
                         label=f"tl {maneuver_id}", threads=project.bc.threads)
    counts = parameter_counts(tl)
    demo = {"path": str(demo_path), "sha256": file_sha256(demo_path), "samples": len(observations),
            "vt_fps": point[0], "h_ft": point[1]}
    card = {"stage": "tl", "maneuver": maneuver_id, "demo": demo, "counts": counts,
            "trainable_layers": sorted({n.rsplit(".", 1)[0] for n in trainable_names(tl)}),
            "source_model": {"path": str(source_model), "weights_sha256": source_card["weights_sha256"],
                             "stage": source_card.get("stage")},
            "normalisation": source_card.get("normalisation"), "params": dataclasses.asdict(config),
            "training": training}

    torch.manual_seed(config.seed)
    lo, span = normaliser(train)
    scratch = CompositeLSTMPolicy(source.arch, lo, span)
    scratch_config = dataclasses.replace(project.bc, epochs=config.scratch_epochs, patience=config.scratch_patience,
                                         learning_rate=config.scratch_learning_rate, seed=config.seed,
                                         threads=torch_threads(project.bc.threads))
    scratch_training = fit(scratch, train, validation, scratch_config, label=f"tl-scratch {maneuver_id}")
    scratch.eval()

    target = make_aircraft("target", project)
    runs = {name: _evaluate(target, m, reference, maneuver, project, point)
            for name, m in (("zero_shot", source), ("scratch", scratch), ("tl", tl))}
    rows = {name: eval_record(r, maneuver_id, "target", name, "") for name, r in runs.items()}

    generalisation = []
    for other in sorted(demos.glob(f"{maneuver_id}_vt*.parquet")):
        if other.name == demo_path.name:
            continue
        obs, _ = read_demo(other, limits)
        at = (float(round(obs[0, ObsIndex.VT_FPS])), float(round(obs[0, ObsIndex.H_FT] / 100.0) * 100.0))
        ref = load_reference(references / other.name)
        for name, m in (("zero_shot", source), ("tl", tl)):
            run = _evaluate(target, m, ref, maneuver, project, at)
            runs[f"{name}@{at[0]:g}/{at[1]:g}"] = run
            generalisation.append(eval_record(run, maneuver_id, "target", name, ""))

    base_params = target_params(project.aircraft, "target")
    base_mass, gross = model_mass_balance(base_params.model), gross_weight_lbf(base_params, *point)
    sweep = []  # the updated target of params.yaml is +20 % here; the adapt stage flies it by name
    for fraction in config.weight_sweep:
        heavy = JSBSimAircraft(heavier(base_params, fraction, gross, base_mass))
        run = _evaluate(heavy, tl, reference, maneuver, project, point)
        runs[f"tl_weight+{100 * fraction:g}%"] = run
        sweep.append({"weight_increase": fraction, "weight_lbf": gross * (1.0 + fraction),
                      **eval_record(run, maneuver_id, f"target+{100 * fraction:g}% weight", "tl", "")})

    save_model(tl, models / "tl" / maneuver_id, {**card, "metrics": rows["tl"]})
    save_model(scratch, models / "tl_scratch" / maneuver_id,
               {"stage": "tl_scratch", "maneuver": maneuver_id, "demo": demo, "counts": parameter_counts(scratch),
                "normalisation": {"feature_min": lo.tolist(), "feature_span": span.tolist()},
                "params": dataclasses.asdict(scratch_config), "training": scratch_training,
                "metrics": rows["scratch"]})
    summary = {"counts": counts, "demo": demo, "fine_tune_seconds": training["train_seconds"],
               "fine_tune_epochs": training["epochs_run"], "scratch_seconds": scratch_training["train_seconds"],
               "scratch_epochs": scratch_training["epochs_run"]}
    return {"rows": rows, "generalisation": generalisation, "weight_sweep": sweep, "summary": summary,
            "runs": runs, "demo_observations": observations}


def write_reports(results: dict[str, dict[str, Any]], reports: Path) -> None:
    """``tl.md`` (the paper's TL table beside ours, the comparisons, the weight sweep) and per maneuver the
    3D trajectories on the target and on the updated target."""
    from pilotcore.data.io import atomic_path
    from pilotcore.evaluate import paper
    from pilotcore.evaluate.figures import plot_trajectories

    lines = ["# Transfer learning to the target (JSBSim F-16) from one demonstration", "",
             "PQR-MSE in rad²/s² at the demo's trim (750 ft/s, 15,000 ft) unless stated.", ""]
    for maneuver, result in results.items():
        rows, s = result["rows"], result["summary"]
        published = paper.TRANSFER[maneuver]
        lines += [f"## {maneuver}", "",
                  f"Fine-tuned {s['counts']['trainable']:,} of {s['counts']['total']:,} parameters "
                  f"({s['counts']['frozen']:,} frozen; paper {paper.TRANSFER_PARAMETERS['trainable']:,} of "
                  f"{paper.TRANSFER_PARAMETERS['total']:,}) on {s['demo']['samples']} samples in "
                  f"{s['fine_tune_seconds']:.1f} s ({s['fine_tune_epochs']} epochs); from scratch "
                  f"{s['scratch_seconds']:.1f} s ({s['scratch_epochs']} epochs).", "",
                  "| policy | aircraft | P | Q | R | PQR | completed | outcome |", "|---|---|---|---|---|---|---|---|",
                  f"| paper TL | target | {published['p_mse']:.4g} | {published['q_mse']:.4g} | "
                  f"{published['r_mse']:.4g} | {published['pqr_mse']:.4g} | yes | |"]
        for row in rows.values():
            lines.append(f"| {row['policy']} | {row['aircraft']} | {row['p_mse']:.4g} | {row['q_mse']:.4g} | "
                         f"{row['r_mse']:.4g} | {row['pqr_mse']:.4g} | {'yes' if row['completed'] else 'no'} | "
                         f"{row['terminated_reason'] or '; '.join(row['completion_reasons']) or ''} |")
        lines += ["", "Other target trims of the dataset (each with its own demo's reference):", "",
                  "| policy | trim | PQR | completed |", "|---|---|---|---|"]
        lines += [f"| {g['policy']} | {g['vt_fps']:g}/{g['h_ft']:g} | {g['pqr_mse']:.4g} | "
                  f"{'yes' if g['completed'] else 'no'} |" for g in result["generalisation"]]
        lines += ["", "TL policy vs weight increase (inertias scaled alike):", "",
                  "| weight increase | weight lbf | PQR | completed | outcome |", "|---|---|---|---|---|"]
        lines += [f"| {100 * w['weight_increase']:g} % | {w['weight_lbf']:.0f} | {w['pqr_mse']:.4g} | "
                  f"{'yes' if w['completed'] else 'no'} | {w['terminated_reason'] or ''} |"
                  for w in result["weight_sweep"]]
        lines.append("")
        runs = result["runs"]
        plot_trajectories({"pilot demo (target)": result["demo_observations"], "TL": runs["tl"].table,
                           "zero-shot": runs["zero_shot"].table, "from scratch": runs["scratch"].table},
                          f"{maneuver} on the target, 750 ft/s 15,000 ft", reports / f"{maneuver}_target.png")
        plot_trajectories({"pilot demo (nominal target)": result["demo_observations"],
                           **{f"TL, weight +{name.split('+')[1]}": run.table for name, run in runs.items()
                              if name.startswith("tl_weight+")}},
                          f"{maneuver}: TL on heavier targets", reports / f"{maneuver}_heavier.png")
    with atomic_path(reports / "tl.md") as tmp:
        tmp.write_text("\n".join(lines))


def run_stage(project: Any, source_models: Path, demos: Path, references: Path, models: Path, metrics_path: Path,
              recording: Path, reports: Path) -> dict[str, Any]:
    """Stage ``tl``: per maneuver in turn, TL from ``source_models/<maneuver>`` and its comparisons; then metrics,
    one Rerun recording of every flight, the report (the ``tl`` flow runs the maneuvers side by side)."""
    results = {m: transfer_maneuver(project, m, source_models / m, demos, references, models)
               for m in project.sweep.maneuvers}
    return write_stage(results, metrics_path, recording, reports)


def write_stage(results: dict[str, dict[str, Any]], metrics_path: Path, recording: Path,
                reports: Path) -> dict[str, Any]:
    """The stage's outputs from every maneuver's :func:`transfer_maneuver` result: the Rerun recording of all
    rollouts, ``metrics/tl.json`` and the report."""
    from pilotcore.data.io import write_json
    from pilotcore.record import write_recording

    write_recording(recording, "tl", [(f"{m}/{name}", run.table, f"{name}: {run.terminated_reason or 'flown'}")
                                      for m, r in results.items() for name, run in r["runs"].items()])
    metrics = {m: {**{name: {k: v for k, v in row.items() if k != "completion_reasons"} | {"recording": str(recording)}
                      for name, row in r["rows"].items()},
                   "summary": {k: v for k, v in r["summary"].items() if k != "demo"} | {"demo_sha256":
                                                                                      r["summary"]["demo"]["sha256"]},
                   "weight_sweep": {f"{100 * w['weight_increase']:g}pct": {
                       "completed": w["completed"], "pqr_mse": w["pqr_mse"], "weight_lbf": w["weight_lbf"]}
                       for w in r["weight_sweep"]},
                   "other_trims": {f"{g['policy']}_{g['vt_fps']:g}_{g['h_ft']:g}": {
                       "completed": g["completed"], "pqr_mse": g["pqr_mse"]} for g in r["generalisation"]}}
               for m, r in results.items()}
    write_json(metrics, metrics_path)
    write_reports(results, reports)
    return metrics


def bench(source_model: Path, demo: Path, epochs: int, threads: int = 2) -> dict[str, Any]:
    """Fine-tuning epochs/s with the cached frozen layers against the plain full forward pass, same process,
    same model and demo; and the projected time of the paper's 2,000 epochs."""
    import resource

    from pilotcore.data.demos import Limits, read_demo
    from pilotcore.learn.policy import load_model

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
