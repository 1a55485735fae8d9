"""Source airframe randomisation: neutral draws are the source bit for bit, a surface's effectiveness scales what its
deflection does, draws depend on their key alone, and the sweep and the C-DAgger rollouts fly the drawn airframes
with the expert that knows them."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from pilotcore.aircraft import airframes, f16
from pilotcore.aircraft.airframes import AirframeConfig
from pilotcore.aircraft.params import AircraftParams, ParamIndex
from pilotcore.aircraft.source import SourceAircraft
from pilotcore.aircraft.state import StateIndex
from pilotcore.aircraft.trim import trim
from pilotcore.control.ndi import _solve
from pilotcore.data.demos import Limits
from pilotcore.data.io import read_metadata
from pilotcore.errors import ConfigError
from pilotcore.learn import cdagger
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.policy import N_FEATURES, CompositeLSTMPolicy, PolicyArchitecture
from pilotcore.maneuvers import get
from pilotcore.maneuvers.reference import load_reference, reference_path, write_references
from pilotcore.settings import from_mapping
from pilotcore.stages import sweep
from pilotcore.stages.project import load_params

NEUTRAL = AirframeConfig(randomise=True, elevator_effectiveness=(1.0, 1.0), aileron_effectiveness=(1.0, 1.0),
                         rudder_effectiveness=(1.0, 1.0), actuator_bandwidth=(1.0, 1.0), mass=(1.0, 1.0),
                         inertia=(1.0, 1.0), xcg_shift_cbar=(0.0, 0.0))
POINTS = [(700.0, 12000.0), (750.0, 15000.0), (850.0, 18000.0)]


def _flight(params: np.ndarray | None) -> np.ndarray:
    """The source from three trims for 3 s of a stick doublet, every state and observation."""
    aircraft = SourceAircraft(AircraftParams())
    aircraft.reset(trim(AircraftParams(), [p[0] for p in POINTS], [p[1] for p in POINTS], matrix=params))
    out = []
    for k in range(60):
        commands = aircraft.trim_commands
        commands[:, 1] += 0.1 if k < 20 else -0.1 if k < 40 else 0.0
        commands[:, 2] += 0.05
        aircraft.step(commands, 5)
        out.append(np.concatenate([aircraft.state.ravel(), aircraft.observation().ravel()]))
    return np.array(out)


@pytest.mark.unit
def test_neutral_draws_fly_the_source_bit_for_bit() -> None:
    base = AircraftParams().as_vector()
    assert airframes.draw(AirframeConfig(), base, ["a", "b"]) is None  # off: every row flies the source itself
    drawn = airframes.draw(NEUTRAL, base, [f"k{i}" for i in range(len(POINTS))])
    assert drawn is not None and np.array_equal(drawn, f16.params_matrix(base, len(POINTS)))
    assert np.array_equal(_flight(drawn), _flight(None))
    # Every design has an effectiveness of 1 on every surface: the design record and its hash are unchanged.
    assert base[ParamIndex.ELEVATOR_EFFECTIVENESS :].tolist() == [1.0, 1.0, 1.0]
    assert "elevator_effectiveness" not in AircraftParams().to_dict()


@pytest.mark.unit
def test_a_surfaces_effectiveness_scales_what_its_deflection_does() -> None:
    base = AircraftParams().as_vector()
    x = trim(AircraftParams(), 750.0, 15000.0).states.copy()
    for j, (surface, effectiveness, deflection) in enumerate((
            (StateIndex.ELEVATOR_DEG, ParamIndex.ELEVATOR_EFFECTIVENESS, -3.0),
            (StateIndex.AILERON_DEG, ParamIndex.AILERON_EFFECTIVENESS, 4.0),
            (StateIndex.RUDDER_DEG, ParamIndex.RUDDER_EFFECTIVENESS, 5.0))):
        u = np.array([[0.5, 0.0, 0.0, 0.0]])
        u[0, 1 + j] = deflection  # the command holds the half deflection: only the other actuator moves
        half, whole = x.copy(), x.copy()
        half[0, surface], whole[0, surface] = deflection, 2.0 * deflection
        doubled = f16.params_matrix(base, 1)
        doubled[0, effectiveness] = 2.0
        results = []
        for state, p in ((half, doubled), (whole, f16.params_matrix(base, 1))):
            xd, nz = np.empty_like(state), np.empty(1)
            f16.derivatives_batch(state, u, p, xd, nz)
            results.append((xd, nz))
        (xd_a, nz_a), (xd_b, nz_b) = results
        aero = [StateIndex.VT_FPS, StateIndex.ALPHA_RAD, StateIndex.BETA_RAD, StateIndex.P_RPS, StateIndex.Q_RPS,
                StateIndex.R_RPS]
        # Half the deflection at twice the effectiveness: the same forces and moments, to the bit.
        assert np.array_equal(xd_a[0, aero], xd_b[0, aero]) and np.array_equal(nz_a, nz_b)
        # The actuator still moves its own position (not the effective one) toward the command.
        assert xd_a[0, surface] == 0.0 and xd_b[0, surface] != 0.0


@pytest.mark.unit
def test_draws_depend_on_the_key_alone_and_stay_in_their_ranges() -> None:
    config = AirframeConfig(randomise=True, seed=4)
    base = AircraftParams().as_vector()
    keys = [f"sweep/split_s/{v:g}/15000" for v in (600.0, 700.0, 800.0, 900.0)]
    forward = airframes.draw(config, base, keys)
    backward = airframes.draw(config, base, keys[::-1])
    assert forward is not None and backward is not None
    assert np.array_equal(forward, backward[::-1])  # the same airframe whatever batch or order it is in
    assert len({tuple(row) for row in forward}) == len(keys)
    other_seed = airframes.draw(dataclasses.replace(config, seed=5), base, keys)
    assert other_seed is not None and not np.array_equal(forward, other_seed)
    ratio = forward / base
    for index, (low, high) in ((ParamIndex.ELEVATOR_EFFECTIVENESS, config.elevator_effectiveness),
                               (ParamIndex.ACTUATOR_BANDWIDTH_RPS, config.actuator_bandwidth),
                               (ParamIndex.WEIGHT_LBF, config.mass), (ParamIndex.JY_SLUGFT2, config.inertia)):
        assert np.all((ratio[:, index] >= low) & (ratio[:, index] <= high)), index.name
    shift = forward[:, ParamIndex.XCG_CBAR] - base[ParamIndex.XCG_CBAR]
    assert np.all(np.abs(shift) <= 0.05 + 1e-12)
    # Untouched: geometry, thrust, surface travel and rate limits.
    for index in (ParamIndex.WING_AREA_FT2, ParamIndex.THRUST_SCALE, ParamIndex.ELEVATOR_LIMIT_DEG,
                  ParamIndex.RUDDER_RATE_LIMIT_DPS):
        assert np.all(forward[:, index] == base[index])


@pytest.mark.unit
@pytest.mark.parametrize(("section", "message"), [
    ({"elevator_effectivness": [0.5, 2.0]},
     "airframes.elevator_effectivness: unknown key (did you mean 'elevator_effectiveness'?)"),
    ({"mass": [1.2, 0.9]}, "airframes.mass: expected [low, high] with low <= high"),
    ({"inertia": [0.0, 1.0]}, "airframes.inertia: a factor must be > 0"),
    ({"xcg_shift_cbar": [-0.5, 0.0]}, "airframes.xcg_shift_cbar: must lie in [-0.25, 0.25]"),
    ({"randomise": "yes"}, "airframes.randomise: expected true or false"),
])
def test_a_bad_airframes_section_is_refused_in_one_line(section: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as caught:
        from_mapping(AirframeConfig, section, "airframes")
    assert str(caught.value).startswith(message) and "\n" not in str(caught.value)


@pytest.fixture(scope="module")
def project_and_references(repo_root: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    project = load_params(repo_root / "params.yaml")
    refs = tmp_path_factory.mktemp("references")
    write_references(sorted((repo_root / "datasets" / "demos").glob("*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    randomised = dataclasses.replace(project, airframes=dataclasses.replace(project.airframes, randomise=True))
    return randomised, refs


@pytest.mark.integration
def test_the_sweep_flies_a_drawn_airframe_per_trim_and_records_it(project_and_references, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    project, refs = project_and_references
    reference = load_reference(reference_path(refs, project.sweep.demo_trim, "split_s"))
    flown: list[np.ndarray] = []
    reset = SourceAircraft.reset

    def spy(self: SourceAircraft, trims: Any) -> Any:
        flown.append(trims.params.copy())
        return reset(self, trims)

    monkeypatch.setattr(SourceAircraft, "reset", spy)
    rollouts = sweep.run_chunk(project, sweep.Chunk("split_s", tuple(POINTS)), reference)
    expected = airframes.draw(project.airframes, project.fleet.source.as_vector(),
                              [sweep.airframe_key("split_s", *p) for p in POINTS])
    assert len(flown) == 1 and np.array_equal(flown[0], expected)
    # The expert knows each airframe: it completes the maneuver on all of them.
    assert all(r.completed for r in rollouts), [(r.rollout_id, r.completion_reasons) for r in rollouts]
    result = sweep.SweepResult({"split_s": rollouts}, {"split_s": None})
    sweep._write_partitions(project, result, tmp_path)
    written = read_metadata(next(tmp_path.rglob("maneuver=split_s/vt=750/h=15000/*.parquet")))
    assert written["airframe"] == airframes.factors(project.airframes, sweep.airframe_key("split_s", 750.0, 15000.0))


@pytest.mark.integration
def test_every_gain_of_a_trim_flies_the_same_airframe_new_each_iteration(project_and_references,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    project, refs = project_and_references
    reference = load_reference(reference_path(refs, project.sweep.demo_trim, "chandelle"))
    settings = cdagger.Settings(project.cdagger, project.bc, project.ndi, project.evaluate, project.fleet,
                                project.airframes)
    torch.manual_seed(0)
    arch = PolicyArchitecture(window=10, encoder_hidden=8, encoder_layers=1, decoder_hidden=4, head_hidden=(8,))
    learner = TorchPolicy(CompositeLSTMPolicy(arch, np.zeros(N_FEATURES), np.ones(N_FEATURES)))
    made: list[Any] = []
    make = cdagger.make_aircraft

    def spy(name: str, fleet: Any) -> Any:
        made.append(make(name, fleet))
        return made[-1]

    monkeypatch.setattr(cdagger, "make_aircraft", spy)
    short = reference[reference[:, 0] - reference[0, 0] <= 1.0]
    gains = (0.1, 0.5)
    matrices = []
    for k in (1, 2):
        cdagger.fly_candidates(settings, learner, short, get("chandelle"), POINTS[:2], gains, iteration=k)
        matrices.append(made[-1].param_matrix)
    for p in matrices:
        assert np.array_equal(p[:2], p[2:])  # both gains of a trim fly one airframe
        assert not np.array_equal(p[0], p[1])
    assert not np.array_equal(matrices[0], matrices[1])  # each iteration draws anew
    keys = [cdagger.airframe_key("chandelle", 2, point) for point in POINTS[:2]]
    assert np.array_equal(matrices[1][:2], airframes.draw(project.airframes, project.fleet.source.as_vector(), keys))


@pytest.mark.unit
def test_the_expert_flies_on_where_no_surface_moves_the_rates() -> None:
    """A departing drawn airframe can reach states where G is singular: the expert then takes the least-norm
    solution for that row, and every other row gets the bits of the batched solve."""
    rng = np.random.default_rng(0)
    g, rhs = rng.normal(size=(12, 3, 3)), rng.normal(size=(12, 3))
    whole = np.linalg.solve(g, rhs[..., None])[..., 0]
    g[5], g[8, 1, 2] = 0.0, np.nan  # singular; a state no longer finite
    found = _solve(g, rhs)
    assert np.array_equal(np.delete(found, [5, 8], axis=0), np.delete(whole, [5, 8], axis=0))
    assert np.array_equal(found[5], np.zeros(3)) and np.array_equal(found[8], np.zeros(3))
