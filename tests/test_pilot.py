"""The synthetic pilot: flies every demo maneuver on the target and on the source, reproducibly."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.pilot import SyntheticPilot, fly
from pilotcore.data.schema import ObsIndex
from pilotcore.maneuvers.reference import PAPER_TRIM
from pilotcore.stages.project import load_params

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def project(repo_root: Path):  # type: ignore[no-untyped-def]
    return load_params(repo_root / "params.yaml")


@pytest.mark.parametrize("aircraft", ["target", "source"])
@pytest.mark.parametrize("maneuver", ["split_s", "chandelle"])
def test_pilot_completes_every_demo_maneuver(project, aircraft: str, maneuver: str) -> None:  # type: ignore[no-untyped-def]
    for vt, h in project.demos.trims():
        plane = make_aircraft(aircraft, project.fleet)
        flight = fly(plane, maneuvers.get(maneuver), vt, h, project.demos.pilot, seed=5,
                     control_dt_s=project.demos.sample_dt_s)
        assert flight.assessment.completed, (aircraft, maneuver, vt, h, flight.assessment.reasons, flight.departed)
        assert not flight.departed
        assert [name for _, name in flight.phases] == [p.name for p in maneuvers.get(maneuver).phases]


def test_same_seed_same_flight_other_seed_other_tremor(project) -> None:  # type: ignore[no-untyped-def]
    def run(seed: int) -> np.ndarray:
        return fly(make_aircraft("target", project.fleet), maneuvers.SPLIT_S, *PAPER_TRIM, project.demos.pilot,
                   seed=seed).table

    a, b, c = run(1), run(1), run(2)
    assert a.tobytes() == b.tobytes()
    n = min(len(a), len(c))
    assert not np.array_equal(a[:n, ObsIndex.AILERON_DEG], c[:n, ObsIndex.AILERON_DEG])


def test_pilot_reacts_after_its_reaction_delay_through_a_lag(project) -> None:  # type: ignore[no-untyped-def]
    """A sudden 20 deg bank disturbance: the stick does not move before the reaction delay, then moves
    gradually (neuromuscular lag), never in one jump."""
    config = dataclasses.replace(project.demos.pilot, tremor_std=0.0)
    hold = maneuvers.Maneuver("hold", "wings level", (maneuvers.Phase(
        "hold", roll="bank", pitch="hold_pitch", throttle=0.5, bank_deg=0.0, max_duration_s=99.0),))
    pilot = SyntheticPilot(hold, config, np.array([0.5, -0.03, 0.0, 0.0]), dt_s=0.05, seed=0)
    level = np.zeros(18)
    level[[ObsIndex.VT_FPS, ObsIndex.H_FT, ObsIndex.NZ_G]] = (*PAPER_TRIM, 1.0)
    ailerons = []
    for k in range(30):
        obs = level.copy()
        obs[ObsIndex.T_S] = 0.05 * k
        obs[ObsIndex.PHI_RAD] = np.radians(20.0) if k >= 10 else 0.0
        ailerons.append(pilot.act(obs)[2])
    delay = round(config.reaction_delay_s / 0.05)
    assert np.allclose(ailerons[: 10 + delay], ailerons[0])
    assert ailerons[10 + delay] > ailerons[0]  # bank right seen: positive aileron rolls back left
    steps = np.diff(ailerons[10 + delay :])
    assert steps[0] < ailerons[-1] - ailerons[0]  # the first move is only part of the way (lag)


def test_assessment_rejects_a_maneuver_not_flown(project) -> None:  # type: ignore[no-untyped-def]
    aircraft = make_aircraft("source", project.fleet)
    aircraft.reset_to(*PAPER_TRIM)
    rows = []
    for _ in range(200):
        aircraft.step(aircraft.trim_commands, n_steps=5)
        rows.append(aircraft.observation()[0])
    verdict = maneuvers.assess(maneuvers.SPLIT_S, np.array(rows))
    assert not verdict.completed
    assert any("heading change" in r for r in verdict.reasons)


OTHER_JETS = ["jsbsim:T38", "jsbsim:A4", "jsbsim:F4N"]


@pytest.mark.parametrize("aircraft", OTHER_JETS)
@pytest.mark.parametrize("maneuver", ["split_s", "chandelle"])
def test_pilot_flies_other_jets_after_feeling_them_out(project, aircraft: str, maneuver: str) -> None:  # type: ignore[no-untyped-def]
    """Each demo trim, the completion criteria unchanged; without adaptation the T-38, A-4 and F-4 fail the
    Split-S (it loses the heading or the ground), so the adaptation is what flies them."""
    for vt, h in project.demos.trims():
        flight = fly(make_aircraft(aircraft, project.fleet), maneuvers.get(maneuver), vt, h, project.demos.pilot,
                     seed=5, control_dt_s=project.demos.sample_dt_s)
        assert flight.assessment.completed, (aircraft, maneuver, vt, h, flight.assessment.reasons, flight.departed)
    if maneuver == "split_s":
        fixed = dataclasses.replace(project.demos.pilot, adapt=False)
        flight = fly(make_aircraft(aircraft, project.fleet), maneuvers.SPLIT_S, *PAPER_TRIM, fixed, seed=5)
        assert not flight.assessment.completed


@pytest.mark.parametrize("aircraft", ["target", "source"])
def test_the_f16s_are_flown_exactly_as_without_adaptation(project, aircraft: str) -> None:  # type: ignore[no-untyped-def]
    fixed = dataclasses.replace(project.demos.pilot, adapt=False)
    for maneuver in ("split_s", "chandelle"):
        adapted = fly(make_aircraft(aircraft, project.fleet), maneuvers.get(maneuver), 650.0, 14_000.0,
                      project.demos.pilot, seed=3)
        plain = fly(make_aircraft(aircraft, project.fleet), maneuvers.get(maneuver), 650.0, 14_000.0, fixed, seed=3)
        assert np.array_equal(adapted.table, plain.table)


def test_familiarisation_measures_the_airframe(project) -> None:  # type: ignore[no-untyped-def]
    """The reference numbers are what it measures on JSBSim's F-16; the T-38 answers the stick in pitch about
    a quarter as much (measured 0.78 against 3.42 rad/s per unit stick), so it gets that much more stick (and the
    overdrive) and a steered
    pull-through; its roll answers like the F-16's, so roll keeps the F-16's gain."""
    from pilotcore.control.pilot import familiarise, stick_gains

    f16 = familiarise(make_aircraft("target", project.fleet), *PAPER_TRIM)
    reference = project.demos.pilot.reference_airframe
    assert (f16.roll_rps_per_stick, f16.pitch_rps_per_stick) == pytest.approx(reference[:2], abs=0.01)
    assert f16.trim_throttle == pytest.approx(reference[3], abs=0.001)
    assert stick_gains(project.demos.pilot, f16)[0].tolist() == [1.0, 1.0, 1.0]
    t38 = familiarise(make_aircraft("jsbsim:T38", project.fleet), *PAPER_TRIM)
    assert t38.pitch_rps_per_stick == pytest.approx(0.78, abs=0.02)
    gains, steer = stick_gains(project.demos.pilot, t38)
    overdrive = project.demos.pilot.overdrive
    assert gains[0] == 1.0 and gains[1] == pytest.approx(3.42 / 0.78 * overdrive, rel=0.05) and steer
