"""An FMU as the black-box target: the F-16 FMU built from the repository's C source, flown through fmpy only.

The backend trims it with the project's trimmer through its inputs and outputs, and must then agree with the
source F-16 it implements; batches, perturbed starts and design changes behave as on the JSBSim target; and every
kind of bad FMU input is one line that names what and where, with nothing written.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from conftest import BIN

from pilotcore.aircraft.change import dynamics_deviation, scaled_change
from pilotcore.aircraft.factory import Fleet, make_aircraft
from pilotcore.aircraft.fmu_backend import FmuAircraft, FmuParams, heavier
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft
from pilotcore.aircraft.state import ControlIndex, StateIndex
from pilotcore.aircraft.trim import trim
from pilotcore.bench.sim import bench_fmu_interface
from pilotcore.data.schema import REFERENCE_TABLE_COLUMNS, ObsIndex, ReferenceIndex
from pilotcore.errors import ConfigError, PilotcoreError, TrimError
from pilotcore.evaluate import equivalence
from pilotcore.evaluate.rollout import NDIPolicy, RolloutConfig, fly_reference
from pilotcore.maneuvers import get as maneuver
from pilotcore.stages.fmu import build
from pilotcore.stages.project import target_params

UPDATED = {"weight_lbf": 24588.5, "xcg_cbar": 0.37}
"""A changed design of the F-16 FMU: 20 % heavier, the CG 2 % of the chord aft."""


@pytest.fixture(scope="module")
def fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build(tmp_path_factory.mktemp("fmu") / "f16.fmu")


def _params(fmu: Path, **changes: object) -> FmuParams:
    return FmuParams.from_mapping({"model": f"fmu:{fmu}", **changes}, "aircraft.target")


def _copy(fmu: Path, folder: Path, edit_mapping: dict[str, object] | None = None) -> Path:
    """The FMU and its mapping copied to ``folder``, the mapping's top-level keys replaced by ``edit_mapping``."""
    folder.mkdir(parents=True, exist_ok=True)
    out = shutil.copy(fmu, folder / fmu.name)
    mapping = yaml.safe_load(fmu.with_suffix(".mapping.yaml").read_text())
    (folder / "f16.mapping.yaml").write_text(yaml.safe_dump({**mapping, **(edit_mapping or {})}))
    return Path(out)


@pytest.mark.physics
def test_the_fmu_trims_like_the_source_it_implements(fmu: Path) -> None:
    """The project's trimmer, seeing only the FMU's inputs and outputs, finds the source's own trim."""
    found = equivalence.compare(_params(fmu), AircraftParams(), [(600.0, 10000.0), (750.0, 15000.0)])
    assert found["max_trim_difference"] < 1e-5, found["trims"]
    assert all(abs(t["source"]["alpha_deg"] - t["fmu"]["alpha_deg"]) < 1e-6 for t in found["trims"])
    # ... and flies each surface's doublet as the source flies it (a response of about 0.1 rad/s)
    for row in found["doublets"]:
        assert row["rate_response_rps"] > 0.01
        assert row["rates"] < 1e-8 and row["rates_relative"] < 1e-6, row
    assert "| elevator |" in equivalence.markdown(found, "pilot fmu check")


@pytest.mark.physics
def test_a_trimmed_fmu_holds_its_trim_and_rows_of_a_batch_fly_as_alone(fmu: Path) -> None:
    aircraft = FmuAircraft(_params(fmu))
    first = aircraft.reset_to([750.0, 650.0, 750.0], [15000.0, 14000.0, 15000.0])
    commands = aircraft.trim_commands
    for _ in range(200):
        aircraft.step(commands)
    held = aircraft.observation()
    columns = [ObsIndex.VT_FPS, ObsIndex.ALPHA_RAD, ObsIndex.Q_RPS, ObsIndex.H_FT]
    assert np.abs(held[:, columns] - first[:, columns]).max() < 1e-4
    assert np.array_equal(held[0], held[2]) and not np.array_equal(held[0], held[1])
    alone = FmuAircraft(_params(fmu))
    alone.reset_to([650.0], [14000.0])
    for _ in range(200):
        alone.step(alone.trim_commands)
    assert np.array_equal(alone.observation()[0], held[1])


@pytest.mark.physics
def test_a_perturbed_fmu_start_moves_alpha_bank_and_rates_and_holds_pitch(fmu: Path) -> None:
    aircraft = FmuAircraft(_params(fmu))
    trimmed = aircraft.reset_to([750.0, 750.0], [15000.0, 15000.0])
    aircraft.perturb_instances([1], [0.02], [0.1], [[0.05, -0.03, 0.01]])
    moved = aircraft.observation()
    assert np.array_equal(moved[0], trimmed[0])
    assert moved[1, ObsIndex.ALPHA_RAD] == pytest.approx(trimmed[1, ObsIndex.ALPHA_RAD] + 0.02, abs=1e-12)
    assert moved[1, ObsIndex.PHI_RAD] == pytest.approx(0.1, abs=1e-12)
    assert moved[1, ObsIndex.THETA_RAD] == pytest.approx(trimmed[1, ObsIndex.THETA_RAD], abs=1e-12)
    assert moved[1, [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]] == pytest.approx([0.05, -0.03, 0.01])
    with pytest.raises(ValueError, match="stepped or perturbed"):
        aircraft.perturb_instances([1], [0.0], [0.0], [[0.0, 0.0, 0.0]])


@pytest.mark.physics
def test_an_fmu_design_change_scales_its_parameters_and_is_measured(fmu: Path) -> None:
    nominal = _params(fmu)
    updated = _params(fmu, parameters=UPDATED, elevator_authority=0.65, actuator_lag_s=0.06)
    half = scaled_change(nominal, updated, 0.5)
    assert dict(half.parameters)["weight_lbf"] == pytest.approx((20490.446 + 24588.5) / 2)
    assert half.elevator_authority == pytest.approx(0.825) and half.actuator_lag_s == pytest.approx(0.03)
    assert scaled_change(nominal, updated, 0.0) is nominal
    assert dynamics_deviation(nominal, nominal)["deviation"] == 0.0
    assert dynamics_deviation(nominal, updated)["deviation"] > 0.1
    heavy, weight = heavier(nominal, 0.2)
    assert weight == pytest.approx(20490.446 * 1.2) and dict(heavy.parameters)["jy_slugft2"] == pytest.approx(
        55814.0 * 1.2)
    # the heavier FMU trims at a higher alpha, as the heavier source does
    assert FmuAircraft(heavy).trim(750.0, 15000.0).state["alpha_rad"] > FmuAircraft(nominal).trim(
        750.0, 15000.0).state["alpha_rad"]


@pytest.mark.physics
def test_the_ndi_cannot_fly_a_black_box_but_a_rollout_on_the_fmu_ends_with_its_reason(fmu: Path) -> None:
    """An FMU that returns NaN mid-flight: the rollout ends there with its reason (the F-16 FMU's fault
    parameter makes every output NaN after 0.5 s)."""
    nan_after = _copy(fmu, fmu.parent / "nan")
    aircraft = FmuAircraft(_params(nan_after, parameters={"fault_nan_after_s": 0.5}))
    aircraft.reset_to([750.0], [15000.0])
    held = _Held()
    reference = _level_reference(3.0)
    with pytest.raises(TypeError, match="black box"):
        NDIPolicy(None).reset(aircraft)
    (run,) = fly_reference(aircraft, held, reference, maneuver("split_s"), RolloutConfig(), ["nan"])
    assert re.search(r"not finite at t=0\.5\d s", run.terminated_reason), run.terminated_reason
    assert not run.completed and run.table[:, ObsIndex.T_S].max() <= 0.5


class _Held:
    """Holds the trim's commands."""

    def reset(self, aircraft: object) -> None:
        self.commands = aircraft.trim_commands  # type: ignore[attr-defined]

    def __call__(self, aircraft: object, *args: object) -> tuple[np.ndarray, np.ndarray]:
        return self.commands, np.zeros(len(self.commands))


def _level_reference(seconds: float) -> np.ndarray:
    t = np.arange(0.0, seconds, 0.01)
    table = np.zeros((len(t), len(REFERENCE_TABLE_COLUMNS)))
    table[:, ReferenceIndex.T_S] = t
    return table


@pytest.mark.unit
def test_bad_fmus_and_mappings_are_one_line_each(fmu: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such FMU file"):
        _params(tmp_path / "missing.fmu")
    (tmp_path / "corrupt.fmu").write_bytes(b"not a zip at all")
    with pytest.raises(ConfigError, match="not an FMU"):
        _params(tmp_path / "corrupt.fmu")
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(broken, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription")
    with pytest.raises(ConfigError, match="unreadable model description"):
        _params(broken)
    exchange = _model_exchange_only(fmu, tmp_path / "me")
    with pytest.raises(ConfigError, match="model exchange only"):
        _params(exchange)
    # a 2.0 description labelled 3.0: fmpy reads it as FMI 3.0 and finds no 3.0 variables
    three = _model_exchange_only(fmu, tmp_path / "three", (b'fmiVersion="2.0"', b'fmiVersion="3.0"'))
    with pytest.raises(ConfigError, match=r"three/f16.fmu: unreadable model description \('ScalarVariable'\)"):
        _params(three)
    once = _model_exchange_only(fmu, tmp_path / "once", (b'canBeInstantiatedOnlyOncePerProcess="false"',
                                                      b'canBeInstantiatedOnlyOncePerProcess="true"'))
    with pytest.raises(ConfigError, match="instantiated only once per process"):
        _params(once)
    wrong = _copy(fmu, tmp_path / "wrong", {"inputs": {**_mapping(fmu)["inputs"],
                                                      "elevator": {"variable": "stabilator_deg", "limit": 25.0}}})
    with pytest.raises(ConfigError, match=r"inputs.elevator.variable: the FMU f16.fmu has no variable 'stabilator"):
        _params(wrong)
    output_as_input = _copy(fmu, tmp_path / "oi", {"inputs": {**_mapping(fmu)["inputs"],
                                                             "throttle": {"variable": "vt_fps"}}})
    with pytest.raises(ConfigError, match="'vt_fps' is a output Real; expected a Real input"):
        _params(output_as_input)
    (tmp_path / "alone").mkdir()
    shutil.copy(fmu, tmp_path / "alone" / "f16.fmu")
    with pytest.raises(ConfigError, match="no mapping file"):
        _params(tmp_path / "alone" / "f16.fmu")
    with pytest.raises(ConfigError, match=r"parameters.wing_span: the FMU f16.fmu has no variable"):
        _params(fmu, parameters={"wing_span": 30.0})
    with pytest.raises(ConfigError, match=r"aircraft.target.elevator_authorty: unknown key \(did you mean"):
        _params(fmu, elevator_authorty=0.5)


def _mapping(fmu: Path) -> dict[str, object]:
    loaded: dict[str, object] = yaml.safe_load(fmu.with_suffix(".mapping.yaml").read_text())
    return loaded


def _model_exchange_only(fmu: Path, folder: Path, edit: tuple[bytes, bytes] | None = None) -> Path:
    """The FMU with its model description saying model exchange instead of co-simulation (or with ``edit``, a
    (text, replacement) pair, made instead)."""
    folder.mkdir()
    out = folder / "f16.fmu"
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(out, "w") as target:
        for item in source.infolist():
            data = source.read(item.filename)
            if item.filename == "modelDescription.xml":
                exchange = data.replace(b"<CoSimulation", b"<ModelExchange").replace(b"</CoSimulation",
                                                                                      b"</ModelExchange")
                data = data.replace(*edit) if edit else exchange
            target.writestr(item, data)
    shutil.copy(fmu.with_suffix(".mapping.yaml"), folder / "f16.mapping.yaml")
    return out


@pytest.mark.unit
def test_an_fmu_that_cannot_initialise_or_trim_says_why(fmu: Path) -> None:
    aircraft = FmuAircraft(_params(fmu, parameters={"weight_lbf": 0.0}))
    with pytest.raises(TrimError, match=r"initialisation failed .*weight_lbf"):
        aircraft.reset_to([750.0], [15000.0])
    with pytest.raises(TrimError, match="cannot trim at 150 ft/s"):
        FmuAircraft(_params(fmu)).reset_to([150.0], [15000.0])


@pytest.mark.system
def test_the_cli_trims_an_fmu_and_refuses_a_bad_one_in_one_line(fmu: Path, tmp_path: Path, repo_root: Path) -> None:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run([str(BIN / "pilot"), "trim", "--aircraft", f"fmu:{fmu}", "--vt-fps", "750", "--h-ft",
                           "15000", "--json"], capture_output=True, text=True, cwd=repo_root, env=env, check=False)
    assert done.returncode == 0, done.stderr
    book = trim(AircraftParams(), 750.0, 15000.0)
    printed = json.loads(done.stdout)
    assert printed["aircraft"] == f"fmu:{fmu}"
    assert printed["alpha_rad"] == pytest.approx(book.states[0, StateIndex.ALPHA_RAD], abs=1e-10)
    assert printed["elevator_deg"] == pytest.approx(book.controls[0, ControlIndex.ELEVATOR_DEG], abs=1e-8)
    flown = tmp_path / "flown.parquet"
    done = subprocess.run([str(BIN / "pilot"), "demos", "record", "--maneuver", "chandelle", "--vt-fps", "750",
                           "--h-ft", "15000", "--aircraft", f"fmu:{fmu}", "--out", str(flown), "--json"],
                          capture_output=True, text=True, cwd=repo_root, env=env, check=False)
    assert done.returncode == 0 and json.loads(done.stdout)["completed"], done.stdout + done.stderr
    meta = json.loads(pq.read_schema(flown).metadata[b"pilotcore"])
    assert meta["aircraft"] == f"fmu:{fmu}" and meta["aircraft_params_hash"] == _params(fmu).content_hash()
    checked = subprocess.run([str(BIN / "pilot"), "demos", "validate", str(flown)], capture_output=True, text=True,
                             cwd=repo_root, env=env, check=False)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    out = tmp_path / "demo.parquet"
    bad = subprocess.run([str(BIN / "pilot"), "demos", "record", "--maneuver", "split_s", "--vt-fps", "750",
                          "--h-ft", "15000", "--aircraft", f"fmu:{tmp_path / 'none.fmu'}", "--out", str(out)],
                         capture_output=True, text=True, cwd=repo_root, env=env, check=False)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "no such FMU file" in bad.stderr
    assert not out.exists()


@pytest.mark.unit
def test_an_fmu_target_in_params_is_read_and_made_by_name(fmu: Path) -> None:
    params = target_params({"target": {"model": f"fmu:{fmu}", "fbw_override": False, "parameters": UPDATED}},
                           "target")
    assert isinstance(params, FmuParams) and dict(params.parameters) == UPDATED
    fleet = Fleet(AircraftParams(), 0.01, {"target": params})
    assert isinstance(make_aircraft("target", fleet), FmuAircraft)
    assert isinstance(make_aircraft(f"fmu:{fmu}", fleet), FmuAircraft)
    later = target_params({"target": {"model": "fmu:build/none/f16.fmu", "parameters": {"xcg_cbar": 0.3}}},
                          "target")
    with pytest.raises(ConfigError, match="no such FMU file"):  # built by a stage: checked when it flies
        make_aircraft("target", Fleet(AircraftParams(), 0.01, {"target": later}))
    with pytest.raises(ConfigError, match=r"aircraft.target.fbw_override: a JSBSim setting"):
        target_params({"target": {"model": f"fmu:{fmu}", "fbw_override": True}}, "target")
    with pytest.raises(ConfigError, match=r"aircraft.target.empty_weight_lbf: a JSBSim setting"):
        target_params({"target": {"model": f"fmu:{fmu}", "empty_weight_lbf": 21526.0}}, "target")
    with pytest.raises(PilotcoreError, match="unknown aircraft"):
        make_aircraft("fmu:", fleet)


@pytest.mark.physics
def test_an_fmu_flies_open_loop_like_the_source_at_a_coarser_step(fmu: Path, tmp_path: Path) -> None:
    """At a 0.05 s communication step the FMU takes five RK4 steps per call, as the source's ``advance``."""
    coarse = _copy(fmu, tmp_path / "coarse", {"step_s": 0.05})
    aircraft = FmuAircraft(_params(coarse))
    aircraft.reset_to([750.0], [15000.0])
    source = SourceAircraft(AircraftParams(), 0.01)
    source.reset(trim(AircraftParams(), 750.0, 15000.0))
    command = aircraft.trim_commands + np.array([[0.0, 0.04, 0.02, 0.0]])
    for _ in range(20):
        aircraft.step(command)
        source.step(command, 5)
    flown, own = aircraft.observation()[0], source.observation()[0]
    assert np.abs(flown[1:13] - own[1:13]).max() < 1e-8
    assert dataclasses.asdict(AircraftParams())["weight_lbf"] == 20490.446


@pytest.mark.unit
def test_an_fmu_call_that_fails_mid_flight_ends_that_rollout_with_the_fmus_message(fmu: Path) -> None:
    """The F-16 FMU refuses a non-finite input in fmi2DoStep: that instance stops with the FMU's own message,
    the other rows fly on, and the rollout's reason is the FMU's."""
    aircraft = FmuAircraft(_params(fmu))
    aircraft.reset_to([750.0, 750.0], [15000.0, 15000.0])
    commands = aircraft.trim_commands
    commands[0, 1] = np.nan
    aircraft.step(commands)
    assert "fmi2DoStep at t=0.00 s failed" in aircraft.fault(0) and "elevator_cmd_deg" in aircraft.fault(0)
    assert aircraft.fault(1) == ""
    obs = aircraft.observation()
    assert np.isnan(obs[0, ObsIndex.VT_FPS]) and np.isfinite(obs[1]).all()

    # A design that diverges once it flies: a pitch inertia of 1e-30 slug ft^2, started at the nominal trim.
    fragile = _params(fmu, parameters={"jy_slugft2": 1e-30})
    diverging = FmuAircraft(fragile)
    diverging._trim_cache[(750.0, 15000.0, fragile)] = FmuAircraft(_params(fmu)).trim(750.0, 15000.0)
    diverging.reset_to([750.0], [15000.0])
    (run,) = fly_reference(diverging, _Held(), _level_reference(1.0), maneuver("split_s"), RolloutConfig(), ["x"])
    assert run.terminated_reason.startswith("fmu f16.fmu: fmi2DoStep at t=0.00 s failed"), run.terminated_reason
    assert "the state became non-finite" in run.terminated_reason and not run.completed


@pytest.mark.unit
def test_the_sim_bench_steps_an_fmu_through_its_interface(fmu: Path) -> None:
    rows = bench_fmu_interface(str(fmu), (1, 2), 0.01)
    assert [r["n"] for r in rows] == [1, 2] and all(r["aircraft_steps_per_s"] > 0 for r in rows)
    assert rows[0]["dt_s"] == 0.01
