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
import pyarrow.parquet as pq
import pytest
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


@pytest.mark.unit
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


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """A real ``prefect server start`` on a free loopback port for this module; yields (api url, env)."""
    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    env = {**os.environ, "PREFECT_HOME": str(tmp_path_factory.mktemp("prefect-home")), "PREFECT_API_URL": api,
           "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "PREFECT_UI_ENABLED": "false"}
    process = subprocess.Popen([sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1",
                                "--port", str(port)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    try:
        def healthy() -> bool:
            try:
                return httpx.get(f"{api}/health", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        _wait(healthy, 90, "the Prefect server")
        yield api, env
    finally:
        os.killpg(process.pid, 9)
        process.wait()


def _completed_runs(api: str) -> list[dict]:  # type: ignore[type-arg]
    body = {"flow_runs": {"state": {"type": {"any_": ["COMPLETED"]}}}}
    return list(httpx.post(f"{api}/flow_runs/filter", json=body, timeout=5).json())


@pytest.mark.system
def test_parameter_change_triggers_readapt_on_a_real_server(server, repo_root: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    api, env = server
    project = tmp_path / "project"
    project.mkdir()
    shutil.copy(repo_root / "params.yaml", project / "params.yaml")
    marker = project / "readapted.txt"
    script = (f"from flows import deploy; from prefect import serve; serve(*deploy.deployments("
              f"repo={str(project)!r}, interval_s=2, readapt_commands=({sys.executable!r} + ' -c \"import pathlib; "
              f"pathlib.Path(\\'readapted.txt\\').write_text(\\'done\\')\"',)))")
    runner = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=repo_root,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        def variable_set() -> bool:
            return httpx.get(f"{api}/variables/name/{deploy.VARIABLE}", timeout=5).status_code == 200

        _wait(variable_set, 90, "the watcher's first hash")
        raw = yaml.safe_load((project / "params.yaml").read_text())
        raw["aircraft"]["updated_target"]["empty_weight_lbf"] = 23000.0
        (project / "params.yaml").write_text(yaml.safe_dump(raw))
        _wait(marker.exists, 120, "the readapt-on-change run")
        assert marker.read_text() == "done"

        def readapt_completed() -> bool:
            return any(r.get("parameters", {}).get("changed_hash") == deploy.watch_hash(project)
                       for r in _completed_runs(api))

        _wait(readapt_completed, 60, "a COMPLETED readapt run carrying the new hash")
    finally:
        if runner.poll() is None:
            os.killpg(runner.pid, 9)
            runner.wait()


@pytest.mark.system
def test_sweep_on_a_dask_cluster_against_the_real_server(server, repo_root: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """`pilot sweep` on a 2-worker Dask LocalCluster, reporting to the real server, writes the same lake as on
    threads, and the server holds its COMPLETED flow run."""
    from pilotcore.data.demos import Limits
    from pilotcore.maneuvers.reference import write_references
    from pilotcore.stages.project import load_params

    api, env = server
    raw = yaml.safe_load((repo_root / "params.yaml").read_text())
    raw["sweep"].update({"grid": {"vt_fps": [700.0, 750.0], "h_ft": [15000.0]}, "maneuvers": ["chandelle"],
                         "chunks": 2})
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    project = load_params(tmp_path / "params.yaml")
    refs = tmp_path / "references"
    write_references(sorted((repo_root / "datasets" / "demos").glob("chandelle*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    lakes = {}
    for runner_kind in ("threads", "local"):
        out = tmp_path / runner_kind
        run_env = {k: v for k, v in env.items() if k != "PILOTCORE_DASK_ADDRESS"}
        if runner_kind == "local":
            run_env["PILOTCORE_DASK_ADDRESS"] = "local"
        done = subprocess.run([sys.executable, "-m", "flows.cli", "sweep", "--params", str(tmp_path / "params.yaml"),
                               "--references", str(refs), "--out", str(out / "lake"), "--metrics",
                               str(out / "m.json"), "--report", str(out / "r.md"), "--recording", str(out / "s.rrd")],
                              env=run_env, cwd=repo_root, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        lakes[runner_kind] = {p.relative_to(out / "lake"): pq.read_table(p) for p in (out / "lake").rglob("*.parquet")}
    assert lakes["threads"] and lakes["threads"].keys() == lakes["local"].keys()
    for key, table in lakes["threads"].items():
        assert table.equals(lakes["local"][key]), key
    sweeps = [r for r in _completed_runs(api) if str(tmp_path) in str(r.get("parameters", {}).get("out_dir", ""))]
    assert len(sweeps) == 2  # both runs reported to this server
