"""Stage ``bc``: one behaviour-cloned policy per maneuver from the sweep lake, evaluated beside the NDI."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.data.io import write_json
from pilotcore.evaluate.coverage import coverage_record, fly_sets
from pilotcore.evaluate.figures import plot_envelope, plot_trajectories
from pilotcore.evaluate.rollout import NDIPolicy, WindowPolicyController, eval_record, evaluate_points
from pilotcore.learn import checkpoint as checkpoint_store
from pilotcore.learn.bc import TorchPolicy, train_policy
from pilotcore.learn.policy import save_model
from pilotcore.maneuvers.reference import load_reference, reference_path
from pilotcore.record import write_recording


def run_stage(project: Any, lake: Path, references: Path, models: Path, metrics_path: Path,
              recording: Path, reports: Path = Path("reports/bc"),
              checkpoints: Path = checkpoint_store.CHECKPOINT_ROOT / "bc") -> dict[str, Any]:
    """Stage ``bc``: one policy per maneuver; each evaluated beside the NDI at 750/15,000, over the grid, the
    off-grid trims and the perturbed starts.

    Training checkpoints every epoch under ``checkpoints`` (removed once every output is written), so a
    killed stage resumes its training where it stopped.
    """

    metrics: dict[str, Any] = {}
    recorded = []
    for maneuver_id in project.sweep.maneuvers:
        model, card = train_policy(lake, maneuver_id, project.bc, checkpoints / f"{maneuver_id}.pt")
        maneuver = maneuvers.get(maneuver_id)
        reference = load_reference(reference_path(references, project.sweep.demo_trim, maneuver_id))
        grid = list(project.sweep.grid.points())
        points = [(750.0, 15000.0), *[p for p in grid if p != (750.0, 15000.0)]]
        sets = fly_sets(make_aircraft("source", project.fleet), WindowPolicyController(
            TorchPolicy(model), project.evaluate.sample_dt_s), reference, maneuver, project.evaluate, points,
            points[0])
        bc_runs = sets["grid"]
        ndi_runs = evaluate_points(make_aircraft("source", project.fleet), NDIPolicy(project.ndi), reference, maneuver,
                                   project.evaluate, points[:1])
        metrics[maneuver_id] = {
            "bc": {**eval_record(bc_runs[0], maneuver_id, "source", "bc", str(recording)),
                   **coverage_record(sets)},
            "ndi": eval_record(ndi_runs[0], maneuver_id, "source", "ndi", str(recording)),
        }
        plot_trajectories({"BC": bc_runs[0].table, "NDI expert (reference replicated)": ndi_runs[0].table},
                          f"{maneuver_id}, source, 750 ft/s 15,000 ft", reports / f"{maneuver_id}_trajectory.png")
        plot_envelope(points, [r.metrics["pqr_mse"] for r in bc_runs], [r.completed for r in bc_runs],
                      f"BC {maneuver_id} over the grid", reports / f"{maneuver_id}_envelope.png")
        card["metrics"] = metrics[maneuver_id]
        save_model(model, models / maneuver_id, card)
        recorded += [(f"bc-{r.rollout_id}", r.table, r.describe(f"{maneuver_id}, bc policy")) for r in bc_runs]
        recorded.append((f"ndi-{ndi_runs[0].rollout_id}", ndi_runs[0].table,
                         ndi_runs[0].describe(f"{maneuver_id}, ndi expert")))
    write_json(metrics, metrics_path)
    write_recording(recording, "bc", recorded)
    shutil.rmtree(checkpoints, ignore_errors=True)
    return metrics
