"""Prefect deployments: retrain on a schedule, re-adapt when the aircraft parameters or a model change.

``pilot serve`` (or ``python -m flows.deploy``) serves three deployments from this process against the
Prefect API of ``PREFECT_API_URL`` (a local ``prefect server start --host 127.0.0.1`` by default):

- ``retrain/retrain-scheduled``: ``dvc repro`` then ``dvc push`` in the project, on the cron of
  ``PILOT_RETRAIN_CRON`` (default: 02:00 every day);
- ``watch-parameters/watch``: every ``PILOT_WATCH_INTERVAL_S`` seconds (default 60), hashes the
  ``aircraft`` section of params.yaml and the cards of the models the adapt stage builds on, keeps the last
  hash in the Prefect Variable ``pilotcore-watch-hash`` and, when it changed, emits the event
  ``pilotcore.parameters.changed``;
- ``readapt/readapt-on-change``: triggered by that event, ``dvc repro adapt report`` (DVC re-runs exactly
  what the change touched) then ``dvc push``.

Every command's output goes to the flow run's log; a failing command fails the run with its last lines.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import subprocess
from pathlib import Path
from typing import Any

import yaml
from prefect import flow, get_run_logger, serve
from prefect.events import DeploymentEventTrigger, emit_event
from prefect.variables import Variable

EVENT = "pilotcore.parameters.changed"
VARIABLE = "pilotcore-watch-hash"
WATCHED_MODELS = ("models/tl", "models/cdagger")


def _run(command: str, repo: Path) -> str:
    logger = get_run_logger()
    logger.info("$ %s  (in %s)", command, repo)
    done = subprocess.run(shlex.split(command), cwd=repo, capture_output=True, text=True, check=False)
    for line in (done.stdout + done.stderr).splitlines()[-200:]:
        logger.info(line)
    if done.returncode != 0:
        tail = " | ".join((done.stdout + done.stderr).strip().splitlines()[-3:])
        raise RuntimeError(f"`{command}` in {repo} exited with {done.returncode}: {tail}")
    return done.stdout


@flow(name="retrain", log_prints=True)
def retrain_flow(repo: str = ".", commands: tuple[str, ...] = ("dvc repro", "dvc push")) -> list[str]:
    """The whole pipeline, then the push of its data and models to the DVC remote."""
    return [_run(c, Path(repo)) for c in commands]


@flow(name="readapt", log_prints=True)
def readapt_flow(repo: str = ".", commands: tuple[str, ...] = ("dvc repro adapt report", "dvc push"),
                 changed_hash: str = "") -> list[str]:
    """Re-adapt after a change of the aircraft parameters or of a base model (DVC decides what re-runs)."""
    get_run_logger().info("re-adapting after a change (watch hash %s)", changed_hash or "unknown")
    return [_run(c, Path(repo)) for c in commands]


def watch_hash(repo: Path) -> str:
    """Hash of what re-adaptation depends on: params.yaml's ``aircraft`` section and the model cards."""
    params = yaml.safe_load((repo / "params.yaml").read_text()) or {}
    digest = hashlib.sha256(json.dumps(params.get("aircraft") or {}, sort_keys=True).encode())
    for folder in WATCHED_MODELS:
        for card in sorted((repo / folder).glob("*/card.json")):
            digest.update(str(card.relative_to(repo)).encode())
            digest.update(json.loads(card.read_text()).get("weights_sha256", "").encode())
    return digest.hexdigest()[:16]


@flow(name="watch-parameters", log_prints=True)
def watch_flow(repo: str = ".", variable: str = VARIABLE) -> bool:
    """Emit :data:`EVENT` when the watch hash differs from the one kept in the Prefect Variable."""
    current = watch_hash(Path(repo))
    last = Variable.get(variable, default=None)
    if last == current:
        return False
    Variable.set(variable, current, overwrite=True)
    if last is None:
        get_run_logger().info("first watch: hash %s recorded, nothing to re-adapt", current)
        return False
    emit_event(event=EVENT, resource={"prefect.resource.id": f"pilotcore.project.{Path(repo).resolve().name}"},
               payload={"hash": current, "previous": last})
    get_run_logger().info("parameters or models changed (%s -> %s): emitted %s", last, current, EVENT)
    return True


def deployments(repo: str = ".", cron: str | None = None, interval_s: float | None = None,
                readapt_commands: tuple[str, ...] | None = None) -> list[Any]:
    """The three deployments (see the module docstring); arguments override the environment defaults."""
    cron = cron or os.environ.get("PILOT_RETRAIN_CRON", "0 2 * * *")
    interval_s = interval_s or float(os.environ.get("PILOT_WATCH_INTERVAL_S", "60"))
    readapt_parameters: dict[str, Any] = {"repo": repo, "changed_hash": "{{ event.payload.hash }}"}
    if readapt_commands is not None:
        readapt_parameters["commands"] = list(readapt_commands)
    return [
        retrain_flow.to_deployment("retrain-scheduled", cron=cron, parameters={"repo": repo},
                                   description="dvc repro + dvc push on a schedule"),
        watch_flow.to_deployment("watch", interval=interval_s, parameters={"repo": repo},
                                 description=f"emit {EVENT} when the aircraft parameters or a model change"),
        readapt_flow.to_deployment(
            "readapt-on-change", description="dvc repro adapt report + dvc push on every change event",
            triggers=[DeploymentEventTrigger(expect={EVENT}, parameters=readapt_parameters)]),
    ]


def main(repo: str = ".") -> None:
    serve(*deployments(repo))


if __name__ == "__main__":
    main()
