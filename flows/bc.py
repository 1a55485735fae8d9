"""The ``bc`` flow: behaviour cloning of one policy per maneuver on the sweep lake, then evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.artifacts import create_markdown_artifact

from flows import metrics_table
from pilotcore.stages import bc
from pilotcore.stages.project import load_params


@task
def train_and_evaluate(params: Path, lake: Path, references: Path, models: Path, metrics: Path,
                       recording: Path, reports: Path) -> dict[str, Any]:
    return bc.run_stage(load_params(params), lake, references, models, metrics, recording, reports)


@flow(name="bc", log_prints=True)
def bc_flow(params: Path, lake: Path, references: Path, models: Path, metrics: Path, recording: Path,
            reports: Path) -> dict[str, Any]:
    result = train_and_evaluate(params, lake, references, models, metrics, recording, reports)
    create_markdown_artifact(markdown="# Behaviour cloning at 750 ft/s, 15,000 ft (MSE rad²/s²)\n\n"
                             + metrics_table(result, ("pqr_mse", "completed", "completion_rate")), key="bc-results",
                             description="BC beside the NDI expert on the source")
    return result
