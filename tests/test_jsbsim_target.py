"""The JSBSim target behind the common interface: a black box that is similar to the source, not equal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, TargetParams
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.errors import ConfigError, PilotcoreError
from pilotcore.stages.project import load_params


@pytest.fixture(scope="module")
def project(repo_root: Path):  # type: ignore[no-untyped-def]
    return load_params(repo_root / "params.yaml")


@pytest.mark.physics
def test_target_and_source_trim_differently_but_alike(project) -> None:  # type: ignore[no-untyped-def]
    source = make_aircraft("source", project.fleet).reset_to(502.0, 10_000.0)[0]
    target = make_aircraft("target", project.fleet).reset_to(502.0, 10_000.0)[0]
    heavier = make_aircraft("updated_target", project.fleet).reset_to(502.0, 10_000.0)[0]
    alpha = {k: np.degrees(v[ObsIndex.ALPHA_RAD]) for k, v in
             (("source", source), ("target", target), ("updated", heavier))}
    throttle = {k: v[ObsIndex.THROTTLE] for k, v in (("source", source), ("target", target), ("updated", heavier))}
    # Measured: source 3.37 deg / 0.168, target 3.21 deg / 0.296, updated target 4.17 deg / 0.304.
    # Regression checks near the measured differences (deterministic trims, about +-15 %):
    assert 0.13 < abs(alpha["source"] - alpha["target"]) < 0.18  # measured 0.155 deg
    assert 0.11 < abs(throttle["source"] - throttle["target"]) < 0.145  # measured 0.127
    assert 0.8 < alpha["updated"] - alpha["target"] < 1.1  # measured 0.955 deg
    assert throttle["updated"] > throttle["target"]


@pytest.mark.physics
def test_target_holds_its_trim_and_is_deterministic(project) -> None:  # type: ignore[no-untyped-def]
    runs = []
    for _ in range(2):
        aircraft = make_aircraft("target", project.fleet)
        first = aircraft.reset_to([750.0, 650.0], [15_000.0, 14_000.0])
        commands = aircraft.trim_commands
        for _ in range(60):
            aircraft.step(commands, n_steps=12)
        runs.append(aircraft.observation())
    assert runs[0].shape == (2, N_OBSERVATION_COLUMNS)
    assert runs[0].tobytes() == runs[1].tobytes()
    assert runs[0][0, ObsIndex.T_S] == pytest.approx(6.0)
    # Drift over the 6 s hold, measured: airspeed -0.020 / -0.017 ft/s, altitude +0.48 / +0.37 ft.
    np.testing.assert_allclose(runs[0][:, ObsIndex.VT_FPS], first[:, ObsIndex.VT_FPS], atol=0.03)
    np.testing.assert_allclose(runs[0][:, ObsIndex.H_FT], first[:, ObsIndex.H_FT], atol=0.6)


@pytest.mark.physics
def test_command_signs_match_the_source(project) -> None:  # type: ignore[no-untyped-def]
    """Same normalised command, same direction of response on both aircraft (the book's signs)."""
    for name in ("source", "target"):
        aircraft = make_aircraft(name, project.fleet)
        aircraft.reset_to(700.0, 15_000.0)
        push = aircraft.trim_commands + np.array([[0.0, 0.1, 0.15, 0.0]])  # nose-down elevator, aileron +
        aircraft.step(push, n_steps=round(0.5 / aircraft.dt_s))
        obs = aircraft.observation()[0]
        assert obs[ObsIndex.P_RPS] < -0.05, name  # positive aileron rolls left
        assert obs[ObsIndex.Q_RPS] < -0.01, name  # positive elevator pitches down


@pytest.mark.unit
def test_bad_target_parameters_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"aircraft\.target\.model: no JSBSim model 'f-16'"):
        TargetParams.from_mapping({"model": "f-16"}, "aircraft.target")
    with pytest.raises(ConfigError, match=r"aircraft\.target\.iyy_slugft2: must be > 0"):
        TargetParams.from_mapping({"iyy_slugft2": -1.0}, "aircraft.target")
    with pytest.raises(ConfigError, match="did you mean 'empty_weight_lbf'"):
        TargetParams.from_mapping({"empty_weight_lb": 1.0}, "aircraft.target")
    with pytest.raises(PilotcoreError, match="unknown aircraft 'concorde'"):
        make_aircraft("concorde", load_params(Path("/nonexistent.yaml")).fleet)


@pytest.mark.physics
def test_other_jsbsim_models_load_by_spec(project) -> None:  # type: ignore[no-untyped-def]
    aircraft = make_aircraft("jsbsim:f15", project.fleet)
    assert isinstance(aircraft, JSBSimAircraft) and aircraft.name == "jsbsim:f15"
    obs = aircraft.reset_to(600.0, 10_000.0)
    assert obs[0, ObsIndex.VT_FPS] == pytest.approx(600.0, abs=1.0)
