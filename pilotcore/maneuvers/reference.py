"""Reference extraction: the P, Q, R (and throttle) a demonstration asks the NDI expert to track.

The demo's body rates are smoothed with a zero-phase Gaussian kernel (standard deviation ``smoothing_s``,
edges reflected, so no lag is added and the pilot's tremor is removed), then resampled by linear
interpolation to the control period of the source simulation; the rate derivatives (the NDI's feed-forward)
are central differences of the smoothed, resampled rates.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from pilotcore.data.demos import read_demo
from pilotcore.data.io import write_parquet
from pilotcore.data.schema import REFERENCE_TABLE_COLUMNS, ObsIndex, ReferenceIndex

FloatArray = npt.NDArray[np.float64]
_TRACKED = ((ReferenceIndex.P_REF_RPS, ObsIndex.P_RPS), (ReferenceIndex.Q_REF_RPS, ObsIndex.Q_RPS),
            (ReferenceIndex.R_REF_RPS, ObsIndex.R_RPS), (ReferenceIndex.THROTTLE_REF, ObsIndex.THROTTLE))
"""Each reference column and the demonstration column it is extracted from."""
_DERIVATIVES = ((ReferenceIndex.P_REF_RPS, ReferenceIndex.P_DOT_REF_RPS2),
                (ReferenceIndex.Q_REF_RPS, ReferenceIndex.Q_DOT_REF_RPS2),
                (ReferenceIndex.R_REF_RPS, ReferenceIndex.R_DOT_REF_RPS2))
"""Each reference rate and the column of its derivative."""


@dataclass(frozen=True)
class ReferenceConfig:
    """``params.yaml: references``."""

    smoothing_s: float = 0.1
    """Standard deviation of the zero-phase Gaussian kernel the demo's rates and throttle are smoothed with, s
    (0: no smoothing)."""
    dt_s: float = 0.01
    """Resampling period: the control period of the source simulation, s."""


def gaussian_smooth(signal: FloatArray, sample_dt_s: float, sigma_s: float) -> FloatArray:
    """Zero-phase Gaussian smoothing with reflected edges (sigma 0 returns the signal)."""
    if sigma_s <= 0.0:
        return signal.copy()
    half = max(1, int(np.ceil(4.0 * sigma_s / sample_dt_s)))
    offsets = np.arange(-half, half + 1) * sample_dt_s
    kernel = np.exp(-0.5 * (offsets / sigma_s) ** 2)
    kernel /= kernel.sum()
    padded = np.pad(signal, half, mode="reflect")
    return np.convolve(padded, kernel, mode="valid")


def extract(observations: FloatArray, config: ReferenceConfig) -> FloatArray:
    """(M, 8) reference rows in :class:`ReferenceIndex` order on a grid of ``config.dt_s``."""
    t = observations[:, ObsIndex.T_S]
    sample_dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1] + 1e-9, config.dt_s)
    out = np.empty((grid.size, len(REFERENCE_TABLE_COLUMNS)))
    out[:, ReferenceIndex.T_S] = grid
    for k, column in _TRACKED:
        out[:, k] = np.interp(grid, t, gaussian_smooth(observations[:, column], sample_dt, config.smoothing_s))
    for rate, derivative in _DERIVATIVES:
        out[:, derivative] = np.gradient(out[:, rate], grid)
    return out


def to_table(reference: FloatArray) -> pa.Table:
    return pa.table({name: reference[:, i] for i, name in enumerate(REFERENCE_TABLE_COLUMNS)})


def write_references(demo_paths: list[Path], out_dir: Path, config: ReferenceConfig, limits: Any) -> list[Path]:
    """Extract and write the references of every demo (``<out_dir>/<demo stem>.parquet``), with metadata."""

    written = []
    for path in sorted(demo_paths):
        observations, meta = read_demo(path, limits)
        reference = extract(observations, config)
        out = out_dir / f"{path.stem}.parquet"
        write_parquet(to_table(reference), out, {
            "demo": path.name, "maneuver": meta.get("maneuver"), "trim": meta.get("trim"),
            "aircraft": meta.get("aircraft"), "producer": "pilot references",
            "smoothing_s": config.smoothing_s, "dt_s": config.dt_s,
        })
        written.append(out)
    return written


PAPER_TRIM = (750.0, 15000.0)
"""The paper's demonstration trim (vt_fps, h_ft): 750 ft/s at 15,000 ft. The paper's tables are flown from it,
the synthetic pilot's gains were tuned at it and the simulator benchmarks trim there."""


def reference_path(references_dir: Path, trim: tuple[float, float], maneuver: str) -> Path:
    """The reference file of ``maneuver`` extracted from the demo flown at ``trim`` (vt_fps, h_ft)."""
    return references_dir / f"{demo_name(maneuver, *trim)}.parquet"


def load_reference(path: Path) -> FloatArray:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    return np.column_stack([table.column(c).to_numpy() for c in REFERENCE_TABLE_COLUMNS])


def demo_name(maneuver_id: str, vt_fps: float, h_ft: float) -> str:
    return f"{maneuver_id}_vt{vt_fps:g}_h{h_ft:g}"
