"""Departure from controlled flight, judged from the 18-column observation of any aircraft backend."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pilotcore.data.schema import ObsIndex
from pilotcore.units import DEG_PER_RAD

MIN_AIRSPEED_FPS = 150.0
MAX_ALPHA_DEG = 45.0
"""The last alpha breakpoint of the aerodynamic tables: beyond it the model only extrapolates."""


def departure_reason(obs: npt.NDArray[np.float64], min_airspeed_fps: float = MIN_AIRSPEED_FPS,
                     max_alpha_deg: float = MAX_ALPHA_DEG) -> str:
    """Why one observation row has departed controlled flight, or "" if it has not."""
    if not np.all(np.isfinite(obs)):
        return "departed: state is not finite"
    if obs[ObsIndex.VT_FPS] < min_airspeed_fps:
        return f"departed: airspeed {obs[ObsIndex.VT_FPS]:.1f} ft/s below {min_airspeed_fps:g} ft/s"
    alpha_deg = obs[ObsIndex.ALPHA_RAD] * DEG_PER_RAD
    if abs(alpha_deg) > max_alpha_deg:
        return f"departed: alpha {alpha_deg:.0f} deg beyond {max_alpha_deg:g} deg"
    if obs[ObsIndex.H_FT] < 0.0:
        return "departed: below sea level"
    return ""


def departed(obs: npt.NDArray[np.float64], min_airspeed_fps: float = MIN_AIRSPEED_FPS,
             max_alpha_deg: float = MAX_ALPHA_DEG) -> npt.NDArray[np.bool_]:
    """Per row of a batch (N, 18): whether :func:`departure_reason` would give a reason (one vector test)."""
    return np.asarray(~np.isfinite(obs).all(axis=1) | (obs[:, ObsIndex.VT_FPS] < min_airspeed_fps)
                      | (np.abs(obs[:, ObsIndex.ALPHA_RAD] * DEG_PER_RAD) > max_alpha_deg)
                      | (obs[:, ObsIndex.H_FT] < 0.0))
