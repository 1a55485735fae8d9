"""Demonstrations: the 18-column table plus ``rollout_id``, written with metadata, and checked on ingest.

:func:`validate` is what ``pilot demos validate`` and every ingest run: it reports *every* problem of a file
as one line naming the file, the column and the row, and a file with any problem never enters the lake.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from pilotcore.data import compatibility
from pilotcore.data.io import METADATA_KEY, write_parquet
from pilotcore.data.schema import OBSERVATION_COLUMNS, UNITS
from pilotcore.errors import DataError

FloatArray = npt.NDArray[np.float64]
DEMO_COLUMNS: tuple[str, ...] = (*OBSERVATION_COLUMNS, "rollout_id")
ANGLE_LIMITS_RAD = {"alpha_rad": np.pi / 2, "beta_rad": np.pi / 2, "theta_rad": np.pi / 2 + 1e-6}
"""|alpha|, |beta| <= 90 deg; |theta| <= 90 deg by the Euler convention. Larger values mean degrees."""
_PANDAS_UNNAMED = re.compile(r"Unnamed: \d+(_level_\d+)?")
"""The name pandas gives a blank header cell (a saved index, a trailing comma) when it reads a CSV."""


@dataclass(frozen=True)
class Limits:
    """Physical ranges a demonstration must respect (surface limits of the aircraft it was flown on)."""

    sample_dt_s: float = 0.05
    """The sample period every time step must have, s."""
    sample_dt_tolerance: float = 0.02
    """Relative tolerance on every time step."""
    min_samples: int = 100
    """Fewest samples a demonstration may have."""
    elevator_limit_deg: float = 25.0
    """Largest |elevator_deg| (the surface's travel), deg."""
    aileron_limit_deg: float = 21.5
    """Largest |aileron_deg|, deg."""
    rudder_limit_deg: float = 30.0
    """Largest |rudder_deg|, deg."""
    max_rate_rps: float = 10.0
    """Largest |p_rps|, |q_rps| and |r_rps|, rad/s."""
    max_airspeed_fps: float = 3000.0
    """Largest vt_fps (and it must be at least 0), ft/s."""
    compatibility: compatibility.CompatibilityConfig = field(default_factory=compatibility.CompatibilityConfig)
    """When the columns are refused as inconsistent with each other (:mod:`pilotcore.data.compatibility`)."""


def demo_table(observations: FloatArray, rollout_id: str) -> pa.Table:
    """The demonstration table of an (K, 18) observation array."""
    columns: dict[str, Any] = {name: observations[:, i] for i, name in enumerate(OBSERVATION_COLUMNS)}
    columns["rollout_id"] = [rollout_id] * observations.shape[0]
    return pa.table(columns)


def write_demo(observations: FloatArray, path: Path, rollout_id: str, metadata: Mapping[str, Any]) -> Path:
    return write_parquet(demo_table(observations, rollout_id), path, {**metadata, "units": UNITS})


def _positions(where: list[int]) -> str:
    return f"{', '.join(map(str, where[:-1]))} and {where[-1]}"


def _header_problems(path: Path, names: list[str]) -> list[str]:
    """Blank, unnamed (pandas' ``Unnamed: 3``) and repeated column names; positions are 1-based."""
    found: list[tuple[int, str]] = []
    positions: dict[str, list[int]] = {}
    for i, name in enumerate(names, start=1):
        if not name.strip():
            found.append((i, f"{path}: column at position {i}: blank name"))
        elif _PANDAS_UNNAMED.fullmatch(name):
            found.append((i, f"{path}: column '{name}' at position {i}: unnamed column "
                             "(pandas' name for a blank header cell - a saved index?)"))
        else:
            positions.setdefault(name, []).append(i)
    found += [(where[0], f"{path}: column {name}: name repeated at positions {_positions(where)}")
              for name, where in positions.items() if len(where) > 1]
    return [line for _, line in sorted(found)]


def _csv_shape_problem(path: Path) -> str | None:
    """The line for a CSV whose header names fewer or more columns than every row has; None for anything else."""
    counts: set[int] = set()

    def skip(row: pacsv.InvalidRow) -> str:
        counts.add(row.actual_columns)
        return "skip"

    try:
        header = pacsv.read_csv(path, parse_options=pacsv.ParseOptions(invalid_row_handler=skip))
    except (pa.ArrowInvalid, pa.ArrowTypeError, OSError):
        return None
    if header.num_rows or len(counts) != 1:
        return None  # some rows fit the header: ragged or truncated rows, not a wrong header
    names, values = header.column_names, counts.pop()
    sizes = f"the header names {len(names)} columns, every row has {values} values"
    if values > len(names):
        where = (f"column at position {values}" if values == len(names) + 1
                 else f"columns at positions {len(names) + 1} to {values}")
        return f"{path}: {where}: no name in the header ({sizes})"
    extra = names[values:]
    where = (f"column {extra[0]} at position {values + 1}" if len(extra) == 1
             else f"columns {', '.join(extra)} at positions {values + 1} to {len(names)}")
    return f"{path}: {where}: no values in any row ({sizes})"


def _read(path: Path) -> tuple[pa.Table | None, list[str]]:
    if not path.exists():
        return None, [f"{path}: no such file"]
    if path.stat().st_size == 0:
        return None, [f"{path}: empty file (0 bytes)"]
    suffix = path.suffix.lower()
    try:
        if suffix == ".parquet":
            try:
                return pq.read_table(path), []
            except pa.ArrowInvalid as exc:
                if not str(exc).startswith("Multiple matches for FieldRef"):
                    raise
                return pq.ParquetFile(path).read(), []  # repeated column names: _header_problems names them
        if suffix == ".csv":
            return pacsv.read_csv(path), []
    except (pa.ArrowInvalid, pa.ArrowTypeError, OSError) as exc:
        shape = _csv_shape_problem(path) if suffix == ".csv" and isinstance(exc, pa.ArrowInvalid) else None
        if shape:
            return None, [shape]
        reason = str(exc).splitlines()[0]
        return None, [f"{path}: corrupt or truncated {suffix[1:]} file ({reason})"]
    return None, [f"{path}: unsupported file type '{suffix}' (expected .parquet or .csv)"]


def _column_problems(path: Path, table: pa.Table) -> tuple[dict[str, FloatArray], list[str]]:
    problems: list[str] = []
    names = table.column_names
    repeated = {c for c in names if names.count(c) > 1}  # named by _header_problems; which one is meant is unknown
    missing = [c for c in DEMO_COLUMNS if c not in names and c != "rollout_id"]
    extra = [c for c in dict.fromkeys(names)  # blank and unnamed columns have their own line
             if c not in DEMO_COLUMNS and c.strip() and not _PANDAS_UNNAMED.fullmatch(c)]
    problems += [f"{path}: column {c}: missing" for c in missing]
    problems += [f"{path}: column {c}: unexpected column (not in the demonstration schema)" for c in extra]
    values: dict[str, FloatArray] = {}
    for name in OBSERVATION_COLUMNS:
        if name not in names or name in repeated:
            continue
        column = table.column(name)
        if not (pa.types.is_floating(column.type) or pa.types.is_integer(column.type)):
            problems.append(f"{path}: column {name}: type {column.type}, expected float64")
            continue
        if column.null_count:
            row = int(np.flatnonzero(column.is_null().to_numpy(zero_copy_only=False))[0])
            problems.append(f"{path}: column {name} row {row}: missing value (null)")
            continue
        array = column.to_numpy(zero_copy_only=False).astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            problems.append(f"{path}: column {name} row {int(bad[0])}: {array[bad[0]]} is not finite"
                            + (f" ({bad.size} rows)" if bad.size > 1 else ""))
            continue
        values[name] = array
    if "rollout_id" in names and "rollout_id" not in repeated:
        ids = set(table.column("rollout_id").to_pylist())
        if len(ids) > 1:
            problems.append(f"{path}: column rollout_id: {len(ids)} different ids, one demonstration per file")
    return values, problems


def _first_outside(path: Path, values: dict[str, FloatArray], name: str, lo: float, hi: float,
                   hint: str = "") -> list[str]:
    if name not in values:
        return []
    bad = np.flatnonzero((values[name] < lo) | (values[name] > hi))
    if not bad.size:
        return []
    row = int(bad[0])
    return [f"{path}: column {name} row {row}: {values[name][row]:g} outside [{lo:g}, {hi:g}]{hint}"]


def _range_problems(path: Path, values: dict[str, FloatArray], limits: Limits) -> list[str]:
    problems = _first_outside(path, values, "vt_fps", 0.0, limits.max_airspeed_fps)
    for name, bound in ANGLE_LIMITS_RAD.items():
        problems += _first_outside(path, values, name, -bound, bound,
                                   " - degrees where radians are expected?" if name in values
                                   and np.abs(values[name]).max() > 3.0 else "")
    for name in ("phi_rad", "psi_rad"):
        if name in values and values[name].size > 1:
            jumps = np.flatnonzero(np.abs(np.diff(values[name])) > 1.0)
            if jumps.size and np.abs(values[name]).max() > 2 * np.pi + 1e-6:
                problems.append(f"{path}: column {name} row {int(jumps[0]) + 1}: jump of "
                                f"{np.diff(values[name])[jumps[0]]:g} per sample - degrees where radians are expected?")
    for name in ("p_rps", "q_rps", "r_rps"):
        problems += _first_outside(path, values, name, -limits.max_rate_rps, limits.max_rate_rps)
    problems += _first_outside(path, values, "h_ft", -1000.0, 100_000.0)
    problems += _first_outside(path, values, "throttle", 0.0, 1.0)
    for name, limit in (("elevator_deg", limits.elevator_limit_deg), ("aileron_deg", limits.aileron_limit_deg),
                        ("rudder_deg", limits.rudder_limit_deg)):
        problems += _first_outside(path, values, name, -limit - 1e-9, limit + 1e-9, " (beyond the surface limit)")
    return problems


def _time_problems(path: Path, values: dict[str, FloatArray], limits: Limits) -> list[str]:
    if "t_s" not in values:
        return []
    t = values["t_s"]
    if t.size < limits.min_samples:
        return [f"{path}: {t.size} samples, too short (at least {limits.min_samples})"]
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0.0)
    if bad.size:
        row = int(bad[0]) + 1
        return [f"{path}: column t_s row {row}: time does not increase strictly ({t[row - 1]:g} then {t[row]:g})"]
    off = np.flatnonzero(np.abs(steps - limits.sample_dt_s) > limits.sample_dt_tolerance * limits.sample_dt_s)
    if off.size:
        row = int(off[0]) + 1
        median = float(np.median(steps))
        kind = "wrong sample rate" if abs(median - limits.sample_dt_s) > 1e-9 else "irregular sampling"
        return [f"{path}: column t_s row {row}: {kind}, step {steps[off[0]]:g} s, expected {limits.sample_dt_s:g} s"]
    return []


def validate(path: Path, limits: Limits) -> list[str]:
    """Every problem of the demonstration at ``path``, one line each; empty when it is valid."""
    table, problems = _read(path)
    if table is None:
        return problems
    header = _header_problems(path, table.column_names)
    if table.num_rows == 0:
        return [*header, f"{path}: no rows"]
    values, problems = _column_problems(path, table)
    problems = header + problems + _time_problems(path, values, limits) + _range_problems(path, values, limits)
    if problems or not limits.compatibility.enabled:
        return problems
    observations = np.column_stack([values[c] for c in OBSERVATION_COLUMNS])
    return compatibility.problems(str(path), observations, compatibility.check(observations, limits.compatibility),
                                  limits.compatibility)


def read_demo(path: Path, limits: Limits) -> tuple[FloatArray, dict[str, Any]]:
    """The (K, 18) observations and metadata of a valid demonstration; DataError listing every problem."""
    problems = validate(path, limits)
    if problems:
        raise DataError("; ".join(problems))
    table = pq.read_table(path) if path.suffix.lower() == ".parquet" else pacsv.read_csv(path)
    observations = np.column_stack([table.column(c).to_numpy().astype(np.float64) for c in OBSERVATION_COLUMNS])
    raw = (table.schema.metadata or {}).get(METADATA_KEY)
    return observations, (json.loads(raw) if raw else {})


def compatibility_report(files: list[Path], limits: Limits) -> tuple[str, dict[str, compatibility.Compatibility]]:
    """The page ``pilot demos validate --report`` writes (the compatibility table of every file whose columns pass
    their own checks, and each file's verdict) and each of those files' checks, by path."""
    unchecked = dataclasses.replace(limits, compatibility=dataclasses.replace(limits.compatibility, enabled=False))
    results, refused = {}, {}
    for path in files:
        if validate(path, unchecked):
            continue  # its own columns are wrong: validate says where
        observations, _ = read_demo(path, unchecked)
        results[str(path)] = compatibility.check(observations, limits.compatibility)
        refused[str(path)] = compatibility.problems(str(path), observations, results[str(path)], limits.compatibility)
    page = ("# Data compatibility of the demonstrations\n\n"
            "Made by `pilot demos validate --report`. Each column is fitted as scale x what the other columns imply "
            "+ bias (position columns: their rates), with its best time shift; standard errors count the residual's "
            "correlation in time.\n\n" + compatibility.markdown(results, refused))
    return page, results
