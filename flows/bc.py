"""The ``bc`` flow: behaviour cloning of one policy per maneuver on the sweep lake, then evaluation."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from prefect import flow, task

from flows import publish_metrics
from pilotcore.stages import bc
from pilotcore.stages.project import ProjectParams, load_params


@task
def train_and_evaluate(project: ProjectParams, inputs: bc.BCInputs) -> bc.BCResult:
    return bc.run(project, inputs)


@flow(name="bc", log_prints=True)
def bc_flow(params: Path, lake: Path, references: Path, models: Path, metrics: Path, recording: Path,
            reports: Path) -> dict[str, Any]:
    project, inputs = load_params(params), bc.BCInputs(lake, references)
    result = train_and_evaluate(project, inputs)
    written = bc.write(project, result, bc.BCOutputs(models, metrics, recording, reports))
    shutil.rmtree(inputs.checkpoints, ignore_errors=True)
    publish_metrics("bc-results", "# Behaviour cloning at 750 ft/s, 15,000 ft (MSE rad²/s²)", written,
                    ("pqr_mse", "completed", "completion_rate"), "BC beside the NDI expert on the source")
    return written
