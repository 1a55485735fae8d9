"""The demonstration / rollout table (a contract of the product): the paper's 18 columns, float64.

One row per sample: time, the 12 flight states, the normal load factor and the four controls. Rollouts
add ``rollout_id`` and, where they apply, the reference rates and the switching parameter lambda.
"""

from __future__ import annotations

from enum import IntEnum

import pyarrow as pa


class ObsIndex(IntEnum):
    """Column of an observation array; the same order as :data:`OBSERVATION_COLUMNS`."""

    T_S = 0
    VT_FPS = 1
    ALPHA_RAD = 2
    BETA_RAD = 3
    PHI_RAD = 4
    THETA_RAD = 5
    PSI_RAD = 6
    P_RPS = 7
    Q_RPS = 8
    R_RPS = 9
    PN_FT = 10
    PE_FT = 11
    H_FT = 12
    NZ_G = 13
    THROTTLE = 14
    ELEVATOR_DEG = 15
    AILERON_DEG = 16
    RUDDER_DEG = 17


OBSERVATION_COLUMNS: tuple[str, ...] = tuple(c.name.lower() for c in ObsIndex)
N_OBSERVATION_COLUMNS = len(OBSERVATION_COLUMNS)
CONTROL_INPUT_COLUMNS: tuple[str, ...] = ("t_s", "throttle", "elevator_deg", "aileron_deg", "rudder_deg")
"""Columns of an open-loop control time series (``pilot sim --inputs``)."""
REFERENCE_COLUMNS: tuple[str, ...] = ("p_ref_rps", "q_ref_rps", "r_ref_rps", "lambda")

UNITS: dict[str, str] = {
    "t_s": "s",
    "vt_fps": "ft/s",
    "alpha_rad": "rad",
    "beta_rad": "rad",
    "phi_rad": "rad",
    "theta_rad": "rad",
    "psi_rad": "rad",
    "p_rps": "rad/s",
    "q_rps": "rad/s",
    "r_rps": "rad/s",
    "pn_ft": "ft",
    "pe_ft": "ft",
    "h_ft": "ft",
    "nz_g": "g",
    "throttle": "0-1",
    "elevator_deg": "deg",
    "aileron_deg": "deg",
    "rudder_deg": "deg",
}

OBSERVATION_SCHEMA = pa.schema([pa.field(name, pa.float64(), nullable=False) for name in OBSERVATION_COLUMNS])
