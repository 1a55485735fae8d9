"""The ``adapt`` flow: residual TD3 on the updated target, per maneuver a Prefect task (side by side, one
process each: :func:`flows.maneuver_task_runner`), with its baselines; then the stage's outputs."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task

from flows import maneuver_task_runner, publish
from pilotcore import maneuvers
from pilotcore.stages import adapt
from pilotcore.stages.project import load_params


@task
def adapt_maneuver(params: Path, maneuver: str, inputs: adapt.AdaptInputs) -> adapt.AdaptManeuver:
    result = adapt.run_maneuver(load_params(params), maneuver, inputs)
    logger = get_run_logger()
    for name, row in result.rows.items():
        logger.info("%s %s on %s: PQR-MSE %.5f, completed %s %s", maneuver, name, row["aircraft"],
                    row["pqr_mse"], row["completed"], row["terminated_reason"] or "")
    return result


@flow(name="adapt", task_runner=maneuver_task_runner(len(maneuvers.MANEUVERS)), log_prints=True)
def adapt_flow(params: Path, tl_models: Path, references: Path, models: Path, metrics: Path, recording: Path,
               reports: Path, plots: Path) -> dict[str, Any]:
    project = load_params(params)
    inputs = adapt.AdaptInputs(tl_models, references)
    futures = {m: adapt_maneuver.submit(params, m, inputs) for m in project.sweep.maneuvers}
    result = adapt.AdaptResult({m: future.result() for m, future in futures.items()})
    written = adapt.write(project, result, adapt.AdaptOutputs(models, metrics, recording, reports, plots))
    if inputs.checkpoints is not None:
        shutil.rmtree(inputs.checkpoints, ignore_errors=True)
    publish("adapt-results", reports / "adapt.md", "residual TD3 on the updated target beside its baselines")
    return written
