"""Design changes on the JSBSim target: surface authority, actuator lag and CG applied through the backend, the
change scaled by a factor, and the measured deviation of the dynamics that sets C_RL."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pilotcore.aircraft.change import Probe, differences, dynamics_deviation, rate_responses, scaled_change
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, TargetParams, model_mass_balance
from pilotcore.data.schema import ObsIndex
from pilotcore.errors import ConfigError
from pilotcore.stages.project import load_params

NOMINAL = TargetParams()
PROBE = Probe(seconds=1.5)


@pytest.fixture(scope="module")
def updated(repo_root: Path) -> TargetParams:
    return load_params(repo_root / "params.yaml").fleet.targets["updated_target"]


@pytest.mark.physics
def test_neutral_design_fields_fly_bit_for_bit_like_the_model() -> None:
    """Authority 1, no lag and no CG shift are the model itself (the same commands reach JSBSim)."""
    flights = []
    for params in (NOMINAL, dataclasses.replace(NOMINAL, elevator_authority=1.0, actuator_lag_s=0.0)):
        aircraft = JSBSimAircraft(params)
        aircraft.reset_to([750.0], [15000.0])
        command = aircraft.trim_commands + np.array([0.0, 0.05, -0.03, 0.02])
        for _ in range(50):
            aircraft.step(command, 2)
        flights.append(aircraft.observation())
    assert np.array_equal(flights[0], flights[1])


@pytest.mark.physics
def test_smaller_surfaces_need_more_command_to_trim_and_answer_less() -> None:
    """Half the aileron authority: the trim command holds level flight, and a step answers half as fast in
    roll at first (the same deflection would need twice the command)."""
    half = dataclasses.replace(NOMINAL, aileron_authority=0.5)
    rolls = {}
    for name, params in (("nominal", NOMINAL), ("half", half)):
        aircraft = JSBSimAircraft(params)
        first = aircraft.reset_to([750.0], [15000.0])
        command = aircraft.trim_commands
        aircraft.step(command, 100)
        held = aircraft.observation()
        assert abs(held[0, ObsIndex.P_RPS]) < 1e-3 and abs(held[0, ObsIndex.H_FT] - first[0, ObsIndex.H_FT]) < 5.0
        stepped = command + np.array([0.0, 0.0, 0.1, 0.0])
        aircraft.step(stepped, 30)
        rolls[name] = aircraft.observation()[0, ObsIndex.P_RPS] - held[0, ObsIndex.P_RPS]
    assert rolls["half"] / rolls["nominal"] == pytest.approx(0.5, abs=0.05)


@pytest.mark.physics
def test_actuator_lag_delays_the_response_and_cg_aft_changes_the_pitch_trim() -> None:
    responses = {name: rate_responses(params, PROBE) for name, params in
                 (("nominal", NOMINAL), ("lag", dataclasses.replace(NOMINAL, actuator_lag_s=0.1)))}
    early = round(0.1 / JSBSimAircraft(NOMINAL).dt_s)
    pitch = 0  # the elevator doublet, its Q response
    assert abs(responses["lag"][pitch, early, 1]) < 0.7 * abs(responses["nominal"][pitch, early, 1])
    aft = JSBSimAircraft(dataclasses.replace(NOMINAL, cg_aft_in=3.0))
    aft.reset_to([750.0], [15000.0])
    level = JSBSimAircraft(NOMINAL)
    level.reset_to([750.0], [15000.0])
    assert aft.trim_commands[0, 1] != pytest.approx(level.trim_commands[0, 1], abs=1e-4)


@pytest.mark.unit
def test_a_change_scaled_by_zero_one_and_half_is_the_target_the_updated_target_and_between(updated) -> None:  # type: ignore[no-untyped-def]
    assert scaled_change(NOMINAL, updated, 0.0) == NOMINAL
    assert scaled_change(NOMINAL, updated, 1.0) == updated
    changed = {name: (a, b) for name, a, b in differences(NOMINAL, updated)}
    assert changed["empty_weight_lbf"] == (17400.0, 21526.0) and changed["aileron_authority"] == (1.0, 0.45)
    assert "rudder_authority" not in changed
    half = scaled_change(NOMINAL, updated, 0.5)
    own = model_mass_balance("f16")
    assert half.empty_weight_lbf == pytest.approx((own["emptywt"] + updated.empty_weight_lbf) / 2)
    assert half.ixz_slugft2 == pytest.approx((own["ixz"] + updated.ixz_slugft2) / 2)
    assert half.aileron_authority == pytest.approx((1.0 + updated.aileron_authority) / 2)
    assert half.actuator_lag_s == pytest.approx(updated.actuator_lag_s / 2)
    with pytest.raises(ConfigError, match="between two parameter sets of one model"):
        scaled_change(NOMINAL, dataclasses.replace(updated, model="f15"), 0.5)
    with pytest.raises(ConfigError, match="aileron_authority: must be in"):
        scaled_change(NOMINAL, dataclasses.replace(NOMINAL, aileron_authority=0.2), 2.0)


@pytest.mark.physics
def test_the_measured_deviation_is_zero_for_the_same_aircraft_and_grows_with_the_change(updated) -> None:  # type: ignore[no-untyped-def]
    assert dynamics_deviation(NOMINAL, NOMINAL, PROBE)["deviation"] == 0.0
    half = dynamics_deviation(NOMINAL, dataclasses.replace(NOMINAL, aileron_authority=0.5), PROBE)
    assert half["aileron"] == pytest.approx(0.5, abs=0.02) and half["elevator"] == 0.0 == half["rudder"]
    sizes = [dynamics_deviation(NOMINAL, scaled_change(NOMINAL, updated, s), PROBE)["deviation"]
             for s in (0.25, 0.5, 1.0)]
    assert 0.0 < sizes[0] < sizes[1] < sizes[2]
