"""The ``adapt`` flow: residual TD3 on the updated target, per maneuver, with its baselines."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger

from pilotcore.config import load_params
from pilotcore.learn import adapt


@flow(name="adapt", log_prints=True)
def adapt_flow(params: Path, tl_models: Path, references: Path, models: Path, metrics: Path, recording: Path,
               reports: Path, plots: Path) -> dict[str, Any]:
    project = load_params(params)
    result = adapt.run_stage(project, tl_models, references, models, metrics, recording, reports, plots)
    logger = get_run_logger()
    for maneuver, rows in result.items():
        for name in ("tl_nominal_target", "tl", "tl_td3", "ndi_source_model", "td3_scratch"):
            row = rows[name]
            logger.info("%s %s on %s: PQR-MSE %.5f, completed %s %s", maneuver, name, row["aircraft"],
                        row["pqr_mse"], row["completed"], row["terminated_reason"] or "")
    return result
