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
from conftest import TINY_PROFILE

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


def _runs(api: str, name: str, project: Path) -> list[dict]:  # type: ignore[type-arg]
    """The flow runs of ``name`` for ``project``, oldest first."""
    body = {"flows": {"name": {"any_": [name]}}, "sort": "EXPECTED_START_TIME_ASC"}
    runs = httpx.post(f"{api}/flow_runs/filter", json=body, timeout=10).json()
    return [r for r in runs if r.get("parameters", {}).get("repo") == str(project)]


def _states(runs: list[dict]) -> list[str]:  # type: ignore[type-arg]
    return [r["state"]["type"] for r in runs]


def _serve(project: Path, env: dict[str, str]) -> subprocess.Popen:  # type: ignore[type-arg]
    script = (f"from flows import deploy; deploy.serve_all(repo={str(project)!r}, interval_s=2, "
              f"readapt_commands=('dvc repro adapt report',))")
    return subprocess.Popen([sys.executable, "-c", script], env=env, cwd=project, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def _set_weight(project: Path, weight: float) -> None:
    raw = yaml.safe_load((project / "params.yaml").read_text())
    raw["aircraft"]["updated_target"]["empty_weight_lbf"] = weight
    (project / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))


def _settled(api: str, project: Path) -> bool:
    return all(s in ("COMPLETED", "FAILED", "CANCELLED", "CRASHED") for s in _states(_runs(api, "readapt", project)))


@pytest.mark.system
def test_readapt_in_real_use_single_change_burst_and_restart(server, repo_root: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The real ``dvc repro adapt report`` on a tiny profile, served against a real server: one change gives one
    COMPLETED readapt run that rebuilds metrics/adapt.json; five changes in ten seconds give no FAILED run and
    leave the adapt stage up to date with the final params; a restart after downtime emits at most once."""
    import time

    from conftest import BIN, project_copy, run_cmd

    api, env = server
    project = project_copy(repo_root, tmp_path)
    raw = yaml.safe_load((project / "params.yaml").read_text())
    for section, values in TINY_PROFILE.items():
        raw[section] = {**raw[section], **values}
    (project / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    env = {**env, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "PILOT_WORKERS": "1"}
    run_cmd([str(BIN / "dvc"), "pull", "-q", "datasets.dvc"], project)
    built = subprocess.run([str(BIN / "dvc"), "repro"], cwd=project, env=env, capture_output=True, text=True,
                           timeout=900)
    assert built.returncode == 0, built.stdout[-2000:] + built.stderr[-2000:]
    metrics = project / "metrics" / "adapt.json"
    first_metrics = metrics.read_text()
    for name in (deploy.VARIABLE, deploy.STATE_VARIABLE, deploy.READAPTED):  # another test's project used them
        httpx.delete(f"{api}/variables/name/{name}", timeout=5)
    runner = _serve(project, env)
    try:
        _wait(lambda: httpx.get(f"{api}/variables/name/{deploy.VARIABLE}", timeout=5).status_code == 200, 90,
              "the watcher's first hash")
        # 1. one change: one readapt run, COMPLETED, metrics rebuilt
        changed_at = time.monotonic()
        _set_weight(project, 23000.0)
        _wait(lambda: "COMPLETED" in _states(_runs(api, "readapt", project)), 300, "the readapt run")
        single_s = time.monotonic() - changed_at
        assert _states(_runs(api, "readapt", project)) == ["COMPLETED"]
        assert metrics.read_text() != first_metrics
        # 2. a burst: five changes in ten seconds
        for weight in (23500.0, 24000.0, 24500.0, 25000.0, 25500.0):
            _set_weight(project, weight)
            time.sleep(2.0)
        _wait(lambda: len(_runs(api, "readapt", project)) > 1 and _settled(api, project), 600,
              "the burst's readapt runs")
        time.sleep(6.0)  # three more watch intervals: nothing new may start
        _wait(lambda: _settled(api, project), 300, "the last readapt run")
        burst = _states(_runs(api, "readapt", project))[1:]
        assert "FAILED" not in burst and "CRASHED" not in burst, burst
        status = subprocess.run([str(BIN / "dvc"), "status", "adapt"], cwd=project, env=env, capture_output=True,
                                text=True, timeout=120)
        assert "up to date" in status.stdout, status.stdout  # the outputs are those of the final params
        # 3. downtime: serving stops for several watch intervals, one change meanwhile, then a restart
        os.killpg(runner.pid, 9)
        runner.wait()
        before = len(_runs(api, "readapt", project))
        _set_weight(project, 26000.0)
        time.sleep(10.0)
        runner = _serve(project, env)
        try:
            _wait(lambda: len(_runs(api, "readapt", project)) > before and _settled(api, project), 300,
                  "the readapt after the restart")
        except AssertionError as exc:
            runs = _runs(api, "watch-parameters", project)
            raise AssertionError(f"{exc}; watch runs: {[(r['state']['type'], r['state']['name']) for r in runs[-8:]]}"
                                 f"; readapt: {_states(_runs(api, 'readapt', project))}") from None
        time.sleep(6.0)
        after = _states(_runs(api, "readapt", project))[before:]
        assert after == ["COMPLETED"], after
        watch = _states(_runs(api, "watch-parameters", project))
        print(f"single change: 1 readapt COMPLETED in {single_s:.0f} s; burst: {len(burst)} readapt runs {burst}; "
              f"restart: {len(after)} readapt {after}; watch runs {len(watch)}: "
              f"{ {s: watch.count(s) for s in set(watch)} }")
    finally:
        if runner.poll() is None:
            os.killpg(runner.pid, 9)
            runner.wait()


@pytest.mark.unit
def test_changed_keys_name_what_changed() -> None:
    before = {"aircraft": {"updated_target": {"empty_weight_lbf": 21526.0, "model": "f16"}}, "models": {"a": "1"}}
    after = {"aircraft": {"updated_target": {"empty_weight_lbf": 23000.0, "model": "f16"}}, "models": {"a": "2"}}
    assert deploy.changed_keys(before, after) == ["aircraft.updated_target.empty_weight_lbf", "models.a"]
    assert deploy.changed_keys(before, before) == []


@pytest.mark.integration
@pytest.mark.usefixtures("prefect_harness")
def test_retrain_waits_while_another_dvc_command_holds_the_project_lock(tmp_path: Path) -> None:
    """retrain and readapt take the same lock file around every dvc command: the second one waits."""
    import fcntl
    import threading

    lock = tmp_path / deploy.LOCK
    lock.parent.mkdir(parents=True)
    with lock.open("a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # a readapt run's `dvc repro` in progress
        done: list[list[str]] = []
        worker = threading.Thread(target=lambda: done.append(deploy.retrain_flow(str(tmp_path), ("true",))))
        worker.start()
        worker.join(timeout=8.0)
        assert worker.is_alive() and not done, "retrain ran its dvc command while the lock was held"
        fcntl.flock(handle, fcntl.LOCK_UN)
    worker.join(timeout=60.0)
    assert done == [[""]]
