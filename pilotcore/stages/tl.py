"""Stage ``tl``: transfer learning to the target from one demonstration, with the comparisons a user needs."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, gross_weight_lbf, heavier, model_mass_balance
from pilotcore.data.demos import Limits, read_demo
from pilotcore.data.io import atomic_path, without_wall_clock, write_json
from pilotcore.data.schema import ObsIndex
from pilotcore.evaluate import paper
from pilotcore.evaluate.coverage import coverage_record, fly_sets
from pilotcore.evaluate.figures import plot_trajectories
from pilotcore.evaluate.rollout import WindowPolicyController, eval_record, fly_point
from pilotcore.learn.bc import TorchPolicy, fit, normaliser
from pilotcore.learn.cores import torch_threads
from pilotcore.learn.policy import CompositeLSTMPolicy, load_model, parameter_counts, save_model
from pilotcore.learn.transfer import TransferConfig, demo_windows, file_sha256, fine_tune, trainable_names
from pilotcore.maneuvers.reference import demo_name, load_reference
from pilotcore.record import entity_name, write_recording

FloatArray = npt.NDArray[np.float64]


def _evaluate(aircraft: Any, model: CompositeLSTMPolicy, reference: FloatArray, maneuver: Any, project: Any,
              point: tuple[float, float]) -> Any:

    controller = WindowPolicyController(TorchPolicy(model), project.evaluate.sample_dt_s)
    return fly_point(aircraft, controller, reference, maneuver, project.evaluate, point)


def transfer_maneuver(project: Any, maneuver_id: str, source_model: Path, demos: Path, references: Path,
                      models: Path) -> dict[str, Any]:
    """TL, zero-shot and from-scratch for one maneuver; flown on the target, the updated target and the weight
    sweep. Returns metrics (``rows``) and the rollouts to record and plot."""
    import dataclasses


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

    target = make_aircraft("target", project.fleet)
    runs = {name: _evaluate(target, m, reference, maneuver, project, point)
            for name, m in (("zero_shot", source), ("scratch", scratch), ("tl", tl))}
    rows = {name: eval_record(r, maneuver_id, "target", name, "") for name, r in runs.items()}
    grid = list(project.sweep.grid.points())
    for name, m in (("zero_shot", source), ("tl", tl)):  # over the envelope: the grid and the off-grid trims
        controller = WindowPolicyController(TorchPolicy(m), project.evaluate.sample_dt_s)
        rows[name] |= coverage_record(fly_sets(target, controller, reference, maneuver, project.evaluate, grid,
                                               point, perturbed=False))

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

    base_params = project.fleet.targets["target"]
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
    print(f"[tl {maneuver_id}] fine-tuned in {training['train_seconds']:.1f} s, from scratch in "
          f"{scratch_training['train_seconds']:.1f} s", file=sys.stderr, flush=True)
    summary = {"counts": counts, "demo": demo, "fine_tune_seconds": training["train_seconds"],
               "fine_tune_epochs": training["epochs_run"], "scratch_seconds": scratch_training["train_seconds"],
               "scratch_epochs": scratch_training["epochs_run"]}
    return {"rows": rows, "generalisation": generalisation, "weight_sweep": sweep, "summary": summary,
            "runs": runs, "demo_observations": observations}


def write_reports(results: dict[str, dict[str, Any]], reports: Path) -> None:
    """``tl.md`` (the paper's TL table beside ours, the comparisons, the weight sweep) and per maneuver the
    3D trajectories on the target and on the updated target."""

    lines = ["# Transfer learning to the target (JSBSim F-16) from one demonstration", "",
             "PQR-MSE in rad²/s² at the demo's trim (750 ft/s, 15,000 ft) unless stated.", ""]
    for maneuver, result in results.items():
        rows, s = result["rows"], result["summary"]
        published = paper.TRANSFER[maneuver]
        lines += [f"## {maneuver}", "",
                  f"Fine-tuned {s['counts']['trainable']:,} of {s['counts']['total']:,} parameters "
                  f"({s['counts']['frozen']:,} frozen; paper {paper.TRANSFER_PARAMETERS['trainable']:,} of "
                  f"{paper.TRANSFER_PARAMETERS['total']:,}) on {s['demo']['samples']} samples, "
                  f"{s['fine_tune_epochs']} epochs; from scratch {s['scratch_epochs']} epochs.", "",
                  "| policy | aircraft | P | Q | R | PQR | completed | grid | off-grid | outcome |",
                  "|---|---|---|---|---|---|---|---|---|---|",
                  f"| paper TL | target | {published['p_mse']:.4g} | {published['q_mse']:.4g} | "
                  f"{published['r_mse']:.4g} | {published['pqr_mse']:.4g} | yes | | | |"]
        for row in rows.values():
            grid, off = row.get("completion_rate"), row.get("off_grid_completion_rate")
            lines.append(f"| {row['policy']} | {row['aircraft']} | {row['p_mse']:.4g} | {row['q_mse']:.4g} | "
                         f"{row['r_mse']:.4g} | {row['pqr_mse']:.4g} | {'yes' if row['completed'] else 'no'} | "
                         f"{'—' if grid is None else f'{100 * grid:.0f} %'} | "
                         f"{'—' if off is None else f'{100 * off:.0f} %'} | "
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

    write_recording(recording, "tl", [(f"{m}/{entity_name(name)}", run.table,
                                       run.describe(f"{m} {name}"))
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
    metrics = dict(without_wall_clock(metrics))
    write_json(metrics, metrics_path)
    write_reports(results, reports)
    return metrics
