"""Deployments against a real Prefect server on loopback: a parameter change is seen by the watcher, which
emits the event that triggers the re-adaptation deployment, whose run completes."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import yaml

from flows import deploy


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(predicate, seconds: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.5)
    raise AssertionError(f"timed out after {seconds:g} s waiting for {what}")


def test_watch_hash_follows_the_aircraft_section_and_the_models(repo_root: Path, tmp_path: Path) -> None:
    shutil.copy(repo_root / "params.yaml", tmp_path / "params.yaml")
    first = deploy.watch_hash(tmp_path)
    raw = yaml.safe_load((tmp_path / "params.yaml").read_text())
    raw["bc"]["epochs"] = 3  # not watched: re-adaptation does not depend on it
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    assert deploy.watch_hash(tmp_path) == first
    raw["aircraft"]["updated_target"]["empty_weight_lbf"] = 22000.0
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    second = deploy.watch_hash(tmp_path)
    assert second != first
    (tmp_path / "models" / "tl" / "split_s").mkdir(parents=True)
    (tmp_path / "models" / "tl" / "split_s" / "card.json").write_text('{"weights_sha256": "abc"}')
    assert deploy.watch_hash(tmp_path) != second


def test_parameter_change_triggers_readapt_on_a_real_server(repo_root: Path, tmp_path: Path) -> None:
    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    env = {**os.environ, "PREFECT_HOME": str(tmp_path / "prefect-home"), "PREFECT_API_URL": api,
           "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "PREFECT_UI_ENABLED": "false"}
    project = tmp_path / "project"
    project.mkdir()
    shutil.copy(repo_root / "params.yaml", project / "params.yaml")
    server = subprocess.Popen([sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1",
                               "--port", str(port)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    marker = project / "readapted.txt"
    script = (f"from flows import deploy; from prefect import serve; serve(*deploy.deployments("
              f"repo={str(project)!r}, interval_s=2, readapt_commands=({sys.executable!r} + ' -c \"import pathlib; "
              f"pathlib.Path(\\'readapted.txt\\').write_text(\\'done\\')\"',)))")
    runner = None
    try:
        def healthy() -> bool:
            try:
                return httpx.get(f"{api}/health", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        _wait(healthy, 90, "the Prefect server")
        runner = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=repo_root,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)

        def variable_set() -> bool:
            r = httpx.get(f"{api}/variables/name/{deploy.VARIABLE}", timeout=5)
            return r.status_code == 200
        _wait(variable_set, 90, "the watcher's first hash")
        raw = yaml.safe_load((project / "params.yaml").read_text())
        raw["aircraft"]["updated_target"]["empty_weight_lbf"] = 23000.0
        (project / "params.yaml").write_text(yaml.safe_dump(raw))
        _wait(marker.exists, 120, "the readapt-on-change run")
        assert marker.read_text() == "done"

        def readapt_completed() -> bool:
            runs = httpx.post(f"{api}/flow_runs/filter", json={"flow_runs": {"state": {"type": {"any_": [
                "COMPLETED"]}}}}, timeout=5).json()
            return any(r["name"] and r.get("parameters", {}).get("changed_hash") == deploy.watch_hash(project)
                       for r in runs)
        _wait(readapt_completed, 60, "a COMPLETED readapt run carrying the new hash")
    finally:
        for process in (runner, server):
            if process is not None and process.poll() is None:
                os.killpg(process.pid, 9)
                process.wait()
