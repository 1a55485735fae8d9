"""Checks of user-supplied tables; every problem names the file, the column and the row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from pilotcore.data.schema import CONTROL_INPUT_COLUMNS
from pilotcore.errors import DataError

FloatArray = npt.NDArray[np.float64]


def read_table(path: Path) -> pa.Table:
    """Read a Parquet or CSV file, refusing anything else with a clear error."""
    if not path.exists():
        raise DataError(f"{path}: no such file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".parquet":
            return pq.read_table(path)
        if suffix == ".csv":
            return pacsv.read_csv(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataError(f"{path}: not a readable {suffix[1:]} file ({exc})") from exc
    raise DataError(f"{path}: expected a .parquet or .csv file")


def numeric_columns(table: pa.Table, columns: tuple[str, ...], path: Path) -> dict[str, FloatArray]:
    """The named columns as float64 arrays; missing, non-numeric, null or non-finite values are errors."""
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)} (have {', '.join(table.column_names)})")
    out: dict[str, FloatArray] = {}
    for name in columns:
        positions = [i + 1 for i, c in enumerate(table.column_names) if c == name]
        if len(positions) > 1:
            raise DataError(f"{path}: column {name}: name repeated at positions "
                            f"{', '.join(map(str, positions[:-1]))} and {positions[-1]}")
        column = table.column(name)
        if not (pa.types.is_floating(column.type) or pa.types.is_integer(column.type)):
            raise DataError(f"{path}: column {name} must be numeric, got {column.type}")
        values = column.to_numpy(zero_copy_only=False).astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise DataError(f"{path}: column {name} row {int(bad[0])}: value {values[bad[0]]} is not finite")
        out[name] = values
    return out


def read_control_series(path: Path) -> tuple[FloatArray, FloatArray]:
    """An open-loop control time series: (times (K,), controls (K, 4) throttle and surface degrees)."""
    columns = numeric_columns(read_table(path), CONTROL_INPUT_COLUMNS, path)
    t = columns["t_s"]
    if t.size < 2:
        raise DataError(f"{path}: need at least two samples, got {t.size}")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0.0)
    if bad.size:
        row = int(bad[0]) + 1
        raise DataError(f"{path}: column t_s row {row}: times must increase strictly ({t[row - 1]} then {t[row]})")
    throttle = columns["throttle"]
    bad = np.flatnonzero((throttle < 0.0) | (throttle > 1.0))
    if bad.size:
        raise DataError(f"{path}: column throttle row {int(bad[0])}: {throttle[bad[0]]} is outside [0, 1]")
    controls = np.column_stack([columns[c] for c in CONTROL_INPUT_COLUMNS[1:]])
    return t, controls
