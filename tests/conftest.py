"""Shared fixtures. Environment defaults keep JSBSim quiet and DVC/Prefect analytics off in every test."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

import pilotcore  # noqa: F401  (first: the portable math settings before numpy or torch load)

os.environ.setdefault("JSBSIM_DEBUG", "0")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")

REPO = Path(__file__).resolve().parents[1]

# The whole pipeline on budgets of seconds (the re-adaptation and reproducibility system tests).
TINY_PROFILE = {
    "sweep": {"grid": {"vt_fps": [700.0, 750.0], "h_ft": [15000.0]}, "maneuvers": ["split_s"], "chunks": 1},
    "bc": {"architecture": {"window": 20, "encoder_hidden": 16, "encoder_layers": 1, "decoder_hidden": 8,
                            "head_hidden": [16]}, "epochs": 2, "threads": 1},
    "cdagger": {"iterations": 1, "epochs_per_iteration": 1, "gain_candidates": [1.0], "max_train_windows": 500},
    "evaluate": {"off_grid_trims": 1, "perturbed_starts": 1},
    "tl": {"epochs": 5, "patience": 5, "scratch_epochs": 2, "scratch_patience": 2, "weight_sweep": [0.0]},
    "adapt": {"timesteps": 320, "eval_every": 160, "warmup_steps": 48, "critic_only_updates": 0,
              "net_arch": [32, 32], "buffer_size": 2000, "change_sweep": [0.0], "threads": 1,
              "maneuver_timesteps": {"split_s": 0, "chandelle": 0}},
}

BIN = Path(sys.executable).parent


def run_cmd(cmd: list[str], cwd: Path) -> str:
    """Run a command with the venv's bin (dvc, pilot) first on PATH; assert it succeeds; its stdout."""
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    assert done.returncode == 0, f"{cmd}: {done.stdout}\n{done.stderr}"
    return done.stdout


def project_copy(repo_root: Path, tmp_path: Path) -> Path:
    """The repo's tracked and unignored files in a fresh git repository (repo-local identity)."""
    work = tmp_path / "project"
    files = run_cmd(["git", "ls-files", "--cached", "--others", "--exclude-standard"], repo_root).split()
    for name in files:
        if (repo_root / name).is_file():
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(repo_root / name, work / name)
    run_cmd(["git", "init", "-q"], work)
    run_cmd(["git", "config", "user.email", "ci@pilotcore.local"], work)
    run_cmd(["git", "config", "user.name", "pilotcore ci"], work)
    run_cmd(["git", "add", "-A"], work)
    run_cmd(["git", "commit", "-qm", "copy"], work)
    return work


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def prefect_harness(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """One Prefect test server for the whole session (starting one costs seconds)."""
    os.environ.setdefault("PREFECT_HOME", str(tmp_path_factory.mktemp("prefect-home")))
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=60):
        yield


def kill_at_hold(command: list[str], point: str, n: int, marker: Path, seconds: float = 300.0,
                 **popen: Any) -> dict[str, Any]:
    """Run ``command`` until it holds at ``point`` (count ``n``: :mod:`pilotcore.hold`), then SIGKILL its process
    group; the hold's record (point, n reached, pid). The process stops at that exact place, so what it had
    saved is known; waiting for the marker is the only polling."""
    env = {**popen.pop("env", os.environ), "PILOTCORE_HOLD_AT": f"{point}:{n}", "PILOTCORE_HOLD_FILE": str(marker)}
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               start_new_session=True, **popen)
    deadline = time.monotonic() + seconds
    try:
        while not marker.exists():
            if process.poll() is not None:
                raise AssertionError(f"{command[:3]} ended before {point}:{n}: "
                                     f"{process.stderr.read().decode()[-2000:] if process.stderr else ''}")
            assert time.monotonic() < deadline, f"{point}:{n} not reached in {seconds:g} s"
            time.sleep(0.01)
    finally:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    assert process.returncode == -signal.SIGKILL
    record: dict[str, Any] = json.loads(marker.read_text())
    return record
