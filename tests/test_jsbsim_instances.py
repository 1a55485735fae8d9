"""JSBSim instances with their own design parameters, and perturbed starts on JSBSim.

A batch whose rows carry different parameters must fly each row exactly as a batch of one with those parameters
would (bit for bit), and a batch without per-row parameters exactly as a plain loop over the old formula.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pilotcore.aircraft.jsbsim_backend import (
    _COMMANDS,
    _SIGNS,
    _STATE_PROPERTIES,
    PERTURB_ALPHA_DEG,
    PERTURB_PHI_DEG,
    PERTURB_RATES_RPS,
    SURFACE_LIMITS_DEG,
    JSBSimAircraft,
    TargetParams,
    new_fdm,
    perturbation,
)
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.errors import ConfigError
from pilotcore.evaluate import perturb

BASE = TargetParams(model="f16", fbw_override=True)
SMALLER_SURFACES = dataclasses.replace(BASE, elevator_authority=0.65, aileron_authority=0.45, actuator_lag_s=0.06)
"""The updated target's surfaces and actuators (``params.yaml: aircraft.updated_target``), mass unchanged."""
HEAVIER = dataclasses.replace(BASE, empty_weight_lbf=21526.0)
"""The updated target's empty weight: a model loaded from an edited XML copy."""
LOW = np.array([0.0, -1.0, -1.0, -1.0])


def _commands(trim: np.ndarray, k: int) -> np.ndarray:
    """Step ``k``'s commands: the trim plus sinusoids that reach beyond the limits (so the clip acts), the same
    for a row wherever it sits in a batch."""
    phase = np.arange(trim.shape[1])
    commands = trim + 0.4 * np.sin(0.07 * k + phase)
    commands[:, 0] = trim[:, 0] + 0.9 * np.sin(0.05 * k)
    commands[:, 1:] += 0.8 * (k % 50 == 7)
    return commands


def _plain_flight(params: TargetParams, vt_fps: float, h_ft: float, dt_s: float, steps: int) -> np.ndarray:
    """One instance flown by a plain loop over the formulas of the backend before per-row parameters (one
    authority and one lag for the whole batch): the observations after the trim and after each step."""
    fdm = new_fdm(params, vt_fps, h_ft)
    fdm.set_dt(dt_s)
    model = np.array([fdm[prop] for prop, _ in _COMMANDS]) * _SIGNS
    held = (model / params.authority)[None]
    t_s, psi = 0.0, (fdm["attitude/psi-rad"] + np.pi) % (2.0 * np.pi) - np.pi

    def observe() -> np.ndarray:
        nonlocal psi
        obs = np.empty(N_OBSERVATION_COLUMNS)
        obs[ObsIndex.T_S] = t_s
        for column, prop in _STATE_PROPERTIES:
            obs[column] = fdm[prop]
        psi = psi + (obs[ObsIndex.PSI_RAD] - psi + np.pi) % (2.0 * np.pi) - np.pi
        obs[ObsIndex.PSI_RAD] = psi
        clipped = np.clip(held[0], LOW, 1.0)
        obs[ObsIndex.THROTTLE] = clipped[0]
        obs[ObsIndex.ELEVATOR_DEG :] = clipped[1:] * SURFACE_LIMITS_DEG
        return obs

    rows = [observe()]
    trim = held.copy()
    for k in range(steps):
        held = _commands(trim, k)
        n_steps = 1 + k % 3
        wanted = np.clip(held, LOW, 1.0)[0] * params.authority * _SIGNS
        if params.actuator_lag_s > 0.0:
            gain = 1.0 - np.exp(-dt_s / params.actuator_lag_s)
            lagged = model * _SIGNS
            for _ in range(n_steps):
                lagged[0] = wanted[0]
                lagged[1:] += gain * (wanted[1:] - lagged[1:])
                for (prop, _), value in zip(_COMMANDS, lagged, strict=True):
                    fdm[prop] = float(value)
                fdm.run()
            model = lagged * _SIGNS
        else:
            for (prop, _), value in zip(_COMMANDS, wanted, strict=True):
                fdm[prop] = float(value)
            for _ in range(n_steps):
                fdm.run()
            model = wanted * _SIGNS
        t_s += dt_s * n_steps
        rows.append(observe())
    return np.array(rows)


def _batch_flight(aircraft: JSBSimAircraft, first: np.ndarray, steps: int) -> np.ndarray:
    """The batch flown with :func:`_commands` from its trims: (steps + 1, N, columns)."""
    trim = aircraft.trim_commands
    rows = [first]
    for k in range(steps):
        aircraft.step(_commands(trim, k), n_steps=1 + k % 3)
        rows.append(aircraft.observation())
    return np.array(rows)


@pytest.mark.physics
@pytest.mark.parametrize("params", [BASE, SMALLER_SURFACES], ids=["straight", "lagged"])
def test_default_parameters_fly_like_the_plain_loop(params: TargetParams) -> None:
    """Without per-row parameters every row is the old formula's, bit for bit, over 200 steps."""
    points = [(700.0, 12_000.0), (780.0, 16_000.0)]
    aircraft = JSBSimAircraft(params)
    flown = _batch_flight(aircraft, aircraft.reset_to(*zip(*points, strict=True)), 200)
    assert aircraft.row_params == [params, params]
    for row, (vt_fps, h_ft) in enumerate(points):
        plain = _plain_flight(params, vt_fps, h_ft, aircraft.dt_s, 200)
        assert np.array_equal(flown[:, row], plain), np.abs(flown[:, row] - plain).max()
    assert np.ptp(flown[:, :, ObsIndex.Q_RPS]) > 0.05  # the commands did move the aircraft


@pytest.mark.physics
def test_a_mixed_batch_flies_like_separate_aircraft() -> None:
    """Three rows with three parameter sets: each row bit for bit a batch of one with its parameters."""
    mixed = [BASE, SMALLER_SURFACES, dataclasses.replace(HEAVIER, rudder_authority=1.4, actuator_lag_s=0.03)]
    vt_fps, h_ft = [700.0, 750.0, 800.0], [12_000.0, 15_000.0, 18_000.0]
    batch = JSBSimAircraft(BASE)
    flown = _batch_flight(batch, batch.reset_to(vt_fps, h_ft, params=mixed), 150)
    assert batch.row_params == mixed
    for row, params in enumerate(mixed):
        alone = JSBSimAircraft(params)
        single = _batch_flight(alone, alone.reset_to(vt_fps[row], h_ft[row]), 150)[:, 0]
        assert np.array_equal(flown[:, row], single), (row, np.abs(flown[:, row] - single).max())
    # The parameters did act: the heavier row trims at a higher alpha than it would as the base aircraft.
    base_alpha = JSBSimAircraft(BASE).reset_to(vt_fps[2], h_ft[2])[0, ObsIndex.ALPHA_RAD]
    assert flown[0, 2, ObsIndex.ALPHA_RAD] > base_alpha + np.radians(0.2)


@pytest.mark.physics
def test_reset_instances_with_params_changes_one_row() -> None:
    twin, aircraft = JSBSimAircraft(BASE), JSBSimAircraft(BASE)
    vt_fps, h_ft = [700.0, 750.0, 800.0], 15_000.0
    twin.reset_to(vt_fps, h_ft)
    aircraft.reset_to(vt_fps, h_ft)
    trim = aircraft.trim_commands
    for k in range(20):
        for plane in (twin, aircraft):
            plane.step(_commands(trim, k))
    aircraft.reset_instances([1], 720.0, 14_000.0, params=[SMALLER_SURFACES])
    assert aircraft.row_params == [BASE, SMALLER_SURFACES, BASE]
    fresh = JSBSimAircraft(SMALLER_SURFACES)
    first = fresh.reset_to(720.0, 14_000.0)
    np.testing.assert_array_equal(aircraft.trim_commands[1], fresh.trim_commands[0])
    np.testing.assert_array_equal(aircraft.trim_commands[[0, 2]], twin.trim_commands[[0, 2]])  # still held
    np.testing.assert_array_equal(aircraft.observation()[1, 1:], first[0, 1:])
    later = np.vstack([trim[[0]], fresh.trim_commands, trim[[2]]])
    for k in range(40):
        commands = _commands(later, k)
        aircraft.step(commands)
        twin.step(commands)
        fresh.step(commands[[1]])
    obs = aircraft.observation()
    np.testing.assert_array_equal(obs[[0, 2]], twin.observation()[[0, 2]])  # the others flew on untouched
    np.testing.assert_array_equal(obs[1, 1:], fresh.observation()[0, 1:])  # the reset row: the new aircraft
    assert obs[1, ObsIndex.T_S] == pytest.approx(40 * aircraft.dt_s)


@pytest.mark.physics
def test_perturbed_starts_move_alpha_phi_and_rates_only() -> None:
    aircraft = JSBSimAircraft(BASE)
    trimmed = aircraft.reset_to([700.0, 750.0, 800.0], [12_000.0, 15_000.0, 18_000.0])
    trim = aircraft.trim_commands
    alpha_rad, phi_rad, pqr_rps = perturbation(seed=3, n=2)
    aircraft.perturb_instances([0, 2], alpha_rad, phi_rad, pqr_rps)
    obs = aircraft.observation()
    moved = obs[[0, 2]] - trimmed[[0, 2]]
    # Measured: every increment lands to within 2e-16, vt and h move by under 1e-12 relative.
    np.testing.assert_allclose(moved[:, ObsIndex.ALPHA_RAD], alpha_rad, rtol=0, atol=1e-9)
    np.testing.assert_allclose(moved[:, ObsIndex.PHI_RAD], phi_rad, rtol=0, atol=1e-9)
    np.testing.assert_allclose(moved[:, [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]], pqr_rps, rtol=0, atol=1e-9)
    held = [ObsIndex.VT_FPS, ObsIndex.H_FT, ObsIndex.THETA_RAD, ObsIndex.PSI_RAD, ObsIndex.BETA_RAD]
    np.testing.assert_allclose(obs[[0, 2]][:, held], trimmed[[0, 2]][:, held], rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(obs[:, ObsIndex.T_S], 0.0)
    np.testing.assert_array_equal(obs[:, ObsIndex.THROTTLE :], trimmed[:, ObsIndex.THROTTLE :])
    np.testing.assert_array_equal(obs[1], trimmed[1])  # the unperturbed row is left alone
    np.testing.assert_array_equal(aircraft.trim_commands, trim)
    twin = JSBSimAircraft(BASE)
    twin.reset_to([700.0, 750.0, 800.0], [12_000.0, 15_000.0, 18_000.0])
    for plane in (aircraft, twin):
        plane.step(trim, n_steps=60)
    after, unperturbed = aircraft.observation(), twin.observation()
    assert np.abs(after[:, ObsIndex.PSI_RAD] - trimmed[:, ObsIndex.PSI_RAD]).max() < 0.2  # unwrapped near 0
    np.testing.assert_array_equal(after[1], unperturbed[1])
    assert (np.abs(after[[0, 2], ObsIndex.P_RPS :ObsIndex.PN_FT] - unperturbed[[0, 2], ObsIndex.P_RPS :ObsIndex.PN_FT])
            .max(axis=1) > 0.01).all()  # the perturbed rows fly off the trim
    with pytest.raises(ValueError, match=r"rows \[0\] have been stepped or perturbed"):
        aircraft.perturb_instances([0], 0.0, 0.0, np.zeros(3))


@pytest.mark.unit
def test_perturbation_draws_like_the_source_perturbation() -> None:
    assert (PERTURB_ALPHA_DEG, PERTURB_PHI_DEG, PERTURB_RATES_RPS) == (perturb.ALPHA_DEG, perturb.PHI_DEG,
                                                                        perturb.RATES_RPS)
    rng = np.random.default_rng(11)
    alpha_rad, phi_rad, pqr_rps = perturbation(11, 5)
    np.testing.assert_array_equal(alpha_rad, np.radians(rng.uniform(-2.0, 2.0, 5)))
    np.testing.assert_array_equal(phi_rad, np.radians(rng.uniform(-10.0, 10.0, 5)))
    np.testing.assert_array_equal(pqr_rps, rng.uniform(-0.1, 0.1, (5, 3)))


@pytest.mark.unit
def test_rows_of_another_model_are_refused() -> None:
    aircraft = JSBSimAircraft(BASE)
    with pytest.raises(ConfigError, match="every instance flies model=f16 fbw_override=True, got model=f15"):
        aircraft.reset_to([700.0, 750.0], 15_000.0, params=[BASE, dataclasses.replace(BASE, model="f15")])
    with pytest.raises(ConfigError, match="got model=f16 fbw_override=False"):
        aircraft.reset_to(700.0, 15_000.0, params=[dataclasses.replace(BASE, fbw_override=False)])
    with pytest.raises(ValueError, match=r"one TargetParams per instance \(2\), got 1"):
        aircraft.reset_to([700.0, 750.0], 15_000.0, params=[BASE])
    assert aircraft.n == 0  # refused before anything was built
