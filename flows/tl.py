"""The ``tl`` flow: transfer learning to the target from one demonstration, per maneuver a Prefect task (side by
side, one process each: :func:`flows.maneuver_task_runner`); then the stage's outputs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task

from flows import maneuver_task_runner, publish
from pilotcore import maneuvers
from pilotcore.stages import tl
from pilotcore.stages.project import load_params


@task
def transfer_maneuver(params: Path, maneuver: str, inputs: tl.TLInputs) -> tl.TLManeuver:
    result = tl.run_maneuver(load_params(params), maneuver, inputs)
    logger = get_run_logger()
    for name in ("zero_shot", "scratch", "tl"):
        row = result.rows[name]
        logger.info("%s %s: PQR-MSE %.5f on %s, completed %s %s", maneuver, name, row["pqr_mse"],
                    row["aircraft"], row["completed"], row["terminated_reason"] or "")
    return result


@flow(name="tl", task_runner=maneuver_task_runner(len(maneuvers.MANEUVERS)), log_prints=True)
def tl_flow(params: Path, source_models: Path, demos: Path, references: Path, models: Path, metrics: Path,
            recording: Path, reports: Path) -> dict[str, Any]:
    project = load_params(params)
    inputs = tl.TLInputs(source_models, demos, references)
    futures = {m: transfer_maneuver.submit(params, m, inputs) for m in project.sweep.maneuvers}
    result = tl.TLResult({m: future.result() for m, future in futures.items()})
    written = tl.write(project, result, tl.TLOutputs(models, metrics, recording, reports))
    publish("tl-results", reports / "tl.md", "transfer learning to the target from one demonstration")
    return written
