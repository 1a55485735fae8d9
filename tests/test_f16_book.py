"""Physics tier: the source F-16 against the published numbers of Stevens & Lewis (Appendix A, NASA TP-1538)."""

from __future__ import annotations

import numpy as np
import pytest

from pilotcore.aircraft import f16, reference
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft, normalise_controls
from pilotcore.aircraft.state import StateIndex
from pilotcore.aircraft.trim import trim
from pilotcore.units import DEG_PER_RAD

pytestmark = pytest.mark.physics

# Table 3.5-2: one derivative evaluation at xcg = 0.4.
X_352 = [500.0, 0.5, -0.2, -1.0, 1.0, -1.0, 0.7, -0.8, 0.9, 1000.0, 900.0, 10000.0, 90.0]
U_352 = [0.9, 20.0, -15.0, -20.0]
XDOT_352 = [
    -75.23724, -0.8813491, -0.4759990, 2.505734, 0.3250820, 2.145926, 12.62679, 0.9649671,
    0.5809759, 342.4439, -266.7707, 248.1241, -58.68999,
]
# The three angular accelerations differ from the printed values by 0.6e-4 to 2.0e-4 relative (see the
# README, "Validation"): every other component matches to 3e-7.
MOMENT_ROWS = (StateIndex.P_RPS, StateIndex.Q_RPS, StateIndex.R_RPS)
MOMENT_RTOL = 2.5e-4


def _book_xdot_batched() -> np.ndarray:
    params = AircraftParams(xcg_cbar=0.4)
    x = np.array([X_352 + U_352[1:]])  # actuators sitting at the surface positions of the table
    xd, nz = np.zeros((1, 16)), np.zeros(1)
    f16.derivatives_batch(x, np.array([U_352]), f16.params_matrix(params.as_vector(), 1), xd, nz)
    return xd[0, :13]


@pytest.mark.parametrize("path", ["reference", "batched"])
def test_table_3_5_2_derivatives(path: str) -> None:
    if path == "reference":
        xdot = np.array(reference.book_derivatives(X_352, U_352, AircraftParams(xcg_cbar=0.4))[0])
    else:
        xdot = _book_xdot_batched()
    expected = np.array(XDOT_352)
    rel = np.abs(xdot - expected) / np.abs(expected)
    forces = [i for i in range(13) if i not in MOMENT_ROWS]
    assert np.all(rel[forces] < 1e-5), dict(zip(forces, rel[forces], strict=True))
    assert np.all(rel[list(MOMENT_ROWS)] < MOMENT_RTOL), rel[list(MOMENT_ROWS)]


def _printed_tolerance(printed: str) -> float:
    """Half a unit in the last printed digit of a table entry."""
    digits = printed.split(".")[1] if "." in printed else ""
    digits = digits.split("e")[0]
    exponent = int(printed.split("e")[1]) if "e" in printed else 0
    return 0.5 * 10.0 ** (exponent - len(digits))


def _assert_printed(value: float, printed: str, what: str) -> None:
    assert abs(value - float(printed)) <= _printed_tolerance(printed) + 1e-12, f"{what}: {value} vs {printed}"


TABLE_3_6_3_LEVEL = [  # xcg, throttle, elevator, alpha (= theta)
    (0.35, "0.1385", "-0.7588", "0.03691"),
    (0.30, "0.1485", "-1.931", "0.03936"),
    (0.38, "0.1325", "-0.05590", "0.03544"),
]


@pytest.mark.parametrize(("xcg", "throttle", "elevator", "alpha"), TABLE_3_6_3_LEVEL)
def test_table_3_6_3_level(xcg: float, throttle: str, elevator: str, alpha: str) -> None:
    result = trim(AircraftParams(), 502.0, 0.0, xcg_cbar=xcg)
    assert result.converged[0], result.reasons[0]
    x, u = result.states[0], result.controls[0]
    _assert_printed(u[0], throttle, "throttle")
    _assert_printed(u[1], elevator, "elevator")
    _assert_printed(x[StateIndex.ALPHA_RAD], alpha, "alpha")
    _assert_printed(x[StateIndex.THETA_RAD], alpha, "theta")
    assert abs(u[2]) < 1e-9 and abs(u[3]) < 1e-9 and abs(x[StateIndex.BETA_RAD]) < 1e-9


def test_table_3_6_3_coordinated_turn() -> None:
    result = trim(AircraftParams(), 502.0, 0.0, xcg_cbar=0.30, turn_rate_rps=0.3)
    assert result.converged[0], result.reasons[0]
    x, u = result.states[0], result.controls[0]
    for value, printed, what in [
        (u[0], "0.8499", "throttle"),
        (u[1], "-6.256", "elevator"),
        (u[3], "-0.4218", "rudder"),
        (x[StateIndex.ALPHA_RAD], "0.2485", "alpha"),
        (x[StateIndex.BETA_RAD], "4.8e-4", "beta"),
        (x[StateIndex.PHI_RAD], "1.367", "phi"),
        (x[StateIndex.THETA_RAD], "0.05185", "theta"),
        (x[StateIndex.P_RPS], "-0.01555", "p"),
        (x[StateIndex.Q_RPS], "0.2934", "q"),
        (x[StateIndex.R_RPS], "0.06071", "r"),
    ]:
        _assert_printed(value, printed, what)
    # The aileron is the one figure off in the last printed digit (0.09889 against 0.09891): the same
    # small rolling-moment gap as in Table 3.5-2. Two units of the last digit, measured and documented.
    assert abs(u[2] - 0.09891) < 3e-5


TABLE_3_6_2 = [  # vt, throttle, alpha (deg), elevator (deg)
    (130, "0.816", "45.6", "20.1"),
    (140, "0.736", "40.3", "-1.36"),
    (150, "0.619", "34.6", "0.173"),
    (170, "0.464", "27.2", "0.621"),
    (200, "0.287", "19.7", "0.723"),
    (260, "0.148", "11.6", "-0.09"),
    (300, "0.122", "8.49", "-0.591"),
    (350, "0.107", "5.87", "-0.539"),
    (400, "0.108", "4.16", "-0.591"),
    (440, "0.113", "3.19", "-0.671"),
    (500, "0.137", "2.14", "-0.756"),
    (540, "0.16", "1.63", "-0.798"),
    (600, "0.2", "1.04", "-0.846"),
    (640, "0.23", "0.742", "-0.871"),
    (700, "0.282", "0.382", "-0.9"),
    (800, "0.378", "-0.045", "-0.943"),
]


def test_table_3_6_2_every_row() -> None:
    """All 16 rows trimmed in one batch; every printed figure matched (the 130 ft/s row included)."""
    vts = [row[0] for row in TABLE_3_6_2]
    result = trim(AircraftParams(), vts, 0.0)
    for i, (vt, throttle, alpha_deg, elevator) in enumerate(TABLE_3_6_2):
        assert result.residual[i] < 1e-9, (vt, result.reasons[i])
        _assert_printed(result.controls[i, 0], throttle, f"{vt} ft/s throttle")
        _assert_printed(result.states[i, StateIndex.ALPHA_RAD] * DEG_PER_RAD, alpha_deg, f"{vt} ft/s alpha")
        _assert_printed(result.controls[i, 1], elevator, f"{vt} ft/s elevator")
    # 130 ft/s needs alpha 45.6 deg, past the last table breakpoint: flagged, not silently accepted.
    assert not result.converged[0] and "outside the aerodynamic tables" in result.reasons[0]
    assert result.converged[1:].all()


EXAMPLE_3_6_2_X = [502.0, 0.2392628, 5.061803e-4, 1.366289, 0.05000808, 0.2340769, -0.01499617, 0.2933811,
                   0.06084932, 0.0, 0.0, 0.0, 64.12363]
EXAMPLE_3_6_2_U = [0.8349601, -1.481766, 0.09553108, -0.4118124]


def test_example_3_6_2_is_a_steady_turn_of_the_model() -> None:
    """The published turn is an equilibrium of this model and our trimmer finds it again."""
    x = np.array([EXAMPLE_3_6_2_X + EXAMPLE_3_6_2_U[1:]])
    xd, nz = np.zeros((1, 16)), np.zeros(1)
    params = f16.params_matrix(AircraftParams().as_vector(), 1)
    f16.derivatives_batch(x, np.array([EXAMPLE_3_6_2_U]), params, xd, nz)
    trimmed_rates = xd[0, [StateIndex.VT_FPS, StateIndex.ALPHA_RAD, StateIndex.BETA_RAD,
                           StateIndex.P_RPS, StateIndex.Q_RPS, StateIndex.R_RPS]]
    assert np.max(np.abs(trimmed_rates)) < 1e-5
    assert xd[0, StateIndex.PSI_RAD] == pytest.approx(0.3, abs=1e-6)
    again = trim(AircraftParams(), 502.0, 0.0, turn_rate_rps=0.3)
    np.testing.assert_allclose(again.states[0, [1, 3, 4, 6, 7, 8]], np.array(EXAMPLE_3_6_2_X)[[1, 3, 4, 6, 7, 8]],
                               rtol=2e-6)
    np.testing.assert_allclose(again.controls[0, [0, 1, 3]], np.array(EXAMPLE_3_6_2_U)[[0, 1, 3]], rtol=1e-5)


def hold_example_turn(duration_s: float, step_s: float = 1.0) -> np.ndarray:
    """Fly the published turn state with its controls; returns the state once per ``step_s``."""
    params = AircraftParams()
    aircraft = SourceAircraft(params)
    commands = normalise_controls(np.array([EXAMPLE_3_6_2_U]), f16.params_matrix(params.as_vector(), 1))
    aircraft.reset_states(np.array([EXAMPLE_3_6_2_X + EXAMPLE_3_6_2_U[1:]]), commands)
    states = [aircraft.state[0]]
    for _ in range(round(duration_s / step_s)):
        aircraft.step(commands, n_steps=round(step_s / aircraft.dt_s))
        states.append(aircraft.state[0])
    return np.array(states)


def test_example_3_6_2_held_180_s() -> None:
    """Held open loop for 180 s. Measured: steady for the first 10 s (drift 0.008 ft/s, 0.014 ft), then an
    unstable speed-altitude mode of this trim (eigenvalue +0.58 1/s) takes it away: +370 ft/s and
    +5,400 ft at 180 s. The assertions pin both facts, so a change in either shows up."""
    states = hold_example_turn(180.0)
    early = states[:11]
    assert np.max(np.abs(early[:, StateIndex.VT_FPS] - 502.0)) < 0.01
    assert np.max(np.abs(early[:, StateIndex.H_FT])) < 0.02
    turn_rate = np.diff(early[:, StateIndex.PSI_RAD])
    np.testing.assert_allclose(turn_rate, 0.3, rtol=2e-4)
    assert np.all(np.isfinite(states))
    # The divergence reported in README; measured max |vt - 502| = 395 ft/s (+370 ft/s, +5,430 ft at 180 s).
    assert 340.0 < np.max(np.abs(states[:, StateIndex.VT_FPS] - 502.0)) < 450.0  # regression check, ~+-14 %
