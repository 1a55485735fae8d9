"""The one named state layout of the source aircraft, and the control layout.

The first 13 states are the book's ``x = [vt, alpha, beta, phi, theta, psi, p, q, r, pn, pe, h, pow]``
(Stevens & Lewis, Appendix A); the last three are the positions of the first-order surface actuators.
"""

from __future__ import annotations

from enum import IntEnum


class StateIndex(IntEnum):
    """Column of a state array ``x[:, StateIndex.ALPHA_RAD]``; units are in the names."""

    VT_FPS = 0
    ALPHA_RAD = 1
    BETA_RAD = 2
    PHI_RAD = 3
    THETA_RAD = 4
    PSI_RAD = 5
    P_RPS = 6
    Q_RPS = 7
    R_RPS = 8
    PN_FT = 9
    PE_FT = 10
    H_FT = 11
    POW_PCT = 12
    ELEVATOR_DEG = 13
    AILERON_DEG = 14
    RUDDER_DEG = 15


class ControlIndex(IntEnum):
    """Column of a control array: throttle in [0, 1], surfaces in degrees (the book's ``u``)."""

    THROTTLE = 0
    ELEVATOR_DEG = 1
    AILERON_DEG = 2
    RUDDER_DEG = 3


N_BOOK_STATES = 13
N_STATES = len(StateIndex)
N_CONTROLS = len(ControlIndex)
STATE_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in StateIndex)
CONTROL_NAMES: tuple[str, ...] = tuple(c.name.lower() for c in ControlIndex)
