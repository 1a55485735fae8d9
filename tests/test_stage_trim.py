"""The ``trim`` stage through real DVC: outputs, metadata, and re-running only when its inputs change."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import yaml

from pilotcore.data.io import read_metadata

BIN = Path(sys.executable).parent


def _run(cmd: list[str], cwd: Path) -> str:
    # The venv's bin (dvc, pilot) first: dvc.yaml runs `pilot`.
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    assert done.returncode == 0, f"{cmd}: {done.stdout}\n{done.stderr}"
    return done.stdout


def _project_copy(repo_root: Path, tmp_path: Path) -> Path:
    work = tmp_path / "project"
    files = _run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], repo_root).split()
    for name in files:
        if (repo_root / name).is_file():
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(repo_root / name, work / name)
    _run(["git", "init", "-q"], work)
    _run(["git", "config", "user.email", "ci@pilotcore.local"], work)
    _run(["git", "config", "user.name", "pilotcore ci"], work)
    _run(["git", "add", "-A"], work)
    _run(["git", "commit", "-qm", "copy"], work)
    return work


def test_fresh_clone_pulls_the_demonstrations_offline(repo_root: Path, tmp_path: Path) -> None:
    """The folder remote shipped in infra/ gives a clone exactly the demos datasets.dvc names."""
    dvc = str(BIN / "dvc")
    work = _project_copy(repo_root, tmp_path)
    assert not (work / "datasets" / "demos").exists()
    _run([dvc, "pull", "-q", "datasets.dvc"], work)
    assert len(list((work / "datasets" / "demos").glob("*.parquet"))) == 6
    assert "up to date" in _run([dvc, "status", "datasets.dvc"], work).lower()
    _run([dvc, "repro", "references"], work)
    assert len(list((work / "data" / "references").glob("*.parquet"))) == 6


def test_dvc_repro_trim_stage(repo_root: Path, tmp_path: Path) -> None:
    dvc = str(BIN / "dvc")
    work = _project_copy(repo_root, tmp_path)
    _run([dvc, "repro", "trim"], work)
    table = pl.read_parquet(work / "data/trim/source.parquet")
    params = yaml.safe_load((work / "params.yaml").read_text())
    grid = params["sweep"]["grid"]
    assert table.height == len(grid["vt_fps"]) * len(grid["h_ft"])
    assert table["converged"].all()
    meta = read_metadata(work / "data/trim/source.parquet")
    assert meta["grid"] == grid and meta["aircraft_params_hash"] == "a3e8c400f27446aa"
    assert "up to date" in _run([dvc, "status", "trim"], work).lower()

    grid["vt_fps"] = [*grid["vt_fps"], 850.0]
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = _run([dvc, "status", "trim"], work)
    assert "sweep.grid" in status and "modified" in status
    _run([dvc, "repro", "trim"], work)
    assert pl.read_parquet(work / "data/trim/source.parquet").height == table.height + len(grid["h_ft"])
