"""One departure rule for every backend and stage: NaN, too slow, beyond the tables, below sea level."""

from __future__ import annotations

import numpy as np
import pytest

from pilotcore.aircraft.envelope import departure_reason
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex

pytestmark = pytest.mark.unit


def _row(**values: float) -> np.ndarray:
    row = np.zeros(N_OBSERVATION_COLUMNS)
    row[ObsIndex.VT_FPS], row[ObsIndex.H_FT] = 700.0, 15_000.0
    for name, value in values.items():
        row[ObsIndex[name.upper()]] = value
    return row


def test_departure_reasons() -> None:
    assert departure_reason(_row()) == ""
    assert departure_reason(_row(q_rps=np.nan)) == "departed: state is not finite"
    assert departure_reason(_row(vt_fps=120.0)).startswith("departed: airspeed 120.0 ft/s below 150")
    assert departure_reason(_row(alpha_rad=np.radians(50.0))).startswith("departed: alpha 50 deg beyond 45")
    assert departure_reason(_row(h_ft=-5.0)) == "departed: below sea level"
    # The open-loop replay's looser limits.
    assert departure_reason(_row(vt_fps=120.0, alpha_rad=np.radians(50.0)), 50.0, 90.0) == ""
