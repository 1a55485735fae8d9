"""Per-maneuver worker processes (``flows.maneuver_task_runner``, used by the tl and adapt flows): separate
processes that share the cores, results and input errors back in the flow, and the ``PILOT_WORKERS`` switch.

That the parallel stages write what the one-process stages wrote is measured on the pipeline itself (README,
"Orchestration": weights and metrics identical, wall times aside)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from prefect import flow, task

from flows import maneuver_task_runner
from pilotcore.errors import ConfigError


@task
def where(maneuver: str) -> tuple[str, int, int, str]:
    return maneuver, os.getpid(), torch.get_num_threads(), os.environ.get("PILOT_TORCH_THREADS", "")


@task
def refuse(maneuver: str) -> None:
    raise ConfigError(f"adapt.{maneuver}: a bad value")


def _fan_out(job, maneuvers: tuple[str, ...]):  # type: ignore[no-untyped-def]
    @flow(task_runner=maneuver_task_runner(len(maneuvers)))
    def fan_out() -> list[object]:
        futures = [job.submit(m) for m in maneuvers]
        return [f.result() for f in futures]

    return fan_out()


@pytest.mark.integration
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: the tasks run in the flow's process")
def test_maneuvers_run_in_two_processes_that_share_the_cores(prefect_harness, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.delenv("PILOT_WORKERS", raising=False)
    rows = _fan_out(where, ("split_s", "chandelle"))
    assert [r[0] for r in rows] == ["split_s", "chandelle"]
    pids = {r[1] for r in rows}
    assert os.getpid() not in pids and len(pids) == 2, rows
    share = (os.cpu_count() or 1) // 2
    assert all(r[2] == share and r[3] == str(share) for r in rows), rows


@pytest.mark.integration
def test_one_worker_runs_the_tasks_in_the_flows_process(prefect_harness, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("PILOT_WORKERS", "1")
    rows = _fan_out(where, ("split_s", "chandelle"))
    assert {r[1] for r in rows} == {os.getpid()}


@pytest.mark.integration
def test_an_input_error_in_a_worker_reaches_the_flow_as_itself(prefect_harness, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.delenv("PILOT_WORKERS", raising=False)
    with pytest.raises(ConfigError, match=r"adapt\.split_s: a bad value"):
        _fan_out(refuse, ("split_s", "chandelle"))


@pytest.mark.unit
def test_a_bad_worker_count_is_one_clear_error(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("PILOT_WORKERS", "two")
    with pytest.raises(ConfigError, match="PILOT_WORKERS: expected a whole number of processes, got 'two'"):
        maneuver_task_runner(2)


@pytest.mark.system
def test_a_bad_worker_count_stops_a_stage_command_in_one_line(repo_root: Path, tmp_path: Path) -> None:
    for maneuver in ("split_s", "chandelle"):  # past the command's input check; nothing here could be flown
        (tmp_path / "tl" / maneuver).mkdir(parents=True)
        (tmp_path / "tl" / maneuver / "card.json").write_text("{}")
    pilot = Path(sys.executable).with_name("pilot")
    run = subprocess.run([str(pilot), "adapt", "--params", str(repo_root / "params.yaml"), "--tl-models",
                          str(tmp_path / "tl"), "--references", str(tmp_path / "references"), "--models",
                          str(tmp_path / "models"), "--metrics", str(tmp_path / "adapt.json"), "--recording",
                          str(tmp_path / "adapt.rrd"), "--reports", str(tmp_path / "reports"), "--plots",
                          str(tmp_path / "plots")], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PILOT_WORKERS": "two"})
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines() == [
        "error: PILOT_WORKERS: expected a whole number of processes, got 'two'"], run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tl"], "the refused stage wrote something"
