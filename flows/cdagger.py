"""The ``cdagger`` flow: Confidence-DAgger (or the plain-DAgger baseline), one task per maneuver (side by side,
one process each: :func:`flows.maneuver_task_runner`), and within it one task per iteration.

An iteration's outputs (its data partition and model directory, whose card records a hash of the iteration's
inputs: the parent model's weights, the data, the parameters, the code) are its persisted result: a re-run after
an interruption finds the finished iterations by that hash and resumes at the next unfinished one. That hash is
also the iteration task's cache key, so the Prefect UI shows a re-run's finished iterations as Cached (the stage
then reads the iteration's files, or runs it again if they are gone).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task

from flows import maneuver_task_runner, publish
from pilotcore import maneuvers
from pilotcore.stages import cdagger
from pilotcore.stages.project import load_params


def _iteration_key(context: Any, parameters: dict[str, Any]) -> str:
    """The iteration's input hash: a re-run with the same inputs finds the task's result as Cached."""
    iterations: cdagger.Iterations = parameters["iterations"]
    return f"{iterations.method}-{iterations.maneuver_id}-it{parameters['k']}-{parameters['key']}"


@task(cache_key_fn=_iteration_key, persist_result=True, task_run_name="{iterations.method} "
      "{iterations.maneuver_id} iteration {k}")
def iteration(iterations: cdagger.Iterations, k: int, key: str) -> dict[str, Any]:
    """One C-DAgger (or DAgger) iteration: :meth:`pilotcore.stages.cdagger.Iterations.step`."""
    record = iterations.step(k, key)
    get_run_logger().info("%s %s iteration %d: PQR-MSE %.5f at 750/15,000, grid completion %.0f %%", iterations.method,
                          iterations.maneuver_id, k, record["pqr_mse"], 100 * record["completion_rate"])
    return record


def _iteration_task(iterations: cdagger.Iterations, k: int, key: str) -> dict[str, Any]:
    return iteration(iterations, k, key)


@task(retries=1)
def run_maneuver(params: Path, maneuver: str, inputs: cdagger.CDaggerInputs) -> cdagger.CDaggerManeuver:
    result = cdagger.run_maneuver(load_params(params), maneuver, inputs, run_step=_iteration_task)
    logger = get_run_logger()
    for h in result.history:
        logger.info("%s %s iteration %d: PQR-MSE %.5f at 750/15,000, completion: grid %.0f %%, off-grid %.0f %%, "
                    "perturbed %.0f %%", inputs.method, maneuver, h["iteration"], h["pqr_mse"],
                    100 * h["completion_rate"], 100 * h.get("off_grid_completion_rate", float("nan")),
                    100 * h.get("perturbed_completion_rate", float("nan")))
    logger.info("%s %s: the iterations ended after iteration %d (%s); iteration %d handed on", inputs.method, maneuver,
                result.history[-1]["iteration"], result.card["stopped"], result.final["iteration"])
    return result


@flow(name="cdagger", task_runner=maneuver_task_runner(len(maneuvers.MANEUVERS)), log_prints=True)
def cdagger_flow(params: Path, bc_models: Path, lake: Path, references: Path, data: Path, models: Path,
                 metrics: Path, method: str = "cdagger", recordings: Path | None = None,
                 reports: Path | None = None) -> dict[str, Any]:
    project = load_params(params)
    inputs = cdagger.CDaggerInputs(bc_models, lake, references, data, models, method, recordings)
    futures = {m: run_maneuver.submit(params, m, inputs) for m in project.sweep.maneuvers}
    result = cdagger.CDaggerResult(method, {m: future.result() for m, future in futures.items()})
    written = cdagger.write(project, result, cdagger.CDaggerOutputs(models, metrics, reports))
    if reports is not None:
        publish(f"{method}-results", reports / f"{method}.md", f"{method} iterations per maneuver")
    return written
