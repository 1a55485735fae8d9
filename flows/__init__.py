"""The pilotcore application: Prefect flows that sequence pilotcore functions, and the ``pilot`` CLI."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pilotcore import kernels
from pilotcore.errors import ConfigError, PilotcoreError

if TYPE_CHECKING:
    from prefect.task_runners import TaskRunner


class _ShortInputErrors(logging.Formatter):
    """Formats as ``inner`` does, minus the traceback of a :class:`PilotcoreError` (an input or output the
    user can fix, printed by the CLI as one line)."""

    def __init__(self, inner: logging.Formatter) -> None:
        super().__init__()
        self.inner = inner

    def format(self, record: logging.LogRecord) -> str:
        if record.exc_info and isinstance(record.exc_info[1], PilotcoreError):
            record = logging.makeLogRecord({**record.__dict__, "exc_info": None, "exc_text": None})
        return self.inner.format(record)


def quiet_input_error_tracebacks() -> None:
    """Console handlers (Prefect's, on the root logger) stop printing tracebacks of input errors; the log
    records keep them, so the Prefect API and UI still show where the error was raised."""
    for handler in logging.getLogger().handlers:
        if not isinstance(handler.formatter, _ShortInputErrors):
            handler.setFormatter(_ShortInputErrors(handler.formatter or logging.Formatter()))


def publish(key: str, report: Path, description: str) -> None:
    """A stage's results table (the markdown report it wrote) as a Prefect artifact under ``key``, so the runs of
    a stage can be compared in the UI; a missing report publishes nothing."""
    from prefect.artifacts import create_markdown_artifact

    if report.is_file():
        create_markdown_artifact(markdown=report.read_text() + "\n" + run_record(), key=key, description=description)


def publish_metrics(key: str, title: str, metrics: dict[str, Any], columns: tuple[str, ...], description: str) -> None:
    """A stage's metrics as a Prefect artifact under ``key``: ``title``, then :func:`metrics_table` of ``columns``
    and the run record."""
    from prefect.artifacts import create_markdown_artifact

    create_markdown_artifact(markdown=f"{title}\n\n{metrics_table(metrics, columns)}\n{run_record()}", key=key,
                             description=description)


def run_record() -> str:
    """One markdown line for a run's record: the math kernels and what this machine is (never written into a stage
    output, whose bytes must not depend on the machine)."""
    described = kernels.describe()
    env = ", ".join(f"{k}={v}" for k, v in described["env"].items()) or "the libraries' own choice"
    return (f"Run: {described['mode']} kernels ({env}); CPU {described['cpu']}, {described['cores']} cores, torch "
            f"kernels {described.get('torch_capability', '-')}, {described.get('torch_threads', '-')} torch threads.\n")


def metrics_table(metrics: dict[str, Any], columns: tuple[str, ...] = ("pqr_mse", "completed")) -> str:
    """Markdown: one row per maneuver and policy of a stage's metrics (the ``pilot eval`` fields)."""
    lines = ["| maneuver | policy | " + " | ".join(columns) + " |", "|---" * (len(columns) + 2) + "|"]
    for maneuver, policies in metrics.items():
        for policy, row in policies.items():
            if isinstance(row, dict) and all(c in row for c in columns):
                lines.append(f"| {maneuver} | {policy} | " + " | ".join(f"{row[c]:.4g}" if isinstance(row[c], float)
                                                                         else str(row[c]) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def _share_cores(workers: int) -> None:
    """Worker initializer: torch threads per process, so ``workers`` processes do not oversubscribe the cores
    (OpenMP threads that outnumber the cores slow down every small torch call)."""
    import torch

    threads = max(1, (os.cpu_count() or 1) // workers)
    os.environ["PILOT_TORCH_THREADS"] = str(threads)
    torch.set_num_threads(threads)


def maneuver_task_runner(tasks: int) -> TaskRunner[Any]:
    """Where a stage's per-maneuver tasks (at most ``tasks`` at once) run: one process each, at most one per
    core (maneuvers are independent, and a maneuver's rollouts and TD3 loop are single-threaded Python most of
    the time). ``PILOT_WORKERS`` sets the count; 1 runs them one after another in the flow's own process."""
    from prefect.task_runners import ProcessPoolTaskRunner, ThreadPoolTaskRunner

    text = os.environ.get("PILOT_WORKERS", "").strip()
    if text and not text.isdigit():
        raise ConfigError(f"PILOT_WORKERS: expected a whole number of processes, got '{text}'")
    workers = int(text) if text else min(tasks, os.cpu_count() or 1)
    if workers <= 1:
        return ThreadPoolTaskRunner(max_workers=1)
    return ProcessPoolTaskRunner(max_workers=workers, initializer=_share_cores, initargs=(workers,))
