"""Stage ``bc``: one behaviour-cloned policy per maneuver from the sweep lake, evaluated beside the NDI.

:func:`run_maneuver` trains and flies one maneuver, :func:`run` every maneuver in turn; neither writes an output
(training checkpoints every epoch under ``BCInputs.checkpoints``, so a killed stage resumes its training where it
stopped). :func:`write` writes the models, metrics, figures and the Rerun recording.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.data.io import write_json
from pilotcore.evaluate.coverage import coverage_record, fly_sets
from pilotcore.evaluate.figures import plot_envelope, plot_trajectories
from pilotcore.evaluate.rollout import NDIPolicy, Rollout, WindowPolicyController, eval_record, evaluate_points
from pilotcore.learn import checkpoint as checkpoint_store
from pilotcore.learn.bc import TorchPolicy, train_policy
from pilotcore.learn.policy import CompositeLSTMPolicy, save_model
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference, reference_path
from pilotcore.record import write_recording
from pilotcore.stages.project import ProjectParams


@dataclass(frozen=True)
class BCInputs:
    """What the stage reads."""

    lake: Path
    """The sweep's Parquet lake (``data/sweep``)."""
    references: Path
    """The folder of P, Q, R and throttle references (``data/references``)."""
    checkpoints: Path = checkpoint_store.CHECKPOINT_ROOT / "bc"
    """Where training checkpoints live until the outputs are written (one file per maneuver)."""


@dataclass(frozen=True)
class BCOutputs:
    """What the stage writes."""

    models: Path
    """One model directory per maneuver goes here (``models/bc/<maneuver>``)."""
    metrics: Path
    """The metrics JSON (``metrics/bc.json``)."""
    recording: Path
    """The Rerun recording of every flight (``recordings/bc.rrd``)."""
    reports: Path
    """The folder of the trajectory and envelope figures (``reports/bc``)."""


@dataclass(frozen=True)
class BCManeuver:
    """One maneuver's policy and its flights."""

    maneuver: str
    """The maneuver id."""
    model: CompositeLSTMPolicy
    """The trained policy."""
    card: dict[str, Any]
    """Its model card as training left it (the metrics are added on writing)."""
    points: tuple[tuple[float, float], ...]
    """The trims flown: the paper's reference trim first, then the rest of the grid (vt ft/s, h ft)."""
    sets: dict[str, list[Rollout]]
    """The policy's rollouts per set of starts (``grid``, ``off_grid``, ``perturbed``)."""
    ndi: Rollout
    """The NDI expert at the paper's reference trim."""

    def metrics(self, recording: Path) -> dict[str, Any]:
        """``{"bc": ..., "ndi": ...}``: the ``pilot eval`` fields at the reference trim, BC's with its envelope
        coverage."""
        return {"bc": {**eval_record(self.sets["grid"][0], self.maneuver, "source", "bc", str(recording)),
                       **coverage_record(self.sets)},
                "ndi": eval_record(self.ndi, self.maneuver, "source", "ndi", str(recording))}


@dataclass(frozen=True)
class BCResult:
    """The stage's result: every maneuver's :class:`BCManeuver`."""

    maneuvers: dict[str, BCManeuver]
    """By maneuver id, in the order of ``sweep.maneuvers``."""

    def metrics(self, recording: Path) -> dict[str, Any]:
        """``metrics/bc.json``: per maneuver :meth:`BCManeuver.metrics`."""
        return {m: result.metrics(recording) for m, result in self.maneuvers.items()}


def run_maneuver(project: ProjectParams, maneuver_id: str, inputs: BCInputs) -> BCManeuver:
    """Train one policy and fly it at the reference trim, over the grid, the off-grid trims and the perturbed
    starts; the NDI at the reference trim beside it."""
    model, card = train_policy(inputs.lake, maneuver_id, project.bc, inputs.checkpoints / f"{maneuver_id}.pt")
    maneuver = maneuvers.get(maneuver_id)
    reference = load_reference(reference_path(inputs.references, project.sweep.demo_trim, maneuver_id))
    points = [PAPER_TRIM, *[p for p in project.sweep.grid.points() if p != PAPER_TRIM]]
    controller = WindowPolicyController(TorchPolicy(model), project.evaluate.sample_dt_s)
    sets = fly_sets(make_aircraft("source", project.fleet), controller, reference, maneuver, project.evaluate,
                    points, points[0])
    ndi = evaluate_points(make_aircraft("source", project.fleet), NDIPolicy(project.ndi), reference, maneuver,
                          project.evaluate, points[:1])[0]
    return BCManeuver(maneuver_id, model, card, tuple(points), sets, ndi)


def run(project: ProjectParams, inputs: BCInputs) -> BCResult:
    """:func:`run_maneuver` for every maneuver in turn."""
    return BCResult({m: run_maneuver(project, m, inputs) for m in project.sweep.maneuvers})


def write(project: ProjectParams, result: BCResult, outputs: BCOutputs) -> dict[str, Any]:
    """The models (their cards with the metrics), figures, metrics and the recording; returns the metrics."""
    metrics = result.metrics(outputs.recording)
    recorded = []
    for maneuver_id, m in result.maneuvers.items():
        runs = m.sets["grid"]
        plot_trajectories({"BC": runs[0].table, "NDI expert (reference replicated)": m.ndi.table},
                          f"{maneuver_id}, source, 750 ft/s 15,000 ft",
                          outputs.reports / f"{maneuver_id}_trajectory.png")
        plot_envelope(list(m.points), [r.metrics["pqr_mse"] for r in runs], [r.completed for r in runs],
                      f"BC {maneuver_id} over the grid", outputs.reports / f"{maneuver_id}_envelope.png")
        save_model(m.model, outputs.models / maneuver_id, {**m.card, "metrics": metrics[maneuver_id]})
        recorded += [(f"bc-{r.rollout_id}", r.table, r.describe(f"{maneuver_id}, bc policy")) for r in runs]
        recorded.append((f"ndi-{m.ndi.rollout_id}", m.ndi.table, m.ndi.describe(f"{maneuver_id}, ndi expert")))
    write_json(metrics, outputs.metrics)
    write_recording(outputs.recording, "bc", recorded)
    return metrics
