"""The ``bc`` flow: behaviour cloning of one policy per maneuver on the sweep lake, then evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, task

from pilotcore.config import load_params
from pilotcore.learn import bc


@task
def train_and_evaluate(params: Path, lake: Path, references: Path, models: Path, metrics: Path,
                       recording: Path, reports: Path) -> dict[str, Any]:
    return bc.run_stage(load_params(params), lake, references, models, metrics, recording, reports)


@flow(name="bc", log_prints=True)
def bc_flow(params: Path, lake: Path, references: Path, models: Path, metrics: Path, recording: Path,
            reports: Path) -> dict[str, Any]:
    return train_and_evaluate(params, lake, references, models, metrics, recording, reports)
