"""The ``trim`` stage through real DVC: outputs, metadata, and re-running only when its inputs change."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest
import yaml
from conftest import BIN, project_copy, run_cmd

from pilotcore.data.io import read_metadata

pytestmark = pytest.mark.system


def test_fresh_clone_pulls_the_demonstrations_offline(repo_root: Path, tmp_path: Path) -> None:
    """The folder remote shipped in infra/ gives a clone exactly the demos datasets.dvc names."""
    dvc = str(BIN / "dvc")
    work = project_copy(repo_root, tmp_path)
    assert not (work / "datasets" / "demos").exists()
    run_cmd([dvc, "pull", "-q", "datasets.dvc"], work)
    assert len(list((work / "datasets" / "demos").glob("*.parquet"))) == 6
    assert "up to date" in run_cmd([dvc, "status", "datasets.dvc"], work).lower()
    run_cmd([dvc, "repro", "references"], work)
    assert len(list((work / "data" / "references").glob("*.parquet"))) == 6


def test_dvc_repro_trim_stage(repo_root: Path, tmp_path: Path) -> None:
    dvc = str(BIN / "dvc")
    work = project_copy(repo_root, tmp_path)
    run_cmd([dvc, "repro", "trim"], work)
    table = pl.read_parquet(work / "data/trim/source.parquet")
    params = yaml.safe_load((work / "params.yaml").read_text())
    grid = params["sweep"]["grid"]
    assert table.height == len(grid["vt_fps"]) * len(grid["h_ft"])
    assert table["converged"].all()
    meta = read_metadata(work / "data/trim/source.parquet")
    assert meta["grid"] == grid and meta["aircraft_params_hash"] == "a3e8c400f27446aa"
    assert "up to date" in run_cmd([dvc, "status", "trim"], work).lower()

    grid["vt_fps"] = sorted([*grid["vt_fps"], 825.0])  # grid values must increase
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = run_cmd([dvc, "status", "trim"], work)
    assert "sweep.grid" in status and "modified" in status
    run_cmd([dvc, "repro", "trim"], work)
    assert pl.read_parquet(work / "data/trim/source.parquet").height == table.height + len(grid["h_ft"])
