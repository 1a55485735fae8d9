"""The ``sweep`` flow: NDI replications of every demo over the trim grid, fanned out with ``.map``.

Tasks that touch files (reading references, writing the lake) retry; the rollouts are pure computation.
The task runner is threads by default; ``sweep.task_runner: dask`` (or the environment variable
``PILOTCORE_DASK_ADDRESS``) runs the same tasks on Dask: ``local`` starts a LocalCluster, anything else is a
scheduler address.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.task_runners import ThreadPoolTaskRunner

from pilotcore.config import ProjectParams, load_params
from pilotcore.evaluate.rollout import Rollout
from pilotcore.learn import sweep


@task(retries=2, retry_delay_seconds=1)
def load_references(project: ProjectParams, references_dir: Path) -> dict[str, Any]:
    return {m: sweep.load_reference(sweep.reference_path(references_dir, project, m)) for m in project.sweep.maneuvers}


@task
def fly_chunk(project: ProjectParams, chunk: sweep.Chunk, reference: Any) -> list[Rollout]:
    return sweep.run_chunk(project, chunk, reference)


@task(retries=2, retry_delay_seconds=1)
def write_outputs(project: ProjectParams, results: dict[str, list[Rollout]], out_dir: Path, metrics: Path,
                  report: Path, recording: Path, references_dir: Path) -> dict[str, Any]:
    return sweep.write_lake(project, results, out_dir, metrics, report, recording, references_dir)


def task_runner(project: ProjectParams) -> Any:
    """Threads, or Dask when params or PILOTCORE_DASK_ADDRESS ask for it."""
    address = os.environ.get("PILOTCORE_DASK_ADDRESS") or (
        project.sweep.dask_address if project.sweep.task_runner == "dask" else "")
    if not address:
        return ThreadPoolTaskRunner(max_workers=max(1, project.sweep.chunks))
    from prefect_dask.task_runners import DaskTaskRunner

    if address == "local":
        return DaskTaskRunner(cluster_kwargs={"n_workers": 2, "threads_per_worker": 1, "processes": True,
                                              "dashboard_address": None})
    return DaskTaskRunner(address=address)


def sweep_flow_for(project: ProjectParams) -> Any:
    @flow(name="sweep", task_runner=task_runner(project), log_prints=True)
    def sweep_flow(references_dir: Path, out_dir: Path, metrics: Path, report: Path, recording: Path) -> dict[str, Any]:
        references = load_references(project, references_dir)
        work = sweep.chunks(project)
        futures = fly_chunk.map([project] * len(work), work, [references[c.maneuver] for c in work])
        results: dict[str, list[Rollout]] = {m: [] for m in project.sweep.maneuvers}
        for chunk, future in zip(work, futures, strict=True):
            results[chunk.maneuver] += future.result()
        for rollouts in results.values():
            rollouts.sort(key=lambda r: (r.vt_fps, r.h_ft))
        return write_outputs(project, results, out_dir, metrics, report, recording, references_dir)

    return sweep_flow


def run(params: Path, references_dir: Path, out_dir: Path, metrics: Path, report: Path,
        recording: Path) -> dict[str, Any]:
    project = load_params(params)
    return sweep_flow_for(project)(references_dir, out_dir, metrics, report, recording)  # type: ignore[no-any-return]
