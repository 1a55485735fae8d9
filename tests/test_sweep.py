"""The NDI sweep: tracking quality, the Parquet lake's contract, recordings, and the flow on threads and Dask."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from conftest import kill_at_hold
from typer.testing import CliRunner

from flows.cli import app
from flows.sweep import sweep_flow_for
from pilotcore.data.demos import Limits
from pilotcore.data.io import read_metadata
from pilotcore.maneuvers.reference import write_references
from pilotcore.record import read_entity_rows
from pilotcore.stages.project import GridConfig, load_params
from pilotcore.stages.sweep import ROLLOUT_COLUMNS

runner = CliRunner()


@pytest.fixture(scope="module")
def references(repo_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    project = load_params(repo_root / "params.yaml")
    out = tmp_path_factory.mktemp("references")
    write_references(sorted((repo_root / "datasets" / "demos").glob("*.parquet")), out, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    return out


def _run_flow(repo_root: Path, references: Path, out: Path, vt: tuple[float, ...]) -> dict[str, Any]:
    project = load_params(repo_root / "params.yaml")
    grid = GridConfig(vt_fps=vt, h_ft=(15000.0,))
    project = dataclasses.replace(project, sweep=dataclasses.replace(project.sweep, grid=grid, chunks=2))
    result: dict[str, Any] = sweep_flow_for(project)(references, out / "lake", out / "sweep.json", out / "sweep.md",
                                                     out / "sweep.rrd")
    return result


@pytest.fixture(scope="module")
def lake(prefect_harness: None, repo_root: Path, references: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep")
    _run_flow(repo_root, references, out, (150.0, 700.0, 750.0))
    return out


@pytest.mark.integration
def test_ndi_tracks_the_demos_far_better_than_the_paper_learned_policies(lake: Path) -> None:
    metrics = json.loads((lake / "sweep.json").read_text())
    for maneuver in ("split_s", "chandelle"):
        at_ref = metrics[maneuver]["at_750_15000"]
        assert at_ref["completed"]
        # Goal < 1e-3 rad^2/s^2 (paper's best learned: 0.0111 split-S, 0.00491 chandelle).
        assert at_ref["pqr_mse"] < 1e-3
        # Regression check: measured 1.24e-4 split-S, 6.94e-5 chandelle; ~1.6x headroom (closed loop, other CPUs).
        assert at_ref["pqr_mse"] < {"split_s": 2.0e-4, "chandelle": 1.2e-4}[maneuver]
        assert metrics[maneuver]["completed"] == 2


@pytest.mark.integration
def test_untrimmable_point_is_excluded_with_its_reason(lake: Path) -> None:
    metrics = json.loads((lake / "sweep.json").read_text())
    for maneuver in ("split_s", "chandelle"):
        (excluded,) = metrics[maneuver]["excluded"]
        assert excluded["rollout_id"] == f"{maneuver}-vt150-h15000"
        assert excluded["reason"].startswith("cannot trim")
        assert not (lake / "lake" / f"maneuver={maneuver}" / "vt=150").exists()


@pytest.mark.integration
def test_lake_schema_units_partitions_and_no_nan(lake: Path) -> None:
    frame = pl.scan_parquet(str(lake / "lake" / "**" / "*.parquet"), hive_partitioning=True).collect()
    assert set(frame["maneuver"].unique()) == {"split_s", "chandelle"}
    assert [c for c in frame.columns if c not in ("maneuver", "vt", "h")] == [*ROLLOUT_COLUMNS, "rollout_id"]
    floats = frame.select(list(ROLLOUT_COLUMNS))
    assert all(dtype == pl.Float64 for dtype in floats.dtypes)
    assert not any(floats[c].is_nan().any() or floats[c].is_null().any() for c in ROLLOUT_COLUMNS)
    assert (frame["lambda"] == 0.0).all()  # the expert flew every sample
    for path in (lake / "lake").glob("maneuver=*/vt=*/h=*/part-0.parquet"):
        meta = read_metadata(path)
        vt = float(path.parent.parent.name.split("=")[1])
        h = float(path.parent.name.split("=")[1])
        assert meta["trim"] == {"vt_fps": vt, "h_ft": h}
        assert meta["producer"] == "ndi" and meta["aircraft_params_hash"] == "a3e8c400f27446aa"
        assert meta["units"]["q_rps"] == "rad/s" and meta["params"]["ndi"]["kp_q_rps"] > 0
        first = pq.read_table(path).slice(0, 1).to_pylist()[0]
        assert first["vt_fps"] == pytest.approx(vt) and first["h_ft"] == pytest.approx(h, abs=1.0)


@pytest.mark.integration
def test_recording_has_every_rollout_with_its_samples(lake: Path) -> None:
    rows = read_entity_rows(lake / "sweep.rrd")
    frame = pl.scan_parquet(str(lake / "lake" / "**" / "*.parquet"), hive_partitioning=True).collect()
    for rollout_id, group in frame.group_by("rollout_id"):
        entity = f"/rollouts/{rollout_id[0]}"
        for leaf in ("aircraft", "pqr/p", "pqr/p_ref", "pqr/q", "controls/elevator_deg", "lambda"):
            assert rows[f"{entity}/{leaf}"] == group.height + (leaf != "aircraft"), (entity, leaf)  # + the style
        assert rows[f"{entity}/path"] == 1  # the whole path, one static line strip
        assert rows[f"{entity}/info"] == 1
    assert len({k.split("/")[2] for k in rows if k.startswith("/rollouts/")}) == 4


@pytest.mark.integration
def test_dask_run_gives_the_same_lake_as_threads(prefect_harness: None, repo_root: Path, references: Path,
                                                 tmp_path: Path, lake: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PILOTCORE_DASK_ADDRESS", "local")
    _run_flow(repo_root, references, tmp_path, (150.0, 700.0, 750.0))
    threads = sorted((lake / "lake").rglob("*.parquet"))
    dask = sorted((tmp_path / "lake").rglob("*.parquet"))
    assert [p.relative_to(lake / "lake") for p in threads] == [p.relative_to(tmp_path / "lake") for p in dask]
    for a, b in zip(threads, dask, strict=True):
        assert pq.read_table(a).equals(pq.read_table(b))
    assert os.environ["PILOTCORE_DASK_ADDRESS"] == "local"


@pytest.mark.integration
def test_eval_ndi_json(repo_root: Path, references: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["eval", "--policy", "ndi", "--aircraft", "source", "--maneuver", "chandelle",
                                 "--vt-fps", "750", "--h-ft", "15000", "--references", str(references),
                                 "--recordings", str(tmp_path), "--params", str(repo_root / "params.yaml"), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    keys = {"maneuver", "aircraft", "policy", "vt_fps", "h_ft", "p_mse", "q_mse", "r_mse", "pqr_mse", "completed",
            "terminated_reason", "duration_s", "recording"}
    assert keys <= out.keys()
    assert out["completed"] and out["pqr_mse"] < 1e-3  # the goal
    assert out["pqr_mse"] < 1.2e-4  # measured 6.94e-5; regression check (~1.7x headroom, closed loop)
    assert out["pqr_mse"] == pytest.approx(np.mean([out["p_mse"], out["q_mse"], out["r_mse"]]))
    assert Path(out["recording"]).exists() and "/rollouts/chandelle-vt750-h15000/pqr/q" in read_entity_rows(
        Path(out["recording"]))


@pytest.mark.unit
def test_eval_refuses_the_expert_on_a_black_box(repo_root: Path) -> None:
    result = runner.invoke(app, ["eval", "--policy", "ndi", "--aircraft", "target", "--maneuver", "split_s",
                                 "--vt-fps", "750", "--h-ft", "15000"])
    assert result.exit_code == 2
    assert "is a black box" in result.stderr


@pytest.mark.system
def test_kill_minus_nine_mid_sweep_then_resume_matches_uninterrupted(prefect_harness: None, repo_root: Path,
                                                                     references: Path, lake: Path,
                                                                     tmp_path: Path) -> None:
    """``pilot sweep`` killed with SIGKILL after its first chunk, run again: resumes, and the same lake."""
    import subprocess
    import sys

    import yaml
    from prefect.settings import PREFECT_API_URL

    params = yaml.safe_load((repo_root / "params.yaml").read_text())
    params["sweep"].update(grid={"vt_fps": [150.0, 700.0, 750.0], "h_ft": [15000.0]}, chunks=2)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    out, checkpoints = tmp_path / "out", tmp_path / ".checkpoints" / "sweep"
    command = [sys.executable, "-m", "flows.cli", "sweep", "--params", str(tmp_path / "params.yaml"),
               "--references", str(references), "--out", str(out / "lake"), "--metrics", str(out / "sweep.json"),
               "--report", str(out / "sweep.md"), "--recording", str(out / "sweep.rrd")]
    env = {**os.environ, "PREFECT_API_URL": str(PREFECT_API_URL.value())}
    held = kill_at_hold(command, "sweep-chunk", 1, tmp_path / "held.json", 180, cwd=tmp_path, env=env)
    assert held["n"] == 1
    assert not (out / "lake").exists(), "a lake was visible before the sweep finished"
    kept = sorted(checkpoints.glob("*.npz"))
    assert len(kept) == 1  # held right after the first chunk was saved: exactly one to resume from
    finished = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr[-2000:]
    assert f"resuming, {len(kept)} of 4 chunks already flown" in finished.stdout + finished.stderr
    assert not checkpoints.exists()
    expected = sorted(p.relative_to(lake / "lake") for p in (lake / "lake").rglob("*.parquet"))
    assert sorted(p.relative_to(out / "lake") for p in (out / "lake").rglob("*.parquet")) == expected
    for name in expected:  # byte-identical files (same checksums), not only equal tables
        assert (lake / "lake" / name).read_bytes() == (out / "lake" / name).read_bytes(), name
