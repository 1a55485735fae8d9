"""The ``pilot`` command: its documented JSON shapes (docs/cli.md), one-line errors, nothing half-written, and a
``pilot --help`` that lists every command without importing the modules that run them."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import typer
from typer.testing import CliRunner

from flows.cli import COMMAND_MODULES, GROUP_MODULES, app, command_index
from pilotcore.data.io import read_metadata
from pilotcore.data.schema import OBSERVATION_COLUMNS

BIN = Path(sys.executable).parent

runner = CliRunner()
TRIM_KEYS = {"converged", "throttle", "elevator_deg", "aileron_deg", "rudder_deg", "alpha_rad", "beta_rad",
             "phi_rad", "theta_rad", "p_rps", "q_rps", "r_rps", "residual"}


def _json(args: list[str]) -> dict:
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.mark.unit
def test_trim_json_shape_and_values(repo_root: Path) -> None:
    out = _json(["trim", "--vt-fps", "502", "--h-ft", "0", "--xcg", "0.3", "--turn-rate-rps", "0.3",
                 "--params", str(repo_root / "params.yaml"), "--json"])
    assert out.keys() >= TRIM_KEYS
    assert out["converged"] is True
    assert out["throttle"] == pytest.approx(0.8499, abs=5e-5)
    assert out["phi_rad"] == pytest.approx(1.367, abs=5e-4)


@pytest.mark.unit
def test_trim_that_cannot_be_trimmed_exits_nonzero(repo_root: Path) -> None:
    result = runner.invoke(app, ["trim", "--vt-fps", "100", "--h-ft", "0", "--json",
                                 "--params", str(repo_root / "params.yaml")])
    assert result.exit_code == 1
    assert json.loads(result.stdout)["converged"] is False
    assert "below the stall speed" in result.stderr


def _controls(path: Path, t: np.ndarray, **overrides: np.ndarray) -> Path:
    columns = {"t_s": t, "throttle": np.full(t.size, 0.25), "elevator_deg": np.full(t.size, -1.0),
               "aileron_deg": np.zeros(t.size), "rudder_deg": np.zeros(t.size)}
    columns.update(overrides)
    pq.write_table(pa.table(columns), path)
    return path


@pytest.mark.data
def test_sim_writes_the_18_column_table_deterministically(tmp_path: Path, repo_root: Path) -> None:
    t = np.arange(0.0, 3.0, 0.05)
    inputs = _controls(tmp_path / "controls.parquet", t, aileron_deg=np.where(t < 1.0, 3.0, 0.0))
    outs = []
    for name in ("a.parquet", "b.parquet"):
        summary = _json(["sim", "--vt-fps", "700", "--h-ft", "15000", "--inputs", str(inputs),
                         "--out", str(tmp_path / name), "--params", str(repo_root / "params.yaml"), "--json"])
        assert summary["rows"] == t.size
        outs.append((tmp_path / name).read_bytes())
    assert outs[0] == outs[1]  # byte for byte
    frame = pl.scan_parquet(tmp_path / "a.parquet").collect()
    assert tuple(frame.columns) == OBSERVATION_COLUMNS
    assert all(dtype == pl.Float64 for dtype in frame.dtypes)
    np.testing.assert_array_equal(frame["t_s"].to_numpy(), t)
    assert frame["phi_rad"][-1] < -0.05  # positive aileron rolls left in the book's convention (Cl_da < 0)
    meta = read_metadata(tmp_path / "a.parquet")
    assert meta["aircraft_params_hash"] == "a3e8c400f27446aa" and meta["producer"] == "pilot sim"


@pytest.mark.data
@pytest.mark.parametrize(
    ("problem", "message"),
    [
        ("missing", "no such file"),
        ("nan", "column elevator_deg row 3: value nan is not finite"),
        ("time", "column t_s row 2: times must increase strictly"),
        ("column", "missing column(s) rudder_deg"),
        ("throttle", "column throttle row 0: 1.5 is outside [0, 1]"),
        ("repeated", "column throttle: name repeated at positions 2 and 3"),
    ],
)
def test_sim_refuses_bad_inputs_and_writes_nothing(tmp_path: Path, problem: str, message: str) -> None:
    t = np.arange(0.0, 1.0, 0.1)
    inputs = tmp_path / "controls.parquet"
    if problem == "nan":
        elevator = np.full(t.size, -1.0)
        elevator[3] = np.nan
        _controls(inputs, t, elevator_deg=elevator)
    elif problem == "time":
        bad = t.copy()
        bad[2] = bad[1]
        _controls(inputs, bad)
    elif problem == "column":
        pq.write_table(pa.table({"t_s": t, "throttle": t * 0, "elevator_deg": t * 0, "aileron_deg": t * 0}), inputs)
    elif problem == "throttle":
        _controls(inputs, t, throttle=np.full(t.size, 1.5))
    elif problem == "repeated":
        inputs = tmp_path / "controls.csv"
        rows = "\n".join(f"{v:.1f},0.5,0.5,0,0,0" for v in t)
        inputs.write_text(f"t_s,throttle,throttle,elevator_deg,aileron_deg,rudder_deg\n{rows}\n")
    out = tmp_path / "states.parquet"
    result = runner.invoke(app, ["sim", "--vt-fps", "700", "--h-ft", "15000", "--inputs", str(inputs),
                                 "--out", str(out)])
    assert result.exit_code == 2
    assert message in result.stderr
    assert result.stderr.count("\n") == 1
    assert not out.exists() and not list(tmp_path.glob(".tmp-*"))


@pytest.mark.unit
def test_unknown_aircraft_is_refused() -> None:
    result = runner.invoke(app, ["trim", "--vt-fps", "600", "--h-ft", "1000", "--aircraft", "f-16"])
    assert result.exit_code == 2
    assert "unknown aircraft 'f-16'" in result.stderr


@pytest.mark.integration
def test_bench_sim_json_shape(repo_root: Path) -> None:
    """A smoke run of the benchmark on tiny budgets: shape and internal consistency, not speed."""
    out = _json(["bench", "sim", "--sizes", "1,64", "--min-seconds", "0.02", "--json",
                 "--params", str(repo_root / "params.yaml")])
    assert [row["n"] for row in out["source"]] == [1, 64]
    assert all(row["aircraft_steps_per_s"] > 0 and row["peak_rss_mb"] > 0 for row in out["source"])
    assert out["jsbsim"][0]["model"] == "f16" and out["jsbsim"][0]["aircraft_steps_per_s"] > 0
    best = max(row["aircraft_steps_per_s"] for row in out["source"])
    assert out["best_ratio_vs_jsbsim"] == pytest.approx(best / out["jsbsim"][0]["aircraft_steps_per_s"])
    assert out["process_start"]["second_process_s"] > 0
    assert [row["n"] for row in out["jsbsim_interface"]] == [1, 16]
    assert all(row["aircraft_steps_per_s"] > 0 for row in out["jsbsim_interface"])


@pytest.mark.unit
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["trim", "--vt-fps", "-5", "--h-ft", "0"], "vt_fps: every airspeed must be a finite number > 0"),
        (["trim", "--vt-fps", "500", "--h-ft", "nan"], "h_ft: every altitude must be finite"),
        (["trim", "--vt-fps", "500", "--h-ft", "0", "--xcg", "1.5"], "xcg_cbar: must lie on the chord"),
        (["eval", "--maneuver", "loop", "--vt-fps", "750", "--h-ft", "15000"], "unknown maneuver 'loop'"),
        (["eval", "--maneuver", "split_s", "--vt-fps", "750", "--h-ft", "15000", "--aircraft", "f-22"],
         "--aircraft: unknown aircraft 'f-22'"),
        (["view", "/nonexistent"], "/nonexistent: not a .rrd file or a folder"),
    ],
)
def test_bad_command_line_values_are_one_line_without_traceback(args: list[str], message: str) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert message in result.stderr and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.unit
@pytest.mark.parametrize(("aircraft", "vt", "expected"), [
    ("jsbsim:nope", 750, "no JSBSim model 'nope' in the installed jsbsim"),
    ("jsbsim:ball", 750, "jsbsim:ball: no fcs/throttle-cmd-norm (pilotcore flies aircraft with a throttle"),
    ("jsbsim:T38", 1500, "jsbsim:T38: cannot trim at vt=1500 ft/s h=15000 ft"),
])
def test_an_aircraft_that_cannot_fly_a_demo_is_one_line(tmp_path: Path, aircraft: str, vt: int, expected: str) -> None:
    """An unknown JSBSim model, a model without the stick inputs, a trim the aircraft cannot hold: one line
    (JSBSim's own printing silenced), exit 2, nothing written."""
    out = tmp_path / "demo.parquet"
    result = subprocess.run([str(BIN / "pilot"), "demos", "record", "--maneuver", "split_s", "--vt-fps", str(vt),
                             "--h-ft", "15000", "--out", str(out), "--aircraft", aircraft],
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 2 and expected in result.stderr, result.stdout + result.stderr
    assert len((result.stdout + result.stderr).strip().splitlines()) == 1 and not out.exists()


@pytest.mark.unit
def test_airframes_refuses_an_unknown_aircraft_before_any_work(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["airframes", "--aircraft", "target,jsbsim:nope", "--out",
                                      str(tmp_path / "a.md")])
    assert result.exit_code == 2 and "no JSBSim model 'nope'" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "a.md").exists()


@pytest.mark.unit
def test_the_help_listing_is_every_command_of_the_modules_with_its_own_help() -> None:
    """What ``pilot --help`` lists from the modules' source is what the modules register: every command, once,
    in module order, with the help the loaded command shows."""
    root = typer.main.get_command(app)
    registered: list[str] = []
    for module in COMMAND_MODULES:
        registered += typer.main.get_group(importlib.import_module(module).app).commands
    registered += [module.rsplit(".", 1)[1] for module in GROUP_MODULES]
    assert list(command_index()) == registered == root.list_commands(None)  # type: ignore[attr-defined]
    for name, (module, help_text) in command_index().items():
        command = root.get_command(None, name)  # type: ignore[attr-defined]
        assert (command.name, command.help) == (name, help_text), module
        assert help_text, f"{name}: no help"


@pytest.mark.unit
def test_help_imports_neither_torch_nor_prefect_nor_a_command_module() -> None:
    done = subprocess.run([sys.executable, "-X", "importtime", "-m", "flows.cli", "--help"], capture_output=True,
                          text=True, timeout=60, check=False)
    assert done.returncode == 0 and "trim-grid" in done.stdout, done.stderr[-2000:]
    imported = {line.rsplit("|", 1)[1].strip() for line in done.stderr.splitlines() if line.startswith("import time:")}
    heavy = {name for name in imported if name.split(".")[0] in ("torch", "prefect", "matplotlib")}
    assert heavy == set() and imported.isdisjoint({*COMMAND_MODULES, *GROUP_MODULES})


@pytest.mark.unit
def test_a_mistyped_worker_count_stops_a_flow_command_in_one_line() -> None:
    """The flows read PILOT_WORKERS when their module loads: a mistyped one is one line, exit 2, before any run."""
    done = subprocess.run([sys.executable, "-m", "flows.cli", "tl", "--help"], capture_output=True, text=True,
                          timeout=120, check=False, env={**os.environ, "PILOT_WORKERS": "two"})
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.strip() == "error: PILOT_WORKERS: expected a whole number of processes, got 'two'"
