"""Stage ``tl``: transfer learning to the target from one demonstration, with the comparisons a user needs.

:func:`run_maneuver` fine-tunes and flies one maneuver (TL, zero-shot and from scratch; on the target, its other
demo trims and the weight sweep), :func:`run` every maneuver in turn; neither writes. :func:`write` writes the
two models per maneuver, ``metrics/tl.json``, the report and figures, and one Rerun recording of every flight.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.fmu_backend import FmuAircraft, FmuParams
from pilotcore.aircraft.fmu_backend import heavier as fmu_heavier
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, gross_weight_lbf, heavier, model_mass_balance
from pilotcore.data.demos import read_demo
from pilotcore.data.io import atomic_path, without_wall_clock, write_json
from pilotcore.data.schema import ObsIndex
from pilotcore.errors import PilotcoreError, TrimError
from pilotcore.evaluate import paper
from pilotcore.evaluate.coverage import coverage_record, fly_sets, off_grid_points
from pilotcore.evaluate.figures import plot_trajectories
from pilotcore.evaluate.rollout import (
    Rollout,
    WindowPolicyController,
    envelope_summary,
    eval_record,
    evaluate_points,
    fly_point,
)
from pilotcore.learn.bc import TorchPolicy, fit, normaliser
from pilotcore.learn.cores import torch_threads
from pilotcore.learn.policy import CompositeLSTMPolicy, load_model, parameter_counts, save_model
from pilotcore.learn.transfer import (
    demo_windows,
    file_sha256,
    fine_tune,
    fit_windows,
    trainable_names,
    transfer_model,
    validation_trims,
)
from pilotcore.maneuvers import Maneuver
from pilotcore.maneuvers.reference import demo_name, load_reference
from pilotcore.record import entity_name, write_recording
from pilotcore.stages.project import ProjectParams

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TLInputs:
    """What the stage reads."""

    source_models: Path
    """The source policies, one directory per maneuver (``models/<tl.source_stage>``)."""
    demos: Path
    """The target's demonstrations (``datasets/demos``); the one at the demo trim is fitted."""
    references: Path
    """The folder of references (``data/references``)."""


@dataclass(frozen=True)
class TLOutputs:
    """What the stage writes."""

    models: Path
    """``<models>/tl/<maneuver>`` and ``<models>/tl_scratch/<maneuver>`` go here."""
    metrics: Path
    """The metrics JSON (``metrics/tl.json``)."""
    recording: Path
    """The Rerun recording of every flight (``recordings/tl.rrd``)."""
    reports: Path
    """The folder of ``tl.md`` and the trajectory figures (``reports/tl``)."""


@dataclass(frozen=True)
class TLManeuver:
    """One maneuver's transfer: the two policies trained on the demo and every flight of the comparisons."""

    tl: CompositeLSTMPolicy
    """The source policy fine-tuned on the demo (LSTMs frozen)."""
    tl_card: dict[str, Any]
    """Its model card (the metrics are added on writing)."""
    scratch: CompositeLSTMPolicy
    """The same architecture trained from scratch on the demo."""
    scratch_card: dict[str, Any]
    """Its model card."""
    rows: dict[str, dict[str, Any]]
    """``pilot eval`` fields on the target at the demo trim per policy (``zero_shot``, ``scratch``, ``tl``),
    zero-shot's and TL's with their envelope coverage."""
    generalisation: list[dict[str, Any]]
    """Zero-shot and TL at the other trims of the demonstrations, each with its own demo's reference."""
    weight_sweep: list[dict[str, Any]]
    """TL on heavier targets: ``weight_increase`` (fraction), ``weight_lbf`` and the ``pilot eval`` fields."""
    summary: dict[str, Any]
    """Parameter counts, the demo (path, SHA-256, samples, trim) and the epochs (and seconds) of both fits."""
    runs: dict[str, Rollout]
    """Every flight by name, for the recording and the figures."""
    demo_observations: FloatArray
    """The fitted demonstration's 18 observation columns."""

    def metrics(self, recording: Path) -> dict[str, Any]:
        """This maneuver's part of ``metrics/tl.json``."""
        return {**{name: {k: v for k, v in row.items() if k != "completion_reasons"} | {"recording": str(recording)}
                   for name, row in self.rows.items()},
                "summary": {k: v for k, v in self.summary.items() if k != "demo"}
                | {"demo_sha256": self.summary["demo"]["sha256"]},
                "weight_sweep": {f"{100 * w['weight_increase']:g}pct": {
                    "completed": w["completed"], "pqr_mse": w["pqr_mse"], "weight_lbf": w["weight_lbf"]}
                    for w in self.weight_sweep},
                "other_trims": {f"{g['policy']}_{g['vt_fps']:g}_{g['h_ft']:g}": {
                    "completed": g["completed"], "pqr_mse": g["pqr_mse"]} for g in self.generalisation}}


@dataclass(frozen=True)
class TLResult:
    """The stage's result: every maneuver's :class:`TLManeuver`."""

    maneuvers: dict[str, TLManeuver]
    """By maneuver id, in the order of ``sweep.maneuvers``."""

    def metrics(self, recording: Path) -> dict[str, Any]:
        """``metrics/tl.json`` (no wall-clock figure: those go to the stage's log)."""
        return dict(without_wall_clock({m: r.metrics(recording) for m, r in self.maneuvers.items()}))


def _evaluate(aircraft: Any, model: CompositeLSTMPolicy, reference: FloatArray, maneuver: Maneuver,
              project: ProjectParams, point: tuple[float, float]) -> Rollout:
    controller = WindowPolicyController(TorchPolicy(model), project.evaluate.sample_dt_s)
    return fly_point(aircraft, controller, reference, maneuver, project.evaluate, point)


def run_maneuver(project: ProjectParams, maneuver_id: str, inputs: TLInputs) -> TLManeuver:
    """TL, zero-shot and from scratch for one maneuver, flown on the target at the demo trim, over its envelope,
    at the other demo trims and on heavier targets."""
    config, point = project.tl, project.sweep.demo_trim
    source_model = inputs.source_models / maneuver_id
    demo_path = inputs.demos / f"{demo_name(maneuver_id, *point)}.parquet"
    observations, _ = read_demo(demo_path, project.demos.limits())
    reference = load_reference(inputs.references / demo_path.name)
    source, source_card = load_model(source_model)
    train, validation = demo_windows(observations, source.arch.window, config.validation_fraction)

    loaded, _ = load_model(source_model)
    tl = transfer_model(loaded, config)
    score = flight_score(project, maneuver_id, reference) if config.stop_on == "flight" else None
    training = fine_tune(tl, *fit_windows(observations, source.arch.window, config), config,
                         project.bc.reconstruction_weight, label=f"tl {maneuver_id}", threads=project.bc.threads,
                         score=score)
    counts = parameter_counts(tl)
    demo = {"path": str(demo_path), "sha256": file_sha256(demo_path), "samples": len(observations),
            "vt_fps": point[0], "h_ft": point[1]}
    card = {"stage": "tl", "maneuver": maneuver_id, "demo": demo, "counts": counts,
            "trainable_layers": sorted({n.rsplit(".", 1)[0] for n in trainable_names(tl)}),
            "source_model": {"path": str(source_model), "weights_sha256": source_card["weights_sha256"],
                             "stage": source_card.get("stage")},
            "normalisation": source_card.get("normalisation"), "params": dataclasses.asdict(config),
            "training": training}
    if config.adapter != "none":
        card["command_adapter"] = config.adapter

    torch.manual_seed(config.seed)
    lo, span = normaliser(train)
    scratch = CompositeLSTMPolicy(source.arch, lo, span)
    scratch_config = dataclasses.replace(project.bc, epochs=config.scratch_epochs, patience=config.scratch_patience,
                                         learning_rate=config.scratch_learning_rate, seed=config.seed,
                                         threads=torch_threads(project.bc.threads))
    scratch_training = fit(scratch, train, validation, scratch_config, label=f"tl-scratch {maneuver_id}")
    scratch.eval()

    runs: dict[str, Rollout] = {}
    rows, generalisation = _comparisons(project, maneuver_id, {"zero_shot": source, "scratch": scratch, "tl": tl},
                                        reference, inputs, demo_path, runs)
    sweep = _weight_sweep(project, maneuver_id, tl, reference, runs)

    scratch_card = {"stage": "tl_scratch", "maneuver": maneuver_id, "demo": demo,
                    "counts": parameter_counts(scratch),
                    "normalisation": {"feature_min": lo.tolist(), "feature_span": span.tolist()},
                    "params": dataclasses.asdict(scratch_config), "training": scratch_training}
    print(f"[tl {maneuver_id}] fine-tuned in {training['train_seconds']:.1f} s, from scratch in "
          f"{scratch_training['train_seconds']:.1f} s", file=sys.stderr, flush=True)
    summary = {"counts": counts, "demo": demo, "fine_tune_seconds": training["train_seconds"],
               "fine_tune_epochs": training["epochs_run"], "scratch_seconds": scratch_training["train_seconds"],
               "scratch_epochs": scratch_training["epochs_run"]}
    return TLManeuver(tl, card, scratch, scratch_card, rows, generalisation, sweep, summary, runs, observations)


def flight_score(project: ProjectParams, maneuver_id: str, reference: FloatArray
                 ) -> Callable[[CompositeLSTMPolicy], dict[str, Any]]:
    """``tl.stop_on: flight``'s score: the policy flown on the target from the validation trims (none of them the
    demo trim or the evaluation's off-grid trims), their completion rate and median PQR-MSE."""
    maneuver, config = maneuvers.get(maneuver_id), project.evaluate
    target = make_aircraft("target", project.fleet)
    tested = {project.sweep.demo_trim, *off_grid_points(config)}  # the test starts: never chosen on
    drawn = [trim for trim in validation_trims(project.tl, config.envelope_vt_fps, config.envelope_h_ft)
             if trim not in tested]
    trims = [trim for trim in drawn if trims_at(target, trim)]
    if not trims:
        raise PilotcoreError(f"tl.stop_on: flight: the target trims at none of the validation trims {drawn}")
    if len(trims) < len(drawn):
        print(f"[tl {maneuver_id}] flights from {len(trims)} of {len(drawn)} validation trims (the target cannot "
              f"trim at {sorted(set(drawn) - set(trims))})", file=sys.stderr, flush=True)

    def score(model: CompositeLSTMPolicy) -> dict[str, Any]:
        runs = evaluate_points(target, WindowPolicyController(TorchPolicy(model), config.sample_dt_s), reference,
                               maneuver, config, trims)
        found = envelope_summary(runs)
        return {"completed": found["completion_rate"], "pqr_mse": found["pqr_mse_median"]}

    return score


def trims_at(aircraft: Any, trim: tuple[float, float]) -> bool:
    """Whether ``aircraft`` trims at ``trim``."""
    try:
        aircraft.reset_to([trim[0]], [trim[1]])
    except TrimError:
        return False
    return True


def _comparisons(project: ProjectParams, maneuver_id: str, policies: dict[str, CompositeLSTMPolicy],
                 reference: FloatArray, inputs: TLInputs, demo_path: Path, runs: dict[str, Rollout]
                 ) -> tuple[dict[str, dict[str, Any]], list[dict[str, Any]]]:
    """Every policy on the target at the demo trim, zero-shot and TL also over the envelope and at the other demo
    trims (each with its own demo's reference): the rows and the generalisation records; the flights go into
    ``runs``."""
    maneuver = maneuvers.get(maneuver_id)
    point = project.sweep.demo_trim
    target = make_aircraft("target", project.fleet)
    runs |= {name: _evaluate(target, m, reference, maneuver, project, point) for name, m in policies.items()}
    rows = {name: eval_record(r, maneuver_id, "target", name, "") for name, r in runs.items()}
    grid = list(project.sweep.grid.points())
    compared = (("zero_shot", policies["zero_shot"]), ("tl", policies["tl"]))
    for name, m in compared:  # over the envelope: the grid and the off-grid trims
        controller = WindowPolicyController(TorchPolicy(m), project.evaluate.sample_dt_s)
        rows[name] |= coverage_record(fly_sets(target, controller, reference, maneuver, project.evaluate, grid,
                                               point, perturbed=False))
    limits = project.demos.limits()
    generalisation = []
    for other in sorted(inputs.demos.glob(f"{maneuver_id}_vt*.parquet")):
        if other.name == demo_path.name:
            continue
        obs, _ = read_demo(other, limits)
        at = (float(round(obs[0, ObsIndex.VT_FPS])), float(round(obs[0, ObsIndex.H_FT] / 100.0) * 100.0))
        ref = load_reference(inputs.references / other.name)
        for name, m in compared:
            run = _evaluate(target, m, ref, maneuver, project, at)
            runs[f"{name}@{at[0]:g}/{at[1]:g}"] = run
            generalisation.append(eval_record(run, maneuver_id, "target", name, ""))
    return rows, generalisation


def _heavier(params: Any, fraction: float, point: tuple[float, float]) -> tuple[Any, float]:
    """The target made heavier by ``fraction`` of its gross weight (inertias scaled alike) and its weight."""
    if isinstance(params, FmuParams):
        heavy_fmu, weight = fmu_heavier(params, fraction)
        return FmuAircraft(heavy_fmu), weight
    base_mass, gross = model_mass_balance(params.model), gross_weight_lbf(params, *point)
    return JSBSimAircraft(heavier(params, fraction, gross, base_mass)), gross * (1.0 + fraction)


def _weight_sweep(project: ProjectParams, maneuver_id: str, tl: CompositeLSTMPolicy, reference: FloatArray,
                  runs: dict[str, Rollout]) -> list[dict[str, Any]]:
    """TL on the target made heavier by each ``tl.weight_sweep`` fraction (inertias scaled alike); the flights go
    into ``runs``. The updated target of params.yaml is +20 % here; the adapt stage flies it by name."""
    maneuver, point = maneuvers.get(maneuver_id), project.sweep.demo_trim
    base_params = project.fleet.targets["target"]
    sweep = []
    for fraction in project.tl.weight_sweep:
        heavy, weight = _heavier(base_params, fraction, point)
        run = _evaluate(heavy, tl, reference, maneuver, project, point)
        runs[f"tl_weight+{100 * fraction:g}%"] = run
        sweep.append({"weight_increase": fraction, "weight_lbf": weight,
                      **eval_record(run, maneuver_id, f"target+{100 * fraction:g}% weight", "tl", "")})
    return sweep


def write_reports(results: dict[str, TLManeuver], reports: Path) -> None:
    """``tl.md`` (the paper's TL table beside ours, the comparisons, the weight sweep) and per maneuver the
    3D trajectories on the target and on the updated target."""

    lines = ["# Transfer learning to the target (JSBSim F-16) from one demonstration", "",
             "PQR-MSE in rad²/s² at the demo's trim (750 ft/s, 15,000 ft) unless stated.", ""]
    for maneuver, result in results.items():
        rows, s = result.rows, result.summary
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
                  f"{'yes' if g['completed'] else 'no'} |" for g in result.generalisation]
        lines += ["", "TL policy vs weight increase (inertias scaled alike):", "",
                  "| weight increase | weight lbf | PQR | completed | outcome |", "|---|---|---|---|---|"]
        lines += [f"| {100 * w['weight_increase']:g} % | {w['weight_lbf']:.0f} | {w['pqr_mse']:.4g} | "
                  f"{'yes' if w['completed'] else 'no'} | {w['terminated_reason'] or ''} |"
                  for w in result.weight_sweep]
        lines.append("")
        runs = result.runs
        plot_trajectories({"pilot demo (target)": result.demo_observations, "TL": runs["tl"].table,
                           "zero-shot": runs["zero_shot"].table, "from scratch": runs["scratch"].table},
                          f"{maneuver} on the target, 750 ft/s 15,000 ft", reports / f"{maneuver}_target.png")
        plot_trajectories({"pilot demo (nominal target)": result.demo_observations,
                           **{f"TL, weight +{name.split('+')[1]}": run.table for name, run in runs.items()
                              if name.startswith("tl_weight+")}},
                          f"{maneuver}: TL on heavier targets", reports / f"{maneuver}_heavier.png")
    with atomic_path(reports / "tl.md") as tmp:
        tmp.write_text("\n".join(lines))


def run(project: ProjectParams, inputs: TLInputs) -> TLResult:
    """:func:`run_maneuver` for every maneuver in turn (the ``tl`` flow runs them side by side)."""
    return TLResult({m: run_maneuver(project, m, inputs) for m in project.sweep.maneuvers})


def write(project: ProjectParams, result: TLResult, outputs: TLOutputs) -> dict[str, Any]:
    """Both models of every maneuver (cards with their metrics), the Rerun recording of every flight,
    ``metrics/tl.json`` and the report; returns the metrics."""
    for maneuver_id, m in result.maneuvers.items():
        save_model(m.tl, outputs.models / "tl" / maneuver_id, {**m.tl_card, "metrics": m.rows["tl"]})
        save_model(m.scratch, outputs.models / "tl_scratch" / maneuver_id, {**m.scratch_card,
                                                                           "metrics": m.rows["scratch"]})
    write_recording(outputs.recording, "tl", [(f"{m}/{entity_name(name)}", run.table, run.describe(f"{m} {name}"))
                                              for m, r in result.maneuvers.items() for name, run in r.runs.items()])
    metrics = result.metrics(outputs.recording)
    write_json(metrics, outputs.metrics)
    write_reports(result.maneuvers, outputs.reports)
    return metrics
