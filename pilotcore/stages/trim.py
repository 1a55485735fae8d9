"""The ``trim`` stage: trim the source aircraft over the sweep grid and write the table the sweep starts from.

:func:`run` trims every grid point; :func:`write` writes one Parquet row per point (airspeed, altitude, the 16
trimmed states, the four controls, converged, residual, reason) with the aircraft parameter hash and the grid in
the file metadata, and a metrics JSON (points, how many trimmed, the largest residual).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pilotcore import __version__
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.state import CONTROL_NAMES, STATE_NAMES, StateIndex
from pilotcore.aircraft.trim import TrimResult, trim
from pilotcore.data.io import write_json, write_parquet
from pilotcore.stages.project import GridConfig, ProjectParams, source_params


@dataclass(frozen=True)
class TrimInputs:
    """What the stage reads besides params.yaml: nothing (the source aircraft and the grid are parameters)."""


@dataclass(frozen=True)
class TrimOutputs:
    """What the stage writes."""

    table: Path
    """The Parquet table of trims (``data/trim/source.parquet``)."""
    metrics: Path
    """The metrics JSON (``metrics/trim.json``)."""


@dataclass(frozen=True)
class TrimGridResult:
    """The stage's result: the source aircraft trimmed at every grid point."""

    params: AircraftParams
    """The source aircraft trimmed."""
    grid: GridConfig
    """The grid of trims."""
    trims: TrimResult
    """One row per grid point, in the order of :meth:`GridConfig.points`."""

    def metrics(self) -> dict[str, Any]:
        """``metrics/trim.json``: points, how many trimmed, the largest residual, the failures with their reason."""
        result = self.trims
        return {
            "points": len(result),
            "trimmed": int(result.converged.sum()),
            "max_residual": float(result.residual[result.converged].max()) if result.converged.any() else None,
            "failed": [{"vt_fps": float(result.states[i, StateIndex.VT_FPS]),
                        "h_ft": float(result.states[i, StateIndex.H_FT]), "reason": result.reasons[i]}
                       for i in np.flatnonzero(~result.converged)],
        }


def run(project: ProjectParams, inputs: TrimInputs = TrimInputs()) -> TrimGridResult:
    """Trim every (vt, h) point of ``sweep.grid``, wings level, on the source aircraft."""
    params, grid = source_params(project), project.sweep.grid
    points = np.array(grid.points())
    return TrimGridResult(params, grid, trim(params, points[:, 0], points[:, 1]))


def to_table(result: TrimResult) -> pa.Table:
    """One row per trim: ``x_<state>``, ``u_<control>``, converged, residual, reason."""
    columns: dict[str, Any] = {f"x_{name}": result.states[:, i] for i, name in enumerate(STATE_NAMES)}
    columns.update({f"u_{name}": result.controls[:, i] for i, name in enumerate(CONTROL_NAMES)})
    columns["converged"] = result.converged
    columns["residual"] = result.residual
    columns["reason"] = list(result.reasons)
    return pa.table(columns)


def write(project: ProjectParams, result: TrimGridResult, outputs: TrimOutputs) -> dict[str, Any]:
    """The Parquet table and the metrics, atomically; returns the metrics."""
    params, grid = result.params, result.grid
    metadata = {
        "producer": f"pilotcore {__version__} trim",
        "aircraft": params.name,
        "aircraft_params_hash": params.content_hash(),
        "aircraft_params": params.to_dict(),
        "grid": {"vt_fps": list(grid.vt_fps), "h_ft": list(grid.h_ft)},
    }
    write_parquet(to_table(result.trims), outputs.table, metadata)
    summary = result.metrics()
    write_json(summary, outputs.metrics)
    return summary
