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

Runs that cannot collide:
- ``readapt`` runs one at a time (deployment concurrency limit 1, later runs queued) and coalesces: a run whose
  watched state was already re-adapted (the Variable ``pilotcore-readapted-hash``) returns at once, so a burst of
  change events costs one re-adaptation per distinct state;
- ``watch`` never overlaps itself (limit 1, a new run while one is running is cancelled), so the late runs that
  a restarted ``serve`` picks up at once check one after another and emit at most once per change;
- every ``dvc`` command of ``retrain`` and ``readapt`` holds the project's lock file (``.dvc/tmp/pilot-repro.lock``):
  the two never run ``dvc repro`` at the same time; the second waits.
Each readapt run logs what changed (params keys, model cards, old and new hash) and publishes the metrics it
produced as the markdown artifact ``readapt-metrics``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shlex
import subprocess
from collections.abc import Iterator
from datetime import UTC
from pathlib import Path
from typing import Any

import yaml
from prefect import flow, get_run_logger, serve
from prefect.artifacts import create_markdown_artifact
from prefect.client.schemas.objects import ConcurrencyLimitConfig, ConcurrencyLimitStrategy
from prefect.events import DeploymentEventTrigger, emit_event
from prefect.variables import Variable

from flows import metrics_table

EVENT = "pilotcore.parameters.changed"
VARIABLE = "pilotcore-watch-hash"
STATE_VARIABLE = "pilotcore-watch-state"
"""The watched state itself (aircraft section, model cards), so a change can be named key by key."""
READAPTED = "pilotcore-readapted-hash"
"""The watch hash the last successful readapt run rebuilt."""
WATCHED_MODELS = ("models/tl", "models/cdagger")
LOCK = Path(".dvc") / "tmp" / "pilot-repro.lock"


@contextlib.contextmanager
def repro_lock(repo: Path) -> Iterator[None]:
    """Hold the project's DVC lock file: ``retrain`` and ``readapt`` wait for each other instead of colliding on
    DVC's own locks."""
    path = repo / LOCK
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as handle:
        get_run_logger().info("waiting for %s", path)
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _run(command: str, repo: Path) -> str:
    logger = get_run_logger()
    logger.info("$ %s  (in %s)", command, repo)
    with repro_lock(repo):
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
                 changed_hash: str = "", changed: str = "", previous_hash: str = "") -> list[str]:
    """Re-adapt after a change of the aircraft parameters or of a base model (DVC decides what re-runs); a run
    whose watched state was already re-adapted (by an earlier queued run) returns at once."""
    logger = get_run_logger()
    root = Path(repo)
    current = watch_hash(root)
    logger.info("change %s -> %s: %s", previous_hash or "?", changed_hash or "?", changed or "unnamed")
    if Variable.get(READAPTED, default=None) == current:
        logger.info("the watched state %s is already re-adapted: nothing to do", current)
        return []
    outputs = [_run(c, root) for c in commands]
    Variable.set(READAPTED, current, overwrite=True)
    metrics = root / "metrics" / "adapt.json"
    if metrics.is_file():
        table = metrics_table(json.loads(metrics.read_text()))
        create_markdown_artifact(markdown=f"# Re-adaptation of state {current}\n\nChanged: "
                                 f"{changed or 'unnamed'} ({previous_hash or '?'} -> {current})\n\n{table}",
                                 key="readapt-metrics", description="metrics/adapt.json after re-adaptation")
        logger.info("metrics/adapt.json after re-adaptation:\n%s", table)
    return outputs


def watch_state(repo: Path) -> dict[str, Any]:
    """What re-adaptation depends on: params.yaml's ``aircraft`` section and the weights hash of each model card."""
    params = yaml.safe_load((repo / "params.yaml").read_text()) or {}
    models = {str(card.relative_to(repo)): json.loads(card.read_text()).get("weights_sha256", "")
              for folder in WATCHED_MODELS for card in sorted((repo / folder).glob("*/card.json"))}
    return {"aircraft": params.get("aircraft") or {}, "models": models}


def watch_hash(repo: Path) -> str:
    """Hash of :func:`watch_state`."""
    state = watch_state(repo)
    digest = hashlib.sha256(json.dumps(state["aircraft"], sort_keys=True).encode())
    for name, weights in state["models"].items():
        digest.update(name.encode())
        digest.update(weights.encode())
    return digest.hexdigest()[:16]


def changed_keys(before: Any, after: Any, prefix: str = "") -> list[str]:
    """The dotted keys whose values differ between two watch states (``aircraft.updated_target.xcg``, a card)."""
    if isinstance(before, dict) and isinstance(after, dict):
        return [k for key in sorted(set(before) | set(after), key=str)
                for k in changed_keys(before.get(key), after.get(key), f"{prefix}{key}.")]
    return [] if before == after else [prefix.rstrip(".")]


@flow(name="watch-parameters", log_prints=True)
def watch_flow(repo: str = ".", variable: str = VARIABLE) -> bool:
    """Emit :data:`EVENT` when the watch hash differs from the one kept in the Prefect Variable."""
    current, state = watch_hash(Path(repo)), watch_state(Path(repo))
    last = Variable.get(variable, default=None)
    if last == current:
        return False
    before = Variable.get(STATE_VARIABLE, default=None)
    Variable.set(variable, current, overwrite=True)
    Variable.set(STATE_VARIABLE, json.dumps(state, sort_keys=True), overwrite=True)
    if last is None:
        get_run_logger().info("first watch: hash %s recorded, nothing to re-adapt", current)
        return False
    changed = changed_keys(json.loads(before), state) if isinstance(before, str) else []
    emit_event(event=EVENT, resource={"prefect.resource.id": f"pilotcore.project.{Path(repo).resolve().name}"},
               payload={"hash": current, "previous": last, "changed": changed})
    get_run_logger().info("parameters or models changed (%s -> %s: %s): emitted %s", last, current,
                          ", ".join(changed) or "unnamed", EVENT)
    return True


def deployments(repo: str = ".", cron: str | None = None, interval_s: float | None = None,
                readapt_commands: tuple[str, ...] | None = None) -> list[Any]:
    """The three deployments (see the module docstring); arguments override the environment defaults."""
    cron = cron or os.environ.get("PILOT_RETRAIN_CRON", "0 2 * * *")
    interval_s = interval_s or float(os.environ.get("PILOT_WATCH_INTERVAL_S", "60"))
    readapt_parameters: dict[str, Any] = {
        "repo": repo, "changed_hash": "{{ event.payload.hash }}", "previous_hash": "{{ event.payload.previous }}",
        "changed": "{{ event.payload.changed | join(', ') }}"}
    if readapt_commands is not None:
        readapt_parameters["commands"] = list(readapt_commands)
    return [
        retrain_flow.to_deployment("retrain-scheduled", cron=cron, parameters={"repo": repo},
                                   description="dvc repro + dvc push on a schedule"),
        watch_flow.to_deployment("watch", interval=interval_s, parameters={"repo": repo},
                                 description=f"emit {EVENT} when the aircraft parameters or a model change",
                                 concurrency_limit=ConcurrencyLimitConfig(
                                     limit=1, collision_strategy=ConcurrencyLimitStrategy.CANCEL_NEW)),
        readapt_flow.to_deployment(
            "readapt-on-change", description="dvc repro adapt report + dvc push on every change event",
            triggers=[DeploymentEventTrigger(expect={EVENT}, parameters=readapt_parameters)],
            concurrency_limit=ConcurrencyLimitConfig(limit=1, collision_strategy=ConcurrencyLimitStrategy.ENQUEUE)),
    ]


DEPLOYMENTS = ("retrain/retrain-scheduled", "readapt/readapt-on-change", "watch-parameters/watch")


async def _recover() -> dict[str, int]:
    """Runs a stopped ``serve`` left behind on these deployments (served by one process at a time): RUNNING or
    PENDING runs are marked Crashed (their process is gone; that frees their concurrency slots), and watch runs
    scheduled for the downtime are cancelled (the next interval checks once). Returns the counts."""
    from datetime import datetime

    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import (
        FlowRunFilter,
        FlowRunFilterDeploymentId,
        FlowRunFilterState,
        FlowRunFilterStateType,
    )
    from prefect.client.schemas.objects import StateType
    from prefect.exceptions import ObjectNotFound
    from prefect.states import Cancelled, Crashed

    counts = {"crashed": 0, "cancelled": 0}
    now = datetime.now(UTC)
    async with get_client() as client:
        ids = {}
        for name in DEPLOYMENTS:
            try:
                ids[name] = (await client.read_deployment_by_name(name)).id
            except ObjectNotFound:
                continue
        if not ids:
            return counts
        runs = await client.read_flow_runs(flow_run_filter=FlowRunFilter(
            deployment_id=FlowRunFilterDeploymentId(any_=list(ids.values())),
            state=FlowRunFilterState(type=FlowRunFilterStateType(
                any_=[StateType.RUNNING, StateType.PENDING, StateType.SCHEDULED]))))
        for run in runs:
            if run.state is None:
                continue
            if run.state.type in (StateType.RUNNING, StateType.PENDING):
                await client.set_flow_run_state(run.id, Crashed(message="its serve process was stopped"))
                counts["crashed"] += 1
            elif run.deployment_id == ids.get(DEPLOYMENTS[2]) and run.expected_start_time is not None \
                    and run.expected_start_time < now and run.state.name != "AwaitingConcurrencySlot":
                await client.set_flow_run_state(run.id, Cancelled(message="scheduled while serve was down"))
                counts["cancelled"] += 1
    return counts


def serve_all(repo: str = ".", interval_s: float | None = None,
              readapt_commands: tuple[str, ...] | None = None) -> None:
    """Clean up after an earlier ``serve`` of this project (:func:`_recover`), then serve the deployments."""
    import asyncio

    counts = asyncio.run(_recover())
    if any(counts.values()):
        print(f"serve: {counts['crashed']} runs of a stopped serve marked Crashed, {counts['cancelled']} late watch "
              "runs cancelled", flush=True)
    serve(*deployments(repo, interval_s=interval_s, readapt_commands=readapt_commands))


def main(repo: str = ".") -> None:
    serve_all(repo)


if __name__ == "__main__":
    main()
