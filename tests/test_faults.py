"""Faults of the machine, not of the input: two pipelines at once, a full disk, an unwritable output folder,
and a rollout whose numbers blow up. Each must end in one clear line, with inputs untouched and nothing
half-written left under a final name. (The kill -9 tests live beside each stage: test_sweep, test_bc,
test_cdagger, test_residual.)"""

from __future__ import annotations

import hashlib
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from conftest import BIN, project_copy

from pilotcore import maneuvers
from pilotcore.aircraft.source import SourceAircraft
from pilotcore.aircraft.trim import trim
from pilotcore.data.demos import Limits
from pilotcore.data.schema import N_OBSERVATION_COLUMNS
from pilotcore.evaluate.rollout import NDIPolicy, fly_reference
from pilotcore.maneuvers.reference import load_reference, reference_path, write_references
from pilotcore.stages import sweep
from pilotcore.stages.project import load_params, source_params

FILE_LIMIT_BYTES = 20_000
"""RLIMIT_FSIZE for the "disk full" runs: every Parquet file the stages write is larger."""


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _env() -> dict[str, str]:
    return {**os.environ, "DVC_NO_ANALYTICS": "1", "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}


def _small_disk() -> None:
    """A file-size limit (works for root too, unlike a read-only chmod): writes past it fail with EFBIG."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_LIMIT_BYTES, FILE_LIMIT_BYTES))


def _one_line_refusal(done: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert done.returncode == 2, done.stderr[-2000:]
    lines = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, done.stderr[-2000:]
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.mark.system
def test_two_dvc_repro_at_once_the_second_is_refused_and_the_first_finishes(repo_root: Path, tmp_path: Path) -> None:
    """DVC locks per output while a stage runs: a second ``dvc repro`` that needs a stage being run is refused
    in one line and changes nothing; the first finishes and records its stage."""
    work = project_copy(repo_root, tmp_path)
    started, release = tmp_path / "started", tmp_path / "release"
    stages = yaml.safe_load((work / "dvc.yaml").read_text())
    stages["stages"]["hold"] = {  # a stage that holds its output until the test lets it go
        "cmd": f"touch {started} && while [ ! -e {release} ]; do sleep 0.05; done && echo held > held.txt",
        "outs": ["held.txt"]}
    (work / "dvc.yaml").write_text(yaml.safe_dump(stages, sort_keys=False))
    lock_before = (work / "dvc.lock").read_bytes()
    first = subprocess.Popen([str(BIN / "dvc"), "repro", "hold"], cwd=work, env=_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not started.exists():
        assert first.poll() is None and time.monotonic() < deadline, "the first dvc repro never started its stage"
        time.sleep(0.05)
    try:
        second = subprocess.run([str(BIN / "dvc"), "repro", "hold"], cwd=work, env=_env(), capture_output=True,
                                text=True, timeout=120)
    finally:
        release.touch()  # never leave the first run waiting, whatever happened to the second
    assert second.returncode != 0
    errors = [line for line in second.stderr.splitlines() if line.startswith("ERROR")]
    assert len(errors) == 1 and "is busy, it is being blocked by" in errors[0], second.stderr
    assert "Traceback" not in second.stderr
    assert (work / "dvc.lock").read_bytes() == lock_before, "the refused run changed dvc.lock"
    _, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    assert (work / "held.txt").read_text() == "held\n"
    assert "hold" in yaml.safe_load((work / "dvc.lock").read_text())["stages"]


@pytest.mark.system
def test_full_disk_while_writing_references_is_one_line_and_inputs_are_untouched(repo_root: Path,
                                                                                   tmp_path: Path) -> None:
    demos = repo_root / "datasets" / "demos"
    before = _digest(demos)
    out = tmp_path / "references"
    done = subprocess.run([str(BIN / "pilot"), "references", "--params", str(repo_root / "params.yaml"), "--demos",
                           str(demos), "--out", str(out)], env=_env(), capture_output=True, text=True,
                          preexec_fn=_small_disk, timeout=300)
    _one_line_refusal(done, "could not be written (File too large)", str(out))
    assert _digest(demos) == before
    assert not out.exists() or not list(out.iterdir()), "a partial file was left in the output folder"


@pytest.mark.system
@pytest.mark.usefixtures("prefect_harness")
def test_full_disk_while_writing_the_lake_leaves_no_lake_and_no_staging(repo_root: Path, tmp_path: Path) -> None:
    """The sweep flies under a Prefect flow; the lake write fails: one line, no lake, no ``.tmp-*`` staging."""
    from prefect.settings import PREFECT_API_URL

    project = load_params(repo_root / "params.yaml")
    refs = tmp_path / "references"
    write_references(sorted((repo_root / "datasets" / "demos").glob("split_s*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    params = yaml.safe_load((repo_root / "params.yaml").read_text())
    params["sweep"].update(grid={"vt_fps": [750.0], "h_ft": [15000.0]}, chunks=1, maneuvers=["split_s"])
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    before = _digest(refs)
    done = subprocess.run([sys.executable, "-m", "flows.cli", "sweep", "--params", str(tmp_path / "params.yaml"),
                           "--references", str(refs), "--out", str(tmp_path / "lake"), "--metrics",
                           str(tmp_path / "sweep.json"), "--report", str(tmp_path / "sweep.md"), "--recording",
                           str(tmp_path / "sweep.rrd")],
                          cwd=tmp_path, env={**_env(), "PREFECT_API_URL": str(PREFECT_API_URL.value())},
                          capture_output=True, text=True, preexec_fn=_small_disk, timeout=300)
    _one_line_refusal(done, "could not be written (File too large)")
    assert _digest(refs) == before
    assert not (tmp_path / "lake").exists() and not (tmp_path / "sweep.json").exists()
    assert not list(tmp_path.glob(".tmp-*")), "the lake's staging folder was left behind"


@pytest.mark.system
def test_unwritable_output_folder_is_one_line(repo_root: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the output folder should be")
    done = subprocess.run([str(BIN / "pilot"), "trim-grid", "--params", str(repo_root / "params.yaml"), "--out",
                           str(blocker / "trim.parquet"), "--metrics", str(tmp_path / "trim.json")],
                          env=_env(), capture_output=True, text=True, timeout=300)
    _one_line_refusal(done, str(blocker / "trim.parquet"), f"({blocker} is a file, not a folder)")
    assert blocker.read_text().startswith("a file") and not (tmp_path / "trim.json").exists()
    if os.geteuid() != 0:  # root writes through permission bits; the case above covers it
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        done = subprocess.run([str(BIN / "pilot"), "trim-grid", "--params", str(repo_root / "params.yaml"),
                               "--out", str(locked / "trim.parquet"), "--metrics", str(tmp_path / "t.json")],
                              env=_env(), capture_output=True, text=True, timeout=300)
        _one_line_refusal(done, "Permission denied")


class _Blowup:
    """The NDI, except that aircraft 0 gets NaN commands from ``at_s`` on: a controller (or a model) that
    produced NaN mid-flight while the rest of the batch flies on."""

    def __init__(self, ndi: NDIPolicy, at_s: float) -> None:
        self.ndi, self.at_s, self.t = ndi, at_s, 0.0

    def reset(self, aircraft):  # type: ignore[no-untyped-def]
        self.t = 0.0
        self.ndi.reset(aircraft)

    def __call__(self, aircraft, omega_ref, omega_dot_ref, throttle_ref, dt_s):  # type: ignore[no-untyped-def]
        commands, lam = self.ndi(aircraft, omega_ref, omega_dot_ref, throttle_ref, dt_s)
        self.t += dt_s
        if self.t >= self.at_s:
            commands = commands.copy()
            commands[0] = np.nan
        return commands, lam


@pytest.mark.integration
def test_nan_mid_rollout_is_terminated_with_its_reason_and_never_enters_the_lake(repo_root: Path,
                                                                                  tmp_path: Path) -> None:
    project = load_params(repo_root / "params.yaml")
    refs = tmp_path / "references"
    write_references(sorted((repo_root / "datasets" / "demos").glob("split_s*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    reference = load_reference(reference_path(refs, project.sweep.demo_trim, "split_s"))
    params = source_params(project)
    aircraft = SourceAircraft(params, project.sim.dt_s)
    aircraft.reset(trim(params, np.array([700.0, 750.0]), np.array([15000.0, 15000.0])))

    rollouts = fly_reference(aircraft, _Blowup(NDIPolicy(project.ndi), 2.0), reference, maneuvers.get("split_s"),
                             project.evaluate, ["blowup", "fine"])
    blown, fine = rollouts
    assert not blown.completed and blown.terminated_reason, blown
    assert "finite" in blown.terminated_reason or "departed" in blown.terminated_reason, blown.terminated_reason
    assert np.isfinite(blown.table[:, :N_OBSERVATION_COLUMNS]).all(), "a NaN row was kept in the rollout table"
    assert blown.duration_s < 2.1  # measured 1.95 s (NaN commands from 2.0 s on); regression check
    assert fine.completed, fine.completion_reasons
    sweep.write(project, sweep.SweepResult({"split_s": rollouts}, sweep.reference_demos(
        project, sweep.SweepInputs(refs), ["split_s"])),
        sweep.SweepOutputs(tmp_path / "lake", tmp_path / "m.json", tmp_path / "r.md", tmp_path / "s.rrd"))
    written = [pq.read_table(p) for p in (tmp_path / "lake").rglob("*.parquet")]
    assert {t.column("rollout_id")[0].as_py() for t in written} == {"fine"}
    for table in written:
        assert all(np.isfinite(table.column(c).to_numpy()).all() for c in table.column_names if c != "rollout_id")
