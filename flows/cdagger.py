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
from pilotcore.data.io import write_json
from pilotcore.stages import cdagger
from pilotcore.stages.project import load_params

_NOT_METRICS = ("search", "training", "completion_reasons", "envelope", "rollouts")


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
def run_maneuver(params: Path, maneuver: str, bc_models: Path, lake: Path, references: Path, data: Path,
                 models: Path, method: str, recordings: Path | None) -> dict[str, Any]:
    result = cdagger.run_maneuver(load_params(params), maneuver, bc_models / maneuver, lake, references, data,
                                  models, method=method, out_recordings=recordings, run_step=_iteration_task)
    logger = get_run_logger()
    for h in result["history"]:
        logger.info("%s %s iteration %d: PQR-MSE %.5f at 750/15,000, completion: grid %.0f %%, off-grid %.0f %%, "
                    "perturbed %.0f %%", method, maneuver, h["iteration"], h["pqr_mse"], 100 * h["completion_rate"],
                    100 * h.get("off_grid_completion_rate", float("nan")),
                    100 * h.get("perturbed_completion_rate", float("nan")))
    return result


@flow(name="cdagger", task_runner=maneuver_task_runner(len(maneuvers.MANEUVERS)), log_prints=True)
def cdagger_flow(params: Path, bc_models: Path, lake: Path, references: Path, data: Path, models: Path,
                 metrics: Path, method: str = "cdagger", recordings: Path | None = None,
                 reports: Path | None = None) -> dict[str, Any]:
    project = load_params(params)
    futures = {m: run_maneuver.submit(params, m, bc_models, lake, references, data, models, method, recordings)
               for m in project.sweep.maneuvers}
    results = {m: future.result() for m, future in futures.items()}
    summary = {m: {**{f"it{h['iteration']}" if h["iteration"] else "bc": {
        k: v for k, v in h.items() if k not in _NOT_METRICS} for h in r["history"]},
        "final": {k: v for k, v in r["final"].items() if k not in _NOT_METRICS}} for m, r in results.items()}
    write_json(summary, metrics)
    if reports is not None:
        cdagger.write_reports(results, project, method, reports)
        publish(f"{method}-results", reports / f"{method}.md", f"{method} iterations per maneuver")
    return summary
