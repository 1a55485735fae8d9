"""The demonstration / rollout table (a contract of the product): the paper's 18 columns, float64.

One row per sample: time, the 12 flight states, the normal load factor and the four controls. Rollouts
add ``rollout_id`` and, where they apply, the reference rates and the switching parameter lambda
(:class:`RolloutIndex`). A maneuver's reference, what a rollout flies along, has a layout of its own
(:class:`ReferenceIndex`).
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
OBSERVATION_COMMANDS = slice(int(ObsIndex.THROTTLE), int(ObsIndex.RUDDER_DEG) + 1)
"""The four control columns of an observation row: throttle, then elevator, aileron and rudder in deg."""
CONTROL_INPUT_COLUMNS: tuple[str, ...] = ("t_s", "throttle", "elevator_deg", "aileron_deg", "rudder_deg")
"""Columns of an open-loop control time series (``pilot sim --inputs``)."""


class RolloutIndex(IntEnum):
    """Column of a rollout array after its 18 observation columns (:class:`ObsIndex`): the reference rates the
    aircraft was flown along and lambda (1 where the learner flew, 0 where the expert did); a C-DAgger table
    carries the expert's labels (its commands in the control columns' units) after those."""

    P_REF_RPS = N_OBSERVATION_COLUMNS
    Q_REF_RPS = N_OBSERVATION_COLUMNS + 1
    R_REF_RPS = N_OBSERVATION_COLUMNS + 2
    LAMBDA = N_OBSERVATION_COLUMNS + 3
    LABEL_THROTTLE = N_OBSERVATION_COLUMNS + 4
    LABEL_ELEVATOR_DEG = N_OBSERVATION_COLUMNS + 5
    LABEL_AILERON_DEG = N_OBSERVATION_COLUMNS + 6
    LABEL_RUDDER_DEG = N_OBSERVATION_COLUMNS + 7


REFERENCE_COLUMNS: tuple[str, ...] = tuple(c.name.lower() for c in RolloutIndex if c <= RolloutIndex.LAMBDA)
"""The columns a rollout adds to the observation columns: ``p_ref_rps, q_ref_rps, r_ref_rps, lambda``."""
LABEL_COLUMNS: tuple[str, ...] = tuple(c.name.lower() for c in RolloutIndex if c > RolloutIndex.LAMBDA)
"""The expert's labels a C-DAgger table adds after :data:`REFERENCE_COLUMNS`."""
N_ROLLOUT_COLUMNS = int(RolloutIndex.LAMBDA) + 1
"""Width of a rollout array: the observation columns and :data:`REFERENCE_COLUMNS`."""
N_LABELLED_COLUMNS = int(RolloutIndex.LABEL_RUDDER_DEG) + 1
"""Width of a C-DAgger table: a rollout's columns and :data:`LABEL_COLUMNS`."""
ROLLOUT_REFERENCE_RATES = slice(int(RolloutIndex.P_REF_RPS), int(RolloutIndex.R_REF_RPS) + 1)
"""The P, Q, R reference columns of a rollout row, rad/s."""
ROLLOUT_LABELS = slice(int(RolloutIndex.LABEL_THROTTLE), int(RolloutIndex.LABEL_RUDDER_DEG) + 1)
"""The four label columns of a C-DAgger row, in the order of :data:`OBSERVATION_COMMANDS`."""


class ReferenceIndex(IntEnum):
    """Column of a reference array (:mod:`pilotcore.maneuvers.reference`): on the control grid, the P, Q, R and
    throttle a demonstration asks the expert to track, then the derivatives of the rates (its feed-forward)."""

    T_S = 0
    P_REF_RPS = 1
    Q_REF_RPS = 2
    R_REF_RPS = 3
    THROTTLE_REF = 4
    P_DOT_REF_RPS2 = 5
    Q_DOT_REF_RPS2 = 6
    R_DOT_REF_RPS2 = 7


REFERENCE_TABLE_COLUMNS: tuple[str, ...] = tuple(c.name.lower() for c in ReferenceIndex)
"""The columns of a reference file, in :class:`ReferenceIndex` order."""
REFERENCE_RATES = slice(int(ReferenceIndex.P_REF_RPS), int(ReferenceIndex.R_REF_RPS) + 1)
"""The P, Q, R reference columns of a reference row, rad/s."""
REFERENCE_RATE_DERIVATIVES = slice(int(ReferenceIndex.P_DOT_REF_RPS2), int(ReferenceIndex.R_DOT_REF_RPS2) + 1)
"""The P_dot, Q_dot, R_dot reference columns of a reference row, rad/s^2."""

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
