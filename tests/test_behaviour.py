"""Behaviour tier: responses that must hold whatever the exact numbers are."""

from __future__ import annotations

import numpy as np
import pytest

from pilotcore.aircraft import reference
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft, normalise_controls, replay
from pilotcore.aircraft.state import StateIndex
from pilotcore.aircraft.trim import trim

pytestmark = pytest.mark.physics

LATERAL = [StateIndex.BETA_RAD, StateIndex.PHI_RAD, StateIndex.PSI_RAD, StateIndex.P_RPS, StateIndex.R_RPS,
           StateIndex.PE_FT]
LONGITUDINAL = [StateIndex.VT_FPS, StateIndex.ALPHA_RAD, StateIndex.THETA_RAD, StateIndex.Q_RPS,
                StateIndex.PN_FT, StateIndex.H_FT]


DOUBLET = np.array([0.0, 0.0, 0.1, 0.05])  # aileron and rudder, normalised, for 0.5 s; then 1 s free


def _fly_lateral_doublet(sign: float) -> np.ndarray:
    params = AircraftParams()
    trims = trim(params, 600.0, 10_000.0)
    aircraft = SourceAircraft(params)
    aircraft.reset(trims)
    base = normalise_controls(trims.controls, trims.params)
    aircraft.step(base + sign * DOUBLET, n_steps=50)
    aircraft.step(base, n_steps=100)
    return aircraft.state[0]


def _fly_reference_doublet(sign: float) -> np.ndarray:
    params = AircraftParams(engine_momentum_slugft2ps=0.0)
    trims = trim(params, 600.0, 10_000.0)
    x, u = trims.states[0].tolist(), trims.controls[0]
    limits = np.array([1.0, params.elevator_limit_deg, params.aileron_limit_deg, params.rudder_limit_deg])
    for k in range(150):
        command = (u + sign * DOUBLET * limits) if k < 50 else u
        x = reference.rk4_step(x, command.tolist(), params, 0.01)
    return np.array(x)


def test_mirrored_input_gives_exactly_mirrored_response_with_symmetric_data(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the control-derivative tables made even in beta and no engine gyroscopic moment (the two
    asymmetries of the real aircraft), the model is mirror-symmetric to rounding."""
    for name in ("_DLDA_TABLE", "_DLDR_TABLE", "_DNDA_TABLE", "_DNDR_TABLE"):
        table = np.array(getattr(reference, name))
        monkeypatch.setattr(reference, name, (0.5 * (table + table[::-1])).tolist())
    right, left = _fly_reference_doublet(+1.0), _fly_reference_doublet(-1.0)
    for i in LATERAL:
        assert abs(right[i]) > 1e-3, StateIndex(i).name
        assert right[i] == pytest.approx(-left[i], rel=1e-9, abs=1e-12), StateIndex(i).name
    for i in LONGITUDINAL:
        assert right[i] == pytest.approx(left[i], rel=1e-9, abs=1e-12), StateIndex(i).name


def test_mirrored_aileron_rudder_gives_mirrored_lateral_response() -> None:
    """With the book's data the mirror is close but not exact: the TP-1538 control-derivative tables are not
    even in beta and the engine's angular momentum couples pitch and yaw. Measured: lateral states within
    2.5 %, longitudinal within 0.4 % (q: 1.6 %)."""
    right, left = _fly_lateral_doublet(+1.0), _fly_lateral_doublet(-1.0)
    for i in LATERAL:
        assert abs(right[i]) > 1e-3, StateIndex(i).name  # the input really moved the aircraft
        # measured worst: r 2.54 %, p 1.05 %; regression check with ~20 % headroom
        assert right[i] == pytest.approx(-left[i], rel=0.03), StateIndex(i).name
    for i in LONGITUDINAL:
        # measured worst: q 1.65 %, theta 0.38 %, alpha 0.22 %; regression check with ~20 % headroom
        assert right[i] == pytest.approx(left[i], rel=0.02, abs=1e-3), StateIndex(i).name


def test_heavier_aircraft_trims_at_higher_alpha_and_throttle() -> None:
    weights = [18_000.0, 20_490.446, 24_000.0, 28_000.0]
    alphas, throttles = [], []
    for w in weights:
        result = trim(AircraftParams(weight_lbf=w), 600.0, 15_000.0)
        assert result.converged[0], result.reasons[0]
        alphas.append(result.states[0, StateIndex.ALPHA_RAD])
        throttles.append(result.controls[0, 0])
    assert np.all(np.diff(alphas) > 0.0), alphas
    assert np.all(np.diff(throttles) > 0.0), throttles


def test_open_loop_replay_is_deterministic() -> None:
    params = AircraftParams()
    trims = trim(params, 700.0, 15_000.0)
    t = np.arange(0.0, 5.0, 0.02)
    controls = np.repeat(trims.controls, t.size, axis=0)
    controls[50:75, 1] -= 3.0
    controls[100:110, 2] += 5.0
    first = replay(SourceAircraft(params), trims, t, controls)
    second = replay(SourceAircraft(params), trims, t, controls)
    assert first.tobytes() == second.tobytes()
    assert np.abs(first[-1, 1:13] - first[0, 1:13]).max() > 1.0  # the inputs did something


def test_batch_members_are_independent() -> None:
    """Aircraft i of a batch flies exactly as it would alone (no cross-talk in the kernels)."""
    params = AircraftParams()
    trims = trim(params, [650.0, 750.0, 850.0], 15_000.0)
    batch = SourceAircraft(params)
    batch.reset(trims)
    commands = normalise_controls(trims.controls, trims.params) + np.array([[0.1, -0.05, 0.02, 0.0]])
    batch.step(commands, n_steps=150)
    for i in range(3):
        alone = SourceAircraft(params)
        alone.reset(trim(params, trims.states[i, 0], 15_000.0))
        alone.step(commands[i : i + 1], n_steps=150)
        assert alone.state[0].tobytes() == batch.state[i].tobytes()
