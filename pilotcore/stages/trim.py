"""The ``trim`` stage: trim the source aircraft over the sweep grid and write the table the sweep starts from.

Output: one Parquet row per grid point (airspeed, altitude, the 16 trimmed states, the four controls,
converged, residual, reason) with the aircraft parameter hash and the grid in the file metadata, and a
metrics JSON (points, how many trimmed, the largest residual).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pilotcore import __version__
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.state import CONTROL_NAMES, STATE_NAMES
from pilotcore.aircraft.trim import TrimResult, trim
from pilotcore.data.io import write_json, write_parquet
from pilotcore.stages.project import GridConfig


def run(params: AircraftParams, grid: GridConfig) -> TrimResult:
    """Trim every (vt, h) point of ``grid``, wings level."""
    points = np.array(grid.points())
    return trim(params, points[:, 0], points[:, 1])


def to_table(result: TrimResult) -> pa.Table:
    columns: dict[str, Any] = {f"x_{name}": result.states[:, i] for i, name in enumerate(STATE_NAMES)}
    columns.update({f"u_{name}": result.controls[:, i] for i, name in enumerate(CONTROL_NAMES)})
    columns["converged"] = result.converged
    columns["residual"] = result.residual
    columns["reason"] = list(result.reasons)
    return pa.table(columns)


def metrics(result: TrimResult) -> dict[str, Any]:
    return {
        "points": len(result),
        "trimmed": int(result.converged.sum()),
        "max_residual": float(result.residual[result.converged].max()) if result.converged.any() else None,
        "failed": [
            {"vt_fps": float(result.states[i, 0]), "h_ft": float(result.states[i, 11]), "reason": result.reasons[i]}
            for i in np.flatnonzero(~result.converged)
        ],
    }


def write(params: AircraftParams, grid: GridConfig, out: Path, metrics_out: Path) -> dict[str, Any]:
    """Run the stage and write its Parquet table and metrics atomically; returns the metrics."""
    result = run(params, grid)
    metadata = {
        "producer": f"pilotcore {__version__} trim",
        "aircraft": params.name,
        "aircraft_params_hash": params.content_hash(),
        "aircraft_params": params.to_dict(),
        "grid": {"vt_fps": list(grid.vt_fps), "h_ft": list(grid.h_ft)},
    }
    write_parquet(to_table(result), out, metadata)
    summary = metrics(result)
    write_json(summary, metrics_out)
    return summary
