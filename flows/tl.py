"""The ``tl`` flow: transfer learning to the target from one demonstration, per maneuver a Prefect task."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger

from pilotcore.config import load_params
from pilotcore.learn import transfer


@flow(name="tl", log_prints=True)
def tl_flow(params: Path, source_models: Path, demos: Path, references: Path, models: Path, metrics: Path,
            recording: Path, reports: Path) -> dict[str, Any]:
    project = load_params(params)
    result = transfer.run_stage(project, source_models, demos, references, models, metrics, recording, reports)
    logger = get_run_logger()
    for maneuver, rows in result.items():
        for name in ("zero_shot", "scratch", "tl"):
            row = rows[name]
            logger.info("%s %s: PQR-MSE %.5f on %s, completed %s %s", maneuver, name, row["pqr_mse"],
                        row["aircraft"], row["completed"], row["terminated_reason"] or "")
    return result
