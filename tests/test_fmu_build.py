"""The F-16 FMU built from C sources flies as the Python model does: same trims, same doublets, same RK4 substeps.

The FMU is built once per module with the machine's C compiler and driven only through fmpy's FMI 2.0 calls, as
a co-simulation host drives it. Its flights are compared with :class:`SourceAircraft` on every output; a
deliberately wrong copy of the C model shows that the comparison catches a real mismatch.
"""

from __future__ import annotations

import math
import shutil
import zipfile
from collections.abc import Iterator
from ctypes import c_void_p
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)

from pilotcore.aircraft import fmu_build
from pilotcore.aircraft import tables as tb
from pilotcore.aircraft.fmu_build import SOURCE_DIR, build_f16_fmu
from pilotcore.aircraft.params import N_DESIGN_PARAMS, AircraftParams, ParamIndex
from pilotcore.aircraft.source import SourceAircraft, normalise_controls, physical_controls
from pilotcore.aircraft.state import StateIndex
from pilotcore.aircraft.trim import TrimResult, trim
from pilotcore.data.schema import ObsIndex
from pilotcore.errors import PilotcoreError
from pilotcore.units import DEG_PER_RAD, RAD_PER_DEG

pytestmark = [
    pytest.mark.physics,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="building the FMU needs gcc"),
]

FloatArray = npt.NDArray[np.float64]

TOLERANCE = 1e-9
"""Largest accepted difference between the FMU's and the Python model's outputs (ft, ft/s, deg, deg/s, g, %)."""
FMI2_ERROR = 3

OUTPUTS = ("vt_fps", "alpha_deg", "beta_deg", "phi_deg", "theta_deg", "psi_deg", "p_dps", "q_dps", "r_dps",
           "pn_ft", "pe_ft", "h_ft", "nz_g", "power_pct", "elevator_deg", "aileron_deg", "rudder_deg")
"""The FMU's outputs: the 12 flight states, nz, the engine power and the three actuator positions."""
INPUTS = ("throttle", "elevator_cmd_deg", "aileron_cmd_deg", "rudder_cmd_deg")
INITIAL_STATE = ("init_vt_fps", "init_h_ft", "init_alpha_deg", "init_beta_deg", "init_phi_deg", "init_theta_deg",
                 "init_psi_deg", "init_p_dps", "init_q_dps", "init_r_dps", "init_pn_ft", "init_pe_ft")
DESIGN = tuple(p.name.lower() for p in ParamIndex if p < N_DESIGN_PARAMS)
_ANGLES = (StateIndex.ALPHA_RAD, StateIndex.BETA_RAD, StateIndex.PHI_RAD, StateIndex.THETA_RAD, StateIndex.PSI_RAD,
           StateIndex.P_RPS, StateIndex.Q_RPS, StateIndex.R_RPS)
_LIMITS = (ParamIndex.ELEVATOR_LIMIT_DEG, ParamIndex.AILERON_LIMIT_DEG, ParamIndex.RUDDER_LIMIT_DEG)


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_f16_fmu(tmp_path_factory.mktemp("fmu") / "f16.fmu")


@pytest.fixture(scope="module")
def unzipped(fmu_path: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, str]:
    description = read_model_description(str(fmu_path), validate=True)
    return description, extract(str(fmu_path), unzipdir=str(tmp_path_factory.mktemp("unzipped")))


@pytest.fixture(scope="module")
def cruise() -> TrimResult:
    return trim(AircraftParams(), 750.0, 15000.0)


class Fmu:
    """One instance of the FMU, driven by variable name; keeps the messages it logs."""

    def __init__(self, unzipped: tuple[Any, str], name: str = "f16") -> None:
        description, folder = unzipped
        self.vr = {v.name: v.valueReference for v in description.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self._logger = fmi2CallbackLoggerTYPE(self._log)  # held here: the FMU calls it for its whole life
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = self._logger
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.slave = FMU2Slave(guid=description.guid, unzipDirectory=folder,
                               modelIdentifier=description.coSimulation.modelIdentifier, instanceName=name)
        self.slave.instantiate(callbacks=self._callbacks)
        self.t_s = 0.0

    def _log(self, env: c_void_p, name: bytes, status: int, category: bytes, message: bytes) -> None:
        self.messages.append((status, message.decode()))

    def errors(self) -> list[str]:
        return [text for status, text in self.messages if status >= FMI2_ERROR]

    def set(self, values: dict[str, float]) -> None:
        self.slave.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def get(self, names: tuple[str, ...] = OUTPUTS) -> FloatArray:
        return np.array(self.slave.getReal([self.vr[k] for k in names]))

    def start(self, values: dict[str, float]) -> None:
        self.set(values)
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()
        self.t_s = 0.0

    def step(self, h_s: float) -> None:
        self.slave.doStep(self.t_s, h_s)
        self.t_s += h_s

    def close(self) -> None:
        self.slave.freeInstance()


@pytest.fixture
def open_fmus() -> Iterator[list[Fmu]]:
    """The instances a test opens with :func:`new_fmu`, freed after it."""
    made: list[Fmu] = []
    yield made
    for fmu in made:
        fmu.close()


def new_fmu(open_fmus: list[Fmu], unzipped: tuple[Any, str], name: str = "f16") -> Fmu:
    fmu = Fmu(unzipped, name)
    open_fmus.append(fmu)
    return fmu


def start_values(state: FloatArray, controls: FloatArray) -> dict[str, float]:
    """FMU initial-state parameters (deg, deg/s) and inputs for one 16-column state and physical controls."""
    values = {f"init_{name}": float(state[index]) for name, index in (
        ("vt_fps", StateIndex.VT_FPS), ("h_ft", StateIndex.H_FT), ("pn_ft", StateIndex.PN_FT),
        ("pe_ft", StateIndex.PE_FT))}
    for index in _ANGLES:
        name = index.name.lower().replace("_rad", "_deg").replace("_rps", "_dps")
        values[f"init_{name}"] = float(state[index] * DEG_PER_RAD)
    values.update(zip(INPUTS, (float(v) for v in controls), strict=True))
    return values


def design_values(params: FloatArray) -> dict[str, float]:
    return {name: float(params[index]) for name, index in zip(DESIGN, list(ParamIndex)[:N_DESIGN_PARAMS], strict=True)}


def python_outputs(source: SourceAircraft) -> FloatArray:
    """The Python aircraft's state in the units and order of :data:`OUTPUTS`."""
    x = source.state[0].copy()
    x[list(_ANGLES)] *= DEG_PER_RAD
    nz = source.observation()[0, ObsIndex.NZ_G]
    return np.concatenate([x[: StateIndex.H_FT + 1], [nz], x[StateIndex.POW_PCT:]])


def fmu_commands(commands: FloatArray, params: FloatArray, clip: bool) -> FloatArray:
    """Normalised commands to the FMU's inputs; ``clip=False`` leaves surface commands beyond the travel."""
    if clip:
        return physical_controls(commands, params)
    out = commands.copy()
    out[:, 0] = np.clip(out[:, 0], 0.0, 1.0)
    out[:, 1:] *= params[:, list(_LIMITS)]
    return out


def fly_both(fmu: Fmu, source: SourceAircraft, commands: FloatArray, h_s: float,
             clip: bool = True) -> tuple[FloatArray, FloatArray]:
    """Fly the FMU and the Python aircraft through the same (K, 4) normalised commands, ``h_s`` apart.

    Returns both (K + 1, 17) output histories, the start included.
    """
    p = source.param_matrix
    inputs = fmu_commands(commands, np.repeat(p, len(commands), axis=0), clip)
    ours, theirs = [fmu.get()], [python_outputs(source)]
    for k in range(len(commands)):
        fmu.set(dict(zip(INPUTS, inputs[k], strict=True)))
        fmu.step(h_s)
        if h_s == source.dt_s:
            source.step(commands[k : k + 1])
        else:
            source.advance(commands[k : k + 1], h_s)
        ours.append(fmu.get())
        theirs.append(python_outputs(source))
    return np.array(ours), np.array(theirs)


def doublet(trim_commands: FloatArray, column: int, amplitude: float, n_steps: int = 300,
            half_steps: int = 50) -> FloatArray:
    """Trim commands with +amplitude for ``half_steps``, -amplitude for as many, then trim again."""
    commands = np.repeat(trim_commands, n_steps, axis=0)
    commands[:half_steps, column] += amplitude
    commands[half_steps : 2 * half_steps, column] -= amplitude
    return commands


def started(open_fmus: list[Fmu], unzipped: tuple[Any, str], trims: TrimResult,
            dt_s: float = 0.01, extra: dict[str, float] | None = None) -> tuple[Fmu, SourceAircraft]:
    """The FMU and the Python aircraft, both started at the trim (the FMU with the trim's own parameters)."""
    source = SourceAircraft(AircraftParams(), dt_s)
    source.reset(trims)
    fmu = new_fmu(open_fmus, unzipped)
    values = design_values(trims.params[0]) | {"dt_s": dt_s}
    values |= start_values(trims.states[0], physical_controls(source.trim_commands, source.param_matrix)[0])
    fmu.start(values | (extra or {}))
    return fmu, source


# --- the package ------------------------------------------------------------------------------------------------


def test_the_fmu_is_a_co_simulation_fmu_with_the_contracted_variables(fmu_path: Path, unzipped: tuple[Any, str]
                                                                      ) -> None:
    description, _ = unzipped
    cs = description.coSimulation
    assert description.fmiVersion == "2.0" and description.modelExchange is None
    assert description.modelName == cs.modelIdentifier == "pilotcore_f16"
    assert cs.canHandleVariableCommunicationStepSize and not cs.canBeInstantiatedOnlyOncePerProcess
    assert not cs.needsExecutionTool
    by_causality: dict[str, list[str]] = {}
    for v in description.modelVariables:
        assert v.type == "Real"
        by_causality.setdefault(v.causality, []).append(v.name)
    assert by_causality == {"parameter": [*DESIGN, "dt_s", "fault_nan_after_s", *INITIAL_STATE],
                            "input": list(INPUTS), "output": list(OUTPUTS)}
    starts = {v.name: float(v.start) for v in description.modelVariables if v.start is not None}
    assert {k: starts[k] for k in DESIGN} == {k: float(v) for k, v in AircraftParams().to_dict().items()
                                              if k in DESIGN}
    assert starts["dt_s"] == 0.01 and starts["fault_nan_after_s"] == 0.0 and starts["init_vt_fps"] == 500.0
    assert all(starts[k] == 0.0 for k in (*INITIAL_STATE[1:], *INPUTS))
    names = set(zipfile.ZipFile(fmu_path).namelist())
    assert {"modelDescription.xml", "binaries/linux64/pilotcore_f16.so", "sources/f16_model.c",
            "sources/f16_tables.h", "sources/f16_variables.h"} <= names


def test_the_tables_header_holds_the_python_tables_bit_for_bit() -> None:
    header = fmu_build.tables_header()
    for name, (table, _) in fmu_build._TABLES.items():
        body = header.split(f"static const double {name}[", 1)[1].split("};", 1)[0].split("=", 1)[1]
        values = [float(v) for v in body.replace("{", " ").replace("}", " ").replace(",", " ").split()]
        assert values == table.ravel().tolist(), name
    assert f"#define F16_DEG_PER_RAD {DEG_PER_RAD!r}" in header
    # The C source reads the tables from the generated header only: no table entry typed into it.
    c_source = (SOURCE_DIR / "sources" / "f16_model.c").read_text()
    for entry in (tb.MIL_THRUST_TABLE[0, 0], tb.DAMP_TABLE[0, 0], tb.CZ_TABLE[-1], tb.MAX_THRUST_TABLE[-1, 0]):
        assert repr(float(entry)) in header and repr(float(entry)) not in c_source


def test_a_parameter_start_that_differs_from_the_python_default_is_refused(tmp_path: Path) -> None:
    source = tmp_path / "f16"
    shutil.copytree(SOURCE_DIR, source)
    xml = source / "modelDescription.xml"
    xml.write_text(xml.read_text().replace('start="20490.446"', 'start="20490.5"', 1))
    with pytest.raises(PilotcoreError, match=r"weight_lbf.*20490\.5.*20490\.446"):
        build_f16_fmu(tmp_path / "f16.fmu", source_dir=source)
    assert not (tmp_path / "f16.fmu").exists()


def test_a_compiler_error_is_one_line_naming_the_compiler_and_keeps_the_previous_fmu(tmp_path: Path) -> None:
    source = tmp_path / "f16"
    shutil.copytree(SOURCE_DIR, source)
    c_file = source / "sources" / "f16_model.c"
    c_file.write_text(c_file.read_text() + "\nthis is not C;\n")
    out = tmp_path / "out" / "f16.fmu"
    out.parent.mkdir()
    out.write_bytes(b"previous build")
    with pytest.raises(PilotcoreError) as caught:
        build_f16_fmu(out, source_dir=source)
    message = str(caught.value)
    assert message.startswith("gcc failed to compile the F-16 FMU") and "error" in message and "\n" not in message
    assert out.read_bytes() == b"previous build"
    assert sorted(p.name for p in out.parent.iterdir()) == ["f16.fmu"]
    with pytest.raises(PilotcoreError, match="no-such-cc-for-pilotcore: C compiler not found"):
        build_f16_fmu(out, compiler="no-such-cc-for-pilotcore")


def test_fmpy_simulates_the_fmu_with_its_default_experiment(fmu_path: Path) -> None:
    result = simulate_fmu(str(fmu_path), stop_time=1.0, output_interval=0.1,
                          start_values={"init_vt_fps": 600.0, "init_h_ft": 10000.0, "throttle": 0.5})
    assert len(result) == 11 and np.all(np.isfinite(result["vt_fps"]))
    assert result["h_ft"][-1] < 10000.0  # level at zero alpha: too little lift, it sinks
    assert result["power_pct"][0] == pytest.approx(64.94 * 0.5, rel=1e-15)


# --- the flights ------------------------------------------------------------------------------------------------


def test_a_held_trim_stays_at_the_trim_and_equals_python(open_fmus: list[Fmu], unzipped: tuple[Any, str],
                                                          cruise: TrimResult) -> None:
    fmu, source = started(open_fmus, unzipped, cruise)
    ours, theirs = fly_both(fmu, source, np.repeat(source.trim_commands, 200, axis=0), 0.01)
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE
    drift = np.abs(ours[-1] - ours[0])
    moving = [OUTPUTS.index("pn_ft")]
    assert np.max(np.delete(drift, moving)) < 1e-9
    assert ours[-1, moving[0]] - ours[0, moving[0]] == pytest.approx(750.0 * 2.0, rel=1e-9)


@pytest.mark.parametrize(("column", "amplitude"), [(1, 0.05), (2, 0.05), (3, 0.05), (0, 0.7)],
                         ids=["elevator", "aileron", "rudder", "throttle"])
def test_a_doublet_equals_python(open_fmus: list[Fmu], unzipped: tuple[Any, str], cruise: TrimResult,
                                 column: int, amplitude: float) -> None:
    fmu, source = started(open_fmus, unzipped, cruise)
    ours, theirs = fly_both(fmu, source, doublet(source.trim_commands, column, amplitude), 0.01)
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE
    speed_and_alpha = [OUTPUTS.index("vt_fps"), OUTPUTS.index("alpha_deg")]
    assert np.max(np.abs(ours[:, speed_and_alpha] - ours[0, speed_and_alpha])) > 1e-3  # the doublet moved it


def test_the_engine_lag_equals_python_through_every_branch(open_fmus: list[Fmu], unzipped: tuple[Any, str],
                                                           cruise: TrimResult) -> None:
    """Idle to full afterburner (RTAU's slow end at 0.1, its ramp, PDOT above 50 percent), then back below 50
    percent with a throttle of 0.74, just under TGEAR's break at 0.77, then part throttle."""
    source = SourceAircraft(AircraftParams())
    states = cruise.states.copy()
    states[0, StateIndex.POW_PCT] = 0.0
    idle = normalise_controls(cruise.controls, cruise.params)
    idle[0, 0] = 0.0
    source.reset_states(states, idle)
    fmu = new_fmu(open_fmus, unzipped)
    fmu.start(start_values(states[0], physical_controls(idle, source.param_matrix)[0]))
    commands = idle.repeat(1000, axis=0)
    commands[:600, 0], commands[600:900, 0], commands[900:, 0] = 1.0, 0.74, 0.3
    ours, theirs = fly_both(fmu, source, commands, 0.01)
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE
    power = ours[:, OUTPUTS.index("power_pct")]
    assert power[0] == 0.0 and power[600] > 90.0 and power[900] < 50.0


def test_commands_beyond_the_travel_hit_the_travel_and_rate_limits_as_python_does(
        open_fmus: list[Fmu], unzipped: tuple[Any, str], cruise: TrimResult) -> None:
    fmu, source = started(open_fmus, unzipped, cruise)
    commands = source.trim_commands.repeat(100, axis=0)
    commands[:50, 1:] += 1.5  # far beyond the travel: the FMU gets 1.5 x the limit in degrees
    commands[50:, 1:] -= 1.5
    ours, theirs = fly_both(fmu, source, commands, 0.01, clip=False)
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE
    elevator = ours[:, OUTPUTS.index("elevator_deg")]
    assert np.max(np.abs(np.diff(elevator))) / 0.01 == pytest.approx(60.0, rel=1e-9)
    assert 24.0 < elevator.max() <= 25.0


@pytest.mark.parametrize(("h_s", "dt_s"), [(0.05, 0.01), (0.025, 0.01), (0.1, 0.03)])
def test_a_long_communication_step_is_split_like_advance(open_fmus: list[Fmu], unzipped: tuple[Any, str],
                                                         cruise: TrimResult, h_s: float, dt_s: float) -> None:
    fmu, source = started(open_fmus, unzipped, cruise, dt_s=dt_s)
    n = round(3.0 / h_s)
    ours, theirs = fly_both(fmu, source, doublet(source.trim_commands, 1, 0.05, n, round(0.5 / h_s)), h_s)
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE


def test_design_parameters_reach_the_model(open_fmus: list[Fmu], unzipped: tuple[Any, str]) -> None:
    params = AircraftParams().replace(weight_lbf=24000.0, xcg_cbar=0.30, jx_slugft2=11000.0, jz_slugft2=70000.0,
                                      jxz_slugft2=1200.0, engine_momentum_slugft2ps=220.0, thrust_scale=1.1,
                                      actuator_bandwidth_rps=15.0, elevator_limit_deg=22.0,
                                      aileron_rate_limit_dps=50.0)
    trims = trim(params, 700.0, 12000.0)
    source = SourceAircraft(params)
    source.reset(trims)
    fmu = new_fmu(open_fmus, unzipped)
    fmu.start(design_values(trims.params[0])
              | start_values(trims.states[0], physical_controls(source.trim_commands, source.param_matrix)[0]))
    commands = doublet(source.trim_commands, 1, 0.1)
    commands[:, 2:] = doublet(source.trim_commands, 2, 0.3)[:, 2:]
    ours, theirs = fly_both(fmu, source, commands, 0.01)
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE
    assert fmu.get(DESIGN).tolist() == trims.params[0, :N_DESIGN_PARAMS].tolist()


def test_psi_is_not_wrapped(open_fmus: list[Fmu], unzipped: tuple[Any, str], cruise: TrimResult) -> None:
    states = cruise.states.copy()
    states[0, StateIndex.PSI_RAD] = 400.0 * RAD_PER_DEG
    trims = TrimResult(states, cruise.controls, cruise.converged, cruise.residual, cruise.reasons, cruise.params)
    fmu, source = started(open_fmus, unzipped, trims)
    assert fmu.get(("psi_deg",))[0] == pytest.approx(400.0, rel=1e-14)
    ours, theirs = fly_both(fmu, source, doublet(source.trim_commands, 3, 0.2, 100), 0.01)
    assert np.max(np.abs(ours - theirs)) <= TOLERANCE


def test_instances_in_one_process_fly_independently(open_fmus: list[Fmu], unzipped: tuple[Any, str],
                                                    cruise: TrimResult) -> None:
    a, _ = started(open_fmus, unzipped, cruise)
    b, _ = started(open_fmus, unzipped, cruise, extra={"init_q_dps": 2.0, "weight_lbf": 22000.0})
    c, _ = started(open_fmus, unzipped, cruise)
    histories: list[list[FloatArray]] = [[], [], []]
    for _ in range(150):  # interleaved, as a host stepping several FMUs would
        for fmu, history in zip((a, b, c), histories, strict=True):
            fmu.step(0.01)
            history.append(fmu.get())
    ha, hb, hc = (np.array(h) for h in histories)
    assert np.array_equal(ha, hc)
    assert np.max(np.abs(ha - hb)) > 1.0
    assert b.get(("weight_lbf",))[0] == 22000.0 and a.get(("weight_lbf",))[0] == AircraftParams().weight_lbf


def test_a_wrong_model_is_caught(open_fmus: list[Fmu], tmp_path: Path, cruise: TrimResult) -> None:
    """The comparison fails for real: a copy whose CZ elevator term reads 0.20 instead of the book's 0.19."""
    source_dir = tmp_path / "f16"
    shutil.copytree(SOURCE_DIR, source_dir)
    c_file = source_dir / "sources" / "f16_model.c"
    text = c_file.read_text()
    assert "- 0.19 * (el / 25.0)" in text
    c_file.write_text(text.replace("- 0.19 * (el / 25.0)", "- 0.20 * (el / 25.0)", 1))
    path = build_f16_fmu(tmp_path / "wrong.fmu", source_dir=source_dir)
    wrong = (read_model_description(str(path)), extract(str(path), unzipdir=str(tmp_path / "wrong")))
    fmu, source = started(open_fmus, wrong, cruise)
    ours, theirs = fly_both(fmu, source, doublet(source.trim_commands, 1, 0.05), 0.01)
    assert np.max(np.abs(ours - theirs)) > 1e3 * TOLERANCE


# --- the FMI contract -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("values", "message"), [
    ({"init_vt_fps": 0.0}, "init_vt_fps must be > 0"),
    ({"weight_lbf": 0.0}, "weight_lbf must be > 0"),
    ({"g_fps2": -32.17}, "g_fps2 must be > 0"),
    ({"dt_s": 0.0}, "dt_s must be > 0"),
    ({"init_alpha_deg": math.nan}, "init_alpha_deg must be finite"),
    ({"jxz_slugft2": 30000.0}, "jx_slugft2 * jz_slugft2 must exceed jxz_slugft2^2"),
])
def test_an_impossible_start_fails_exit_initialization_with_one_message(
        open_fmus: list[Fmu], unzipped: tuple[Any, str], values: dict[str, float], message: str) -> None:
    fmu = new_fmu(open_fmus, unzipped)
    with pytest.raises(FMICallException) as caught:
        fmu.start(values)
    assert caught.value.function == "fmi2ExitInitializationMode" and caught.value.status == FMI2_ERROR
    assert len(fmu.errors()) == 1 and message in fmu.errors()[0]


def test_the_default_start_is_possible(open_fmus: list[Fmu], unzipped: tuple[Any, str]) -> None:
    fmu = new_fmu(open_fmus, unzipped)
    fmu.start({})
    fmu.step(0.1)
    assert fmu.errors() == [] and np.all(np.isfinite(fmu.get()))


def test_fault_injection_turns_every_output_nan_after_its_time(open_fmus: list[Fmu], unzipped: tuple[Any, str],
                                                               cruise: TrimResult) -> None:
    fmu, _ = started(open_fmus, unzipped, cruise, extra={"fault_nan_after_s": 0.5})
    for _ in range(100):
        fmu.step(0.01)  # returns fmi2OK throughout
        outputs = fmu.get()
        if fmu.t_s < 0.5 - 1e-9:
            assert np.all(np.isfinite(outputs)), fmu.t_s
        elif fmu.t_s > 0.5 + 1e-9:
            assert np.all(np.isnan(outputs)), fmu.t_s
    assert fmu.errors() == []
    assert fmu.get(("init_vt_fps",))[0] == 750.0  # parameters still read back


def test_a_non_finite_state_or_input_fails_the_step(open_fmus: list[Fmu], unzipped: tuple[Any, str]) -> None:
    climbing = new_fmu(open_fmus, unzipped)
    climbing.start({"init_h_ft": 142_000.0, "init_theta_deg": 30.0, "throttle": 1.0})  # to the atmosphere's top
    with pytest.raises(FMICallException) as caught:
        climbing.step(2.0)
    assert caught.value.status == FMI2_ERROR and "state became non-finite" in climbing.errors()[0]
    with pytest.raises(FMICallException):
        climbing.step(0.01)
    fed_nan = new_fmu(open_fmus, unzipped)
    fed_nan.start({})
    fed_nan.set({"throttle": math.nan})
    with pytest.raises(FMICallException):
        fed_nan.step(0.01)
    assert "input throttle is not finite" in fed_nan.errors()[0]


def test_reset_returns_to_the_instantiated_state(open_fmus: list[Fmu], unzipped: tuple[Any, str],
                                                 cruise: TrimResult) -> None:
    description, _ = unzipped
    fmu, _ = started(open_fmus, unzipped, cruise, extra={"weight_lbf": 25000.0})
    for _ in range(20):
        fmu.step(0.01)
    fmu.slave.reset()
    starts = {v.name: float(v.start) for v in description.modelVariables if v.start is not None}
    assert dict(zip(starts, fmu.get(tuple(starts)), strict=True)) == starts
    fresh, _ = started(open_fmus, unzipped, cruise)
    source = SourceAircraft(AircraftParams())
    source.reset(cruise)
    fmu.start(design_values(cruise.params[0])
              | start_values(cruise.states[0], physical_controls(source.trim_commands, source.param_matrix)[0]))
    for _ in range(50):
        fmu.step(0.01)
        fresh.step(0.01)
    assert np.array_equal(fmu.get(), fresh.get())


def test_wrong_calls_are_errors_with_a_message(open_fmus: list[Fmu], unzipped: tuple[Any, str],
                                               cruise: TrimResult) -> None:
    fmu, _ = started(open_fmus, unzipped, cruise)
    with pytest.raises(FMICallException):
        fmu.set({"weight_lbf": 1.0})
    assert "weight_lbf is a fixed parameter" in fmu.errors()[-1]
    with pytest.raises(FMICallException):
        fmu.slave.getReal([10_000])
    assert "unknown value reference 10000" in fmu.errors()[-1]
    with pytest.raises(FMICallException):
        fmu.set({"vt_fps": 1.0})
    with pytest.raises(FMICallException):
        fmu.slave.getInteger([0])
    with pytest.raises(FMICallException):
        fmu.slave.getFMUstate()
    with pytest.raises(FMICallException):
        fmu.slave.getDirectionalDerivative([0], [1], [1.0])
    fmu.step(0.01)  # still flying after refused calls
    assert np.all(np.isfinite(fmu.get()))
