"""The ``cdagger`` flow: Confidence-DAgger per maneuver, each iteration a Prefect task.

An iteration's outputs (its data partition and model directory, whose card records a hash of the iteration's
inputs: the parent model's weights, the data, the parameters) are its persisted result: a re-run after an
interruption finds the finished iterations by that hash and resumes at the next unfinished one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import flow, task

from pilotcore.config import load_params
from pilotcore.data.io import write_json
from pilotcore.learn import cdagger


@task(retries=1)
def run_maneuver(params: Path, maneuver: str, bc_models: Path, lake: Path, references: Path, data: Path,
                 models: Path) -> dict[str, Any]:
    return cdagger.run_maneuver(load_params(params), maneuver, bc_models / maneuver, lake, references, data, models)


@flow(name="cdagger", log_prints=True)
def cdagger_flow(params: Path, bc_models: Path, lake: Path, references: Path, data: Path, models: Path,
                 metrics: Path) -> dict[str, Any]:
    project = load_params(params)
    results = {m: run_maneuver(params, m, bc_models, lake, references, data, models)
               for m in project.sweep.maneuvers}
    summary = {m: {f"it{h['iteration']}" if h["iteration"] else "bc": {
        k: v for k, v in h.items() if k not in ("search", "training", "completion_reasons")}
        for h in r["history"]} for m, r in results.items()}
    write_json(summary, metrics)
    return summary
