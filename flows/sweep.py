"""The ``sweep`` flow: NDI replications of every demo over the trim grid, fanned out with ``.map``.

Tasks that touch files (reading references, writing the lake) retry; the rollouts are pure computation.
Each finished chunk is saved under ``checkpoints`` as it completes, so a killed sweep resumes with the
chunks still to fly (the key covers code, aircraft, NDI and reference); the folder goes once the lake is
written.
The task runner is threads by default; ``sweep.task_runner: dask`` (or the environment variable
``PILOTCORE_DASK_ADDRESS``) runs the same tasks on Dask: ``local`` starts a LocalCluster, anything else is a
scheduler address.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner

from flows import publish
from pilotcore import hold
from pilotcore.evaluate.rollout import Rollout
from pilotcore.learn.checkpoint import CHECKPOINT_ROOT
from pilotcore.stages import sweep
from pilotcore.stages.project import ProjectParams, load_params


@task(retries=2, retry_delay_seconds=1)
def load_references(project: ProjectParams, inputs: sweep.SweepInputs) -> dict[str, Any]:
    return sweep.references(project, inputs)


@task
def fly_chunk(project: ProjectParams, chunk: sweep.Chunk, reference: Any) -> list[Rollout]:
    return sweep.run_chunk(project, chunk, reference)


@task(retries=2, retry_delay_seconds=1)
def write_outputs(project: ProjectParams, result: sweep.SweepResult, outputs: sweep.SweepOutputs) -> dict[str, Any]:
    return sweep.write(project, result, outputs)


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
    def sweep_flow(references_dir: Path, out_dir: Path, metrics: Path, report: Path, recording: Path,
                   checkpoints: Path = CHECKPOINT_ROOT / "sweep") -> dict[str, Any]:
        inputs = sweep.SweepInputs(references_dir)
        references = load_references(project, inputs)
        work = sweep.chunks(project)
        saved = [checkpoints / f"{sweep.chunk_key(project, c, references[c.maneuver])}.npz" for c in work]
        flown: dict[int, list[Rollout]] = {}
        for i, path in enumerate(saved):
            cached = sweep.load_chunk(path)
            if cached is not None:
                flown[i] = cached
        todo = [i for i in range(len(work)) if i not in flown]
        if flown:
            print(f"sweep: resuming, {len(flown)} of {len(work)} chunks already flown ({checkpoints})")
        futures = fly_chunk.map([project] * len(todo), [work[i] for i in todo],
                                [references[work[i].maneuver] for i in todo])
        index = {future.task_run_id: i for i, future in zip(todo, futures, strict=True)}
        for future in as_completed(list(futures)):
            i = index[future.task_run_id]
            flown[i] = future.result()
            sweep.save_chunk(saved[i], flown[i])
            hold.point("sweep-chunk", len(flown))
            done = sum(r.completed for r in flown[i])
            print(f"sweep: chunk {len(flown)}/{len(work)} ({work[i].maneuver}, {len(work[i].points)} trims): "
                  f"{done} completed")
        result = sweep.collect(project, inputs, work, flown)
        metrics_out = write_outputs(project, result, sweep.SweepOutputs(out_dir, metrics, report, recording))
        publish("sweep-results", report, "NDI replications of the demos over the trim grid")
        shutil.rmtree(checkpoints, ignore_errors=True)
        return metrics_out

    return sweep_flow


def run(params: Path, references_dir: Path, out_dir: Path, metrics: Path, report: Path,
        recording: Path) -> dict[str, Any]:
    project = load_params(params)
    return sweep_flow_for(project)(references_dir, out_dir, metrics, report, recording)  # type: ignore[no-any-return]
