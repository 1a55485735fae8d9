"""Data tier: the demonstration schema is enforced on every ingest; every problem named; nothing half-written."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from flows.cli import app
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.recording import record, write_recorded
from pilotcore.data.demos import Limits, validate
from pilotcore.maneuvers.reference import PAPER_TRIM
from pilotcore.stages.project import load_params

runner = CliRunner()
LIMITS = Limits()


@pytest.fixture(scope="module")
def good_demo(tmp_path_factory: pytest.TempPathFactory, repo_root: Path) -> Path:
    project = load_params(repo_root / "params.yaml")
    source = make_aircraft("source", project.fleet)
    flight, meta = record(source, "split_s", *PAPER_TRIM, project.demos.pilot, 1, 0.05)
    return write_recorded(flight, meta, tmp_path_factory.mktemp("good") / "demo.parquet", LIMITS)


def _edit(good: Path, out: Path, change: Callable[[dict[str, np.ndarray]], None]) -> Path:
    table = pq.read_table(good)
    columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    columns = {k: (v.astype(np.float64) if v.dtype.kind == "f" else v) for k, v in columns.items()}
    change(columns)
    pq.write_table(pa.table(columns), out)
    return out


def _set(column: str, row: int, value: float) -> Callable[[dict[str, np.ndarray]], None]:
    def change(c: dict[str, np.ndarray]) -> None:
        c[column] = c[column].copy()
        c[column][row] = value
    return change


def _t_step(dt: float) -> Callable[[dict[str, np.ndarray]], None]:
    def change(c: dict[str, np.ndarray]) -> None:
        c["t_s"] = np.arange(c["t_s"].size) * dt
    return change


def _keep(rows: int) -> Callable[[dict[str, np.ndarray]], None]:
    def change(c: dict[str, np.ndarray]) -> None:
        for key in list(c):
            c[key] = c[key][:rows]
    return change


def _repeat_time(c: dict[str, np.ndarray]) -> None:
    c["t_s"] = c["t_s"].copy()
    c["t_s"][12] = c["t_s"][11]


def _nulls(c: dict[str, np.ndarray]) -> None:
    c["q_rps"] = pa.array([None if i == 4 else v for i, v in enumerate(c["q_rps"].tolist())], pa.float64())


CASES: list[tuple[str, Callable[[Path, Path], Path], str]] = [
    ("missing file", lambda g, d: d / "nope.parquet", "no such file"),
    ("empty file", lambda g, d: (d / "empty.parquet", (d / "empty.parquet").write_bytes(b""))[0],
     "empty file (0 bytes)"),
    ("garbage", lambda g, d: (d / "junk.parquet", (d / "junk.parquet").write_bytes(b"not parquet" * 50))[0],
     "corrupt or truncated parquet"),
    ("truncated", lambda g, d: (d / "cut.parquet", (d / "cut.parquet").write_bytes(g.read_bytes()[:4000]))[0],
     "corrupt or truncated parquet"),
    ("extension", lambda g, d: (d / "demo.txt", (d / "demo.txt").write_text("t_s\n0\n"))[0],
     "unsupported file type '.txt'"),
    ("missing column", lambda g, d: _edit(g, d / "m.parquet", lambda c: c.pop("q_rps")), "column q_rps: missing"),
    ("extra column", lambda g, d: _edit(g, d / "x.parquet", lambda c: c.update(wind_kts=c["t_s"] * 0)),
     "column wind_kts: unexpected column"),
    ("wrong type", lambda g, d: _edit(g, d / "s.parquet", lambda c: c.update(vt_fps=c["vt_fps"].astype(str))),
     "column vt_fps: type string, expected float64"),
    ("nan", lambda g, d: _edit(g, d / "nan.parquet", _set("alpha_rad", 7, np.nan)),
     "column alpha_rad row 7: nan is not finite"),
    ("inf", lambda g, d: _edit(g, d / "inf.parquet", _set("h_ft", 9, np.inf)), "column h_ft row 9: inf is not finite"),
    ("null", lambda g, d: _edit(g, d / "null.parquet", _nulls), "column q_rps row 4: missing value (null)"),
    ("repeated time", lambda g, d: _edit(g, d / "rep.parquet", _repeat_time),
     "column t_s row 12: time does not increase strictly"),
    ("time backwards", lambda g, d: _edit(g, d / "back.parquet", _set("t_s", 20, 0.1)),
     "column t_s row 20: time does not increase strictly"),
    ("irregular", lambda g, d: _edit(g, d / "jit.parquet", _set("t_s", 30, 1.47)),
     "column t_s row 30: irregular sampling"),
    ("wrong rate", lambda g, d: _edit(g, d / "rate.parquet", _t_step(0.1)), "column t_s row 1: wrong sample rate"),
    ("too short", lambda g, d: _edit(g, d / "short.parquet", _keep(50)), "50 samples, too short"),
    ("no rows", lambda g, d: _edit(g, d / "zero.parquet", _keep(0)), "no rows"),
    ("negative airspeed", lambda g, d: _edit(g, d / "vt.parquet", _set("vt_fps", 3, -10.0)),
     "column vt_fps row 3: -10 outside [0, 3000]"),
    ("alpha beyond 90", lambda g, d: _edit(g, d / "al.parquet", _set("alpha_rad", 5, 1.8)),
     "column alpha_rad row 5: 1.8 outside"),
    ("surface beyond limit", lambda g, d: _edit(g, d / "el.parquet", _set("elevator_deg", 6, 30.0)),
     "column elevator_deg row 6: 30 outside [-25, 25] (beyond the surface limit)"),
    ("throttle", lambda g, d: _edit(g, d / "thr.parquet", _set("throttle", 2, 1.3)),
     "column throttle row 2: 1.3 outside [0, 1]"),
    ("theta in degrees", lambda g, d: _edit(g, d / "deg.parquet",
                                            lambda c: c.update(theta_rad=np.degrees(c["theta_rad"]))),
     "degrees where radians are expected?"),
    ("phi in degrees", lambda g, d: _edit(g, d / "phideg.parquet",
                                          lambda c: c.update(phi_rad=np.degrees(c["phi_rad"]))),
     "column phi_rad row"),
    ("absurd rate", lambda g, d: _edit(g, d / "p.parquet", _set("p_rps", 11, 50.0)),
     "column p_rps row 11: 50 outside [-10, 10]"),
    ("two rollouts", lambda g, d: _edit(g, d / "two.parquet", lambda c: c.update(
        rollout_id=np.array(["a"] * 10 + ["b"] * (c["t_s"].size - 10), dtype=object))),
     "column rollout_id: 2 different ids"),
    ("csv text cell", lambda g, d: (d / "bad.csv", (d / "bad.csv").write_text(
        "t_s,vt_fps\n0.0,700\n0.05,fast\n"))[0], "column vt_fps: type string"),
]


@pytest.mark.data
@pytest.mark.parametrize(("name", "make", "message"), CASES, ids=[c[0] for c in CASES])
def test_malformed_demo_is_rejected_with_the_right_message(good_demo: Path, tmp_path: Path, name: str,
                                                           make: Callable[[Path, Path], Path], message: str) -> None:
    path = make(good_demo, tmp_path)
    problems = validate(path, LIMITS)
    assert problems, name
    assert any(message in p for p in problems), problems
    assert all(p.startswith(str(path)) and "\n" not in p for p in problems)
    result = runner.invoke(app, ["demos", "validate", str(path)])
    assert result.exit_code == 1
    assert message in result.stderr


@pytest.mark.data
def test_corpus_has_at_least_twenty_classes() -> None:
    assert len(CASES) >= 20


def _csv(good: Path, out: Path, header: Callable[[str], str], row: Callable[[int, str], str]) -> Path:
    """The good demonstration as CSV text (header line, then one line per row), each line rewritten."""
    plain = out.with_name("plain.csv")
    pacsv.write_csv(pq.read_table(good), plain)
    first, *rows = plain.read_text().splitlines()
    out.write_text("\n".join([header(first), *(row(i, line) for i, line in enumerate(rows))]) + "\n")
    return out


def _repeated_parquet(good: Path, out: Path) -> Path:
    table = pq.read_table(good)
    pq.write_table(pa.Table.from_arrays([*table.columns, table.column("alpha_rad")],
                                        names=[*table.column_names, "alpha_rad"]), out)
    return out


HEADER_CASES: list[tuple[str, Callable[[Path, Path], Path], str]] = [
    ("repeated name csv", lambda g, d: _csv(g, d / "twice.csv", lambda h: h + ',"alpha_rad"',
                                            lambda i, r: f"{r},{r.split(',')[2]}"),
     "column alpha_rad: name repeated at positions 3 and 20"),
    ("blank name csv", lambda g, d: _csv(g, d / "blank.csv", lambda h: '"",' + h, lambda i, r: f"{i},{r}"),
     "column at position 1: blank name"),
    ("pandas unnamed csv", lambda g, d: _csv(g, d / "unnamed.csv", lambda h: '"Unnamed: 0",' + h,
                                             lambda i, r: f"{i},{r}"),
     "column 'Unnamed: 0' at position 1: unnamed column (pandas' name for a blank header cell - a saved index?)"),
    ("unnamed extra values csv", lambda g, d: _csv(g, d / "trailing.csv", lambda h: h, lambda i, r: r + ","),
     "column at position 20: no name in the header (the header names 19 columns, every row has 20 values)"),
    ("header longer than rows csv", lambda g, d: _csv(g, d / "long.csv", lambda h: h + ',"wind_kts"',
                                                      lambda i, r: r),
     "column wind_kts at position 20: no values in any row (the header names 20 columns, every row has 19 values)"),
    ("repeated name parquet", lambda g, d: _repeated_parquet(g, d / "twice.parquet"),
     "column alpha_rad: name repeated at positions 3 and 20"),
]


@pytest.mark.data
@pytest.mark.parametrize(("name", "make", "message"), HEADER_CASES, ids=[c[0] for c in HEADER_CASES])
def test_malformed_header_is_one_line_naming_file_and_column(good_demo: Path, tmp_path: Path, repo_root: Path,
                                                              name: str, make: Callable[[Path, Path], Path],
                                                              message: str) -> None:
    path = make(good_demo, tmp_path)
    line = f"{path}: {message}"
    assert validate(path, LIMITS) == [line], name
    result = runner.invoke(app, ["demos", "validate", str(path), "--params", str(repo_root / "params.yaml")])
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit), result.exception  # not a KeyError or ArrowInvalid
    assert result.stderr == line + "\n" and "Traceback" not in result.output
    assert result.stdout == "0 of 1 files valid\n"


@pytest.mark.system
def test_repeated_csv_header_through_the_real_cli(good_demo: Path, tmp_path: Path, repo_root: Path) -> None:
    """`pilot demos validate` in a process of its own: one line, exit 1 (a problem found), no traceback; ingest
    (`pilot references`) refuses the same file with that line as its one error line, exit 2."""
    folder = tmp_path / "demos"
    folder.mkdir()
    path = HEADER_CASES[0][1](good_demo, folder)
    line = f"{path}: column alpha_rad: name repeated at positions 3 and 20"
    done = subprocess.run([sys.executable, "-m", "flows.cli", "demos", "validate", str(path), "--params",
                           str(repo_root / "params.yaml")], cwd=repo_root, capture_output=True, text=True,
                          timeout=300, check=False)
    assert done.returncode == 1, done.stderr
    assert done.stderr == line + "\n" and "Traceback" not in done.stdout + done.stderr
    (folder / "plain.csv").unlink()  # _csv's intermediate file, a valid demonstration
    out = tmp_path / "refs"
    done = subprocess.run([sys.executable, "-m", "flows.cli", "references", "--demos", str(folder), "--out", str(out),
                           "--params", str(repo_root / "params.yaml")], cwd=repo_root, capture_output=True,
                          text=True, timeout=300, check=False)
    assert done.returncode == 2, done.stderr
    assert done.stderr == f"error: {line}\n" and "Traceback" not in done.stdout + done.stderr
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.data
def test_good_demo_passes_as_parquet_and_as_csv(good_demo: Path, tmp_path: Path) -> None:
    assert validate(good_demo, LIMITS) == []
    csv = tmp_path / "demo.csv"
    pacsv.write_csv(pq.read_table(good_demo), csv)
    assert validate(csv, LIMITS) == []


@pytest.mark.data
def test_shipped_demos_pass_validation(repo_root: Path) -> None:
    demos = sorted((repo_root / "datasets" / "demos").glob("*.parquet"))
    assert len(demos) == 6, "run `dvc pull datasets.dvc` (make test does)"
    result = runner.invoke(app, ["demos", "validate", str(repo_root / "datasets" / "demos"), "--json",
                                 "--params", str(repo_root / "params.yaml")])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == {"files": 6, "valid": 6, "problems": []}
    meta = pq.read_schema(demos[0]).metadata[b"pilotcore"]
    assert json.loads(meta)["producer"] == "synthetic-pilot"


@pytest.mark.data
def test_nothing_invalid_enters_the_lake(good_demo: Path, tmp_path: Path) -> None:
    demos = tmp_path / "demos"
    demos.mkdir()
    (demos / "ok.parquet").write_bytes(good_demo.read_bytes())
    _edit(good_demo, demos / "bad.parquet", _set("alpha_rad", 7, np.nan))
    out = tmp_path / "refs"
    result = runner.invoke(app, ["references", "--demos", str(demos), "--out", str(out)])
    assert result.exit_code == 2
    assert "bad.parquet: column alpha_rad row 7" in result.stderr
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.data
def test_an_incomplete_flight_is_not_written(tmp_path: Path, repo_root: Path) -> None:
    out = tmp_path / "demo.parquet"
    result = runner.invoke(app, ["demos", "record", "--aircraft", "source", "--maneuver", "split_s",
                                 "--vt-fps", "250", "--h-ft", "1500", "--out", str(out),
                                 "--params", str(repo_root / "params.yaml")])
    assert result.exit_code == 2
    assert "did not complete split_s" in result.stderr and "nothing written" in result.stderr
    assert not out.exists()


@pytest.mark.data
def test_shipped_t38_demos_pass_validation(repo_root: Path) -> None:
    """The T-38 profile's set, flown by the pilot on JSBSim's T-38 (``pilot demos record-set --profile
    params-t38.yaml``): every demo maneuver at every demo trim, valid and completed."""
    from pilotcore.data.io import read_metadata

    demos = sorted((repo_root / "datasets" / "demos-t38").glob("*.parquet"))
    assert len(demos) == 6, "run `dvc pull datasets.dvc` (make test does)"
    result = runner.invoke(app, ["demos", "validate", str(repo_root / "datasets" / "demos-t38"),
                                 "--params", str(repo_root / "params.yaml")])
    assert result.exit_code == 0, result.output
    for path in demos:
        meta = read_metadata(path)
        assert meta["aircraft"] == "jsbsim:T38" and meta["completed"] is True, path
