"""Trim: batched, and honest about the points that cannot be trimmed."""

from __future__ import annotations

import numpy as np
import pytest

from pilotcore.aircraft import f16
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.state import StateIndex
from pilotcore.aircraft.trim import TRIM_TOLERANCE, trim
from pilotcore.errors import TrimError

pytestmark = pytest.mark.physics


def test_untrimmable_points_are_reported_with_their_reason() -> None:
    vt = [100.0, 400.0, 600.0, 1200.0, 750.0]
    h = [0.0, 50_000.0, 60_000.0, 0.0, 15_000.0]
    result = trim(AircraftParams(), vt, h)
    assert result.converged.tolist() == [False, False, False, False, True]
    assert "below the stall speed" in result.reasons[0]
    assert "not enough thrust" in result.reasons[1]
    assert "above the engine tables" in result.reasons[2]
    assert "beyond the engine tables" in result.reasons[3]
    assert result.reasons[4] == ""
    with pytest.raises(TrimError, match=r"vt=100 ft/s h=0 ft: alpha 45\.1 deg"):
        result.require_all()


def test_batched_trim_is_an_equilibrium_of_the_model() -> None:
    vt = np.repeat(np.arange(600.0, 901.0, 50.0), 3)
    h = np.tile([10_000.0, 15_000.0, 20_000.0], 7)
    result = trim(AircraftParams(), vt, h)
    assert result.converged.all()
    xd, nz = np.zeros_like(result.states), np.zeros(len(result))
    f16.derivatives_batch(result.states, result.controls, result.params, xd, nz)
    rates = xd[:, [StateIndex.VT_FPS, StateIndex.ALPHA_RAD, StateIndex.BETA_RAD,
                   StateIndex.P_RPS, StateIndex.Q_RPS, StateIndex.R_RPS]]
    assert np.max(np.abs(rates)) < TRIM_TOLERANCE
    np.testing.assert_allclose(xd[:, StateIndex.H_FT], 0.0, atol=1e-9)  # level
    np.testing.assert_allclose(nz, 1.0, atol=2e-3)  # measured max |nz - 1| = 1.58e-3; regression check


def test_pull_up_and_turn_trims() -> None:
    pull = trim(AircraftParams(), 700.0, 15_000.0, pull_up_rate_rps=0.1)
    turn = trim(AircraftParams(), 700.0, 15_000.0, turn_rate_rps=0.1)
    assert pull.converged[0] and turn.converged[0]
    assert pull.states[0, StateIndex.Q_RPS] == pytest.approx(0.1)
    assert pull.states[0, StateIndex.PHI_RAD] == 0.0
    level = trim(AircraftParams(), 700.0, 15_000.0)
    assert pull.states[0, StateIndex.ALPHA_RAD] > level.states[0, StateIndex.ALPHA_RAD]
    assert turn.states[0, StateIndex.PHI_RAD] > 0.5


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"vt_fps": -5.0, "h_ft": 0.0}, "vt_fps"),
        ({"vt_fps": [500.0, 600.0], "h_ft": [0.0, 0.0, 0.0]}, "shape mismatch"),
        ({"vt_fps": 500.0, "h_ft": float("nan")}, "h_ft"),
        ({"vt_fps": 500.0, "h_ft": 0.0, "xcg_cbar": 1.5}, "xcg_cbar"),
    ],
)
def test_bad_trim_requests(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        trim(AircraftParams(), **kwargs)  # type: ignore[arg-type]
