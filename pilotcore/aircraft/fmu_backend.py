"""A black-box target as an FMU: an FMI 2.0 co-simulation unit driven only through its inputs and outputs.

Aircraft models leave Simulink, Dymola or OpenModelica as FMUs; this backend flies one behind the same interface
as the source and the JSBSim targets: reset to trims, step normalised commands, observe the 18-column table.
The FMU is loaded with fmpy (its shared library through ctypes, never imported as Python) and every instance of
a batch is its own FMU instance.

A **mapping file** beside the FMU (``<name>.mapping.yaml``, or the path ``mapping`` names) says what is what:

- ``inputs``: the FMU inputs that are the throttle and the three surfaces, each with the value a normalised
  command of 1 stands for (``limit``, in the FMU's unit) and a ``sign`` (-1 where the FMU's convention is the
  opposite of the book's: positive aileron rolls left, positive elevator is trailing edge down);
- ``outputs``: the FMU variable (and its unit) of each flight-state column: airspeed, alpha, beta, the three
  attitudes, P, Q, R, the north/east position, the altitude and the normal load factor;
- ``initial``: the parameters that set the start state (airspeed, altitude, alpha, beta, attitudes, P, Q, R),
  which the trimmer and the perturbed starts write before each initialisation;
- optional ``parameters`` (fixed values of the FMU's own parameters), ``step_s`` (the communication step, the
  backend's ``dt_s``) and ``mass`` (the weight and inertia parameters a weight sweep scales).

The FMU must start its internal states (engine, actuators) at equilibrium with the inputs it holds at
initialisation. The trim is then the project's own: wings level at (vt, h), the throttle, the surfaces, alpha
and beta solved by Gauss-Newton so that one communication step from the start leaves airspeed, alpha, beta and
the body rates where they were (the six equations of the source's trim, on the black box's flight alone).

Like the JSBSim backend, surface authority and an actuator lag are applied between the normalised command and
the FMU (:class:`FmuParams`), and design changes of the FMU's own parameters go through ``parameters``: an
updated target is the same FMU with other parameter values.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import itertools
import json
import math
import os
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from pilotcore.aircraft.jsbsim_backend import SURFACE_LIMITS_DEG
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.errors import ConfigError, PilotcoreError, TrimError
from pilotcore.settings import unknown_key_error
from pilotcore.units import RAD_PER_DEG

FloatArray = npt.NDArray[np.float64]

COMMANDS = ("throttle", "elevator", "aileron", "rudder")
"""The mapping's ``inputs`` keys, in the order of a normalised command row."""

_DIMENSIONS: dict[str, dict[str, float]] = {
    # FMU unit -> factor to pilotcore's unit of that dimension (ft/s, rad, rad/s, ft, g)
    "speed": {"ft/s": 1.0, "m/s": 1.0 / 0.3048, "kt": 1852.0 / 3600.0 / 0.3048, "km/h": 1000.0 / 3600.0 / 0.3048},
    "angle": {"rad": 1.0, "deg": RAD_PER_DEG},
    "rate": {"rad/s": 1.0, "deg/s": RAD_PER_DEG},
    "length": {"ft": 1.0, "m": 1.0 / 0.3048},
    "load": {"g": 1.0},
}
_OUTPUTS: dict[str, tuple[ObsIndex, str]] = {
    "vt_fps": (ObsIndex.VT_FPS, "speed"), "alpha_rad": (ObsIndex.ALPHA_RAD, "angle"),
    "beta_rad": (ObsIndex.BETA_RAD, "angle"), "phi_rad": (ObsIndex.PHI_RAD, "angle"),
    "theta_rad": (ObsIndex.THETA_RAD, "angle"), "psi_rad": (ObsIndex.PSI_RAD, "angle"),
    "p_rps": (ObsIndex.P_RPS, "rate"), "q_rps": (ObsIndex.Q_RPS, "rate"), "r_rps": (ObsIndex.R_RPS, "rate"),
    "pn_ft": (ObsIndex.PN_FT, "length"), "pe_ft": (ObsIndex.PE_FT, "length"), "h_ft": (ObsIndex.H_FT, "length"),
    "nz_g": (ObsIndex.NZ_G, "load"),
}
"""The mapping's ``outputs`` keys: the observation column each fills and its dimension."""
_INITIAL: dict[str, str] = {
    "vt_fps": "speed", "h_ft": "length", "alpha_rad": "angle", "beta_rad": "angle", "phi_rad": "angle",
    "theta_rad": "angle", "psi_rad": "angle", "p_rps": "rate", "q_rps": "rate", "r_rps": "rate",
}
"""The mapping's ``initial`` keys (all required) and their dimensions."""

# Trim: free variables (throttle, elevator, alpha, aileron, rudder, beta) and their finite-difference steps; the
# six residuals are the change over one communication step of vt, alpha, beta, P, Q, R, per second.
_FREE_STEPS = np.array([1e-5, 1e-5, 1e-6, 1e-5, 1e-5, 1e-6])
_RESIDUAL_OUTPUTS = [list(_OUTPUTS).index(k) for k in ("vt_fps", "alpha_rad", "beta_rad", "p_rps", "q_rps", "r_rps")]
_RESIDUAL_SCALE = np.array([1e-2, 1.0, 1.0, 1.0, 1.0, 1.0])
"""ft/s^2 weighs less than rad/s: the airspeed residual in units comparable with the angular ones."""
TRIM_TOLERANCE = 1e-9
"""Largest accepted scaled residual (root-sum-square) of a trim."""
_TRIM_ITERATIONS = 40


@dataclass(frozen=True)
class Variable:
    """One FMU variable the mapping names: its value reference, the factor to pilotcore's unit and a sign."""

    name: str
    """The variable's name in the FMU's modelDescription.xml."""
    reference: int
    """Its value reference (what fmi2GetReal / fmi2SetReal take)."""
    factor: float = 1.0
    """pilotcore value = sign x factor x FMU value (for an input: FMU value = sign x limit x command)."""
    sign: float = 1.0
    """+1, or -1 where the FMU's sign convention is the opposite of the book's."""


@dataclass(frozen=True)
class FmuMapping:
    """A mapping file, checked against the FMU's model description."""

    path: Path
    """The mapping file read."""
    inputs: tuple[Variable, ...]
    """Throttle, elevator, aileron, rudder (:data:`COMMANDS`); ``factor`` is the FMU value of a command of 1."""
    outputs: dict[str, Variable]
    """By observation key (:data:`_OUTPUTS`)."""
    initial: dict[str, Variable]
    """By start-state key (:data:`_INITIAL`); ``factor`` converts pilotcore's unit from the FMU's."""
    parameters: dict[str, float]
    """Fixed values of FMU parameters, by name, set before every initialisation."""
    step_s: float
    """The communication step, s: one backend step is one fmi2DoStep of this length."""
    weight: str
    """The FMU parameter a weight sweep scales ("" when the mapping names none)."""
    inertias: tuple[str, ...]
    """The inertia parameters scaled with the weight."""


@dataclass(frozen=True)
class FmuDescription:
    """What the model description of an FMU says that this backend needs."""

    path: Path
    """The FMU file."""
    guid: str
    """Its GUID (checked by the FMU at instantiation)."""
    model_identifier: str
    """The co-simulation model identifier: the shared library's name."""
    variables: dict[str, Any]
    """fmpy's ScalarVariable objects by name."""
    parameter_starts: dict[str, float]
    """Start values of the Real parameters, by name."""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def describe(fmu: Path) -> FmuDescription:
    """The model description of ``fmu``, refused with one line when the file is missing, not an FMU, not FMI
    2.0 or has no co-simulation interface."""
    import fmpy

    if not fmu.is_file():
        raise ConfigError(f"{fmu}: no such FMU file")
    if not zipfile.is_zipfile(fmu):
        raise ConfigError(f"{fmu}: not an FMU (not a zip archive)")
    try:
        md = fmpy.read_model_description(str(fmu), validate=False)
    except Exception as exc:  # fmpy raises bare exceptions for a corrupt archive or XML
        raise ConfigError(f"{fmu}: unreadable model description ({_one_line(exc)})") from None
    if md.fmiVersion != "2.0":
        raise ConfigError(f"{fmu}: FMI {md.fmiVersion}; this backend drives FMI 2.0 co-simulation FMUs")
    if md.coSimulation is None:
        kinds = "model exchange only" if md.modelExchange is not None else "no interface"
        raise ConfigError(f"{fmu}: {kinds}; pilotcore drives co-simulation FMUs (export it for co-simulation)")
    if md.coSimulation.canBeInstantiatedOnlyOncePerProcess:
        raise ConfigError(f"{fmu}: it can be instantiated only once per process; pilotcore flies a batch of instances "
                          "and trims with one more (export it without that restriction)")
    variables = {v.name: v for v in md.modelVariables}
    starts = {v.name: float(v.start) for v in md.modelVariables
              if v.causality == "parameter" and v.type == "Real" and v.start is not None}
    return FmuDescription(fmu, md.guid, md.coSimulation.modelIdentifier, variables, starts)


def _entry(where: str, raw: Any, keys: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(raw).__name__} {raw!r}")
    for key in raw:
        if key not in keys:
            raise unknown_key_error(where, key, list(keys))
    if not isinstance(raw.get("variable"), str) or not raw["variable"]:
        raise ConfigError(f"{where}.variable: expected the name of an FMU variable, got {raw.get('variable')!r}")
    return dict(raw)


def _variable(where: str, name: str, md: FmuDescription, causalities: tuple[str, ...]) -> Any:
    found = md.variables.get(name)
    if found is None:
        raise ConfigError(f"{where}: the FMU {md.path.name} has no variable '{name}'")
    if found.type != "Real" or found.causality not in causalities:
        raise ConfigError(f"{where}: '{name}' is a {found.causality} {found.type}; expected a Real "
                          f"{' or '.join(causalities)}")
    return found


def _factor(where: str, dimension: str, unit: Any) -> float:
    units = _DIMENSIONS[dimension]
    if unit not in units:
        raise ConfigError(f"{where}.unit: expected one of {', '.join(units)} for this {dimension}, got {unit!r}")
    return units[unit]


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def mapping_path(fmu: Path, mapping: str = "") -> Path:
    """The mapping file of ``fmu``: ``mapping`` if given, else ``<fmu without .fmu>.mapping.yaml`` beside it."""
    return Path(mapping) if mapping else fmu.with_suffix(".mapping.yaml")


def read_mapping(path: Path, md: FmuDescription) -> FmuMapping:
    """The mapping file at ``path``, every variable checked against ``md``; one line per problem."""
    if not path.is_file():
        raise ConfigError(f"{path}: no mapping file for the FMU {md.path.name} (it names the FMU's inputs and "
                          "outputs; docs/fmu.md)")
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: unreadable mapping ({_one_line(exc)})") from None
    top = ("inputs", "outputs", "initial", "parameters", "step_s", "mass")
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{path}: expected a mapping with {', '.join(top[:3])}")
    for key in raw:
        if key not in top:
            raise unknown_key_error(str(path), key, list(top))
    for key in top[:3]:
        if not isinstance(raw.get(key), Mapping):
            raise ConfigError(f"{path}: {key}: expected a mapping, got {raw.get(key)!r}")
    inputs = []
    for command in COMMANDS:
        where = f"{path}: inputs.{command}"
        if command not in raw["inputs"]:
            raise ConfigError(f"{where}: missing (the inputs name {', '.join(COMMANDS)})")
        entry = _entry(where, raw["inputs"][command], ("variable", "limit", "sign"))
        variable = _variable(f"{where}.variable", entry["variable"], md, ("input",))
        limit = _number(f"{where}.limit", entry.get("limit", 1.0))
        sign = _number(f"{where}.sign", entry.get("sign", 1.0))
        if limit <= 0.0 or sign not in (1.0, -1.0):
            raise ConfigError(f"{where}: limit must be > 0 and sign 1 or -1, got {limit:g} and {sign:g}")
        inputs.append(Variable(variable.name, variable.valueReference, limit, sign))
    for key in raw["inputs"]:
        if key not in COMMANDS:
            raise unknown_key_error(f"{path}: inputs", key, list(COMMANDS))
    outputs = {}
    for key, (_, dimension) in _OUTPUTS.items():
        where = f"{path}: outputs.{key}"
        if key not in raw["outputs"]:
            raise ConfigError(f"{where}: missing (the outputs name {', '.join(_OUTPUTS)})")
        entry = _entry(where, raw["outputs"][key], ("variable", "unit", "sign"))
        variable = _variable(f"{where}.variable", entry["variable"], md, ("output", "local"))
        sign = _number(f"{where}.sign", entry.get("sign", 1.0))
        outputs[key] = Variable(variable.name, variable.valueReference,
                                _factor(where, dimension, entry.get("unit", next(iter(_DIMENSIONS[dimension])))),
                                sign)
    for key in raw["outputs"]:
        if key not in _OUTPUTS:
            raise unknown_key_error(f"{path}: outputs", key, list(_OUTPUTS))
    initial = {}
    for key, dimension in _INITIAL.items():
        where = f"{path}: initial.{key}"
        if key not in raw["initial"]:
            raise ConfigError(f"{where}: missing (the initial state names {', '.join(_INITIAL)})")
        entry = _entry(where, raw["initial"][key], ("variable", "unit"))
        variable = _variable(f"{where}.variable", entry["variable"], md, ("parameter", "input"))
        initial[key] = Variable(variable.name, variable.valueReference,
                                _factor(where, dimension, entry.get("unit", next(iter(_DIMENSIONS[dimension])))))
    for key in raw["initial"]:
        if key not in _INITIAL:
            raise unknown_key_error(f"{path}: initial", key, list(_INITIAL))
    parameters = _parameters(f"{path}: parameters", raw.get("parameters") or {}, md)
    step_s = _number(f"{path}: step_s", raw.get("step_s", 0.01))
    if not 0.0 < step_s <= 0.05:
        raise ConfigError(f"{path}: step_s: must be in (0, 0.05] s, got {step_s:g}")
    mass = raw.get("mass") or {}
    if not isinstance(mass, Mapping):
        raise ConfigError(f"{path}: mass: expected a mapping with weight and inertias, got {mass!r}")
    for key in mass:
        if key not in ("weight", "inertias"):
            raise unknown_key_error(f"{path}: mass", key, ["inertias", "weight"])
    weight = str(mass.get("weight", ""))
    inertias = tuple(str(name) for name in mass.get("inertias", ()))
    for name in (weight, *inertias) if weight else inertias:
        _variable(f"{path}: mass", name, md, ("parameter",))
    return FmuMapping(path, tuple(inputs), outputs, initial, parameters, step_s, weight, inertias)


def _parameters(where: str, raw: Any, md: FmuDescription) -> dict[str, float]:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping of FMU parameter names to numbers, got {raw!r}")
    out = {}
    for name, value in raw.items():
        _variable(f"{where}.{name}", str(name), md, ("parameter",))
        out[str(name)] = _number(f"{where}.{name}", value)
    return out


@dataclass(frozen=True)
class FmuParams:
    """An FMU target and its design changes (``params.yaml: aircraft.target`` with ``fmu:``)."""

    fmu: str
    """Path of the co-simulation FMU (FMI 2.0)."""
    mapping: str = ""
    """Path of its mapping file ("" : ``<fmu without .fmu>.mapping.yaml`` beside it)."""
    parameters: tuple[tuple[str, float], ...] = ()
    """Values of the FMU's own parameters (name, value), over the mapping's: the design changes."""
    elevator_authority: float = 1.0
    """Fraction of the mapped elevator deflection per unit normalised command (1 keeps the model's)."""
    aileron_authority: float = 1.0
    """Fraction of the mapped aileron deflection per unit normalised command (1 keeps the model's)."""
    rudder_authority: float = 1.0
    """Fraction of the mapped rudder deflection per unit normalised command (1 keeps the model's)."""
    actuator_lag_s: float = 0.0
    """Time constant of a first-order lag on the three surface commands, in series with the FMU, s (0: none)."""

    @property
    def model(self) -> str:
        """The aircraft's name: ``fmu:<path>``."""
        return f"fmu:{self.fmu}"

    @property
    def authority(self) -> FloatArray:
        """Per command (throttle, elevator, aileron, rudder): the factor from our command to the mapped one."""
        return np.array([1.0, self.elevator_authority, self.aileron_authority, self.rudder_authority])

    def content_hash(self) -> str:
        """Of the FMU's bytes, its mapping file and every setting here: another FMU at the same path is another
        aircraft."""
        fmu = Path(self.fmu)
        payload = json.dumps({"fmu": hashlib.sha256(fmu.read_bytes()).hexdigest(),
                              "mapping": hashlib.sha256(mapping_path(fmu, self.mapping).read_bytes()).hexdigest(),
                              "parameters": self.parameters, **{k: getattr(self, k) for k in _BACKEND_KEYS}},
                             sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def parameter_values(self) -> dict[str, float]:
        return dict(self.parameters)

    def with_parameters(self, values: Mapping[str, float]) -> FmuParams:
        """A copy whose FMU parameters are ``values`` (sorted, so equal designs compare equal)."""
        return replace(self, parameters=tuple(sorted((str(k), float(v)) for k, v in values.items())))

    def validate(self, where: str) -> None:
        for name in ("elevator_authority", "aileron_authority", "rudder_authority"):
            if not 0.1 <= getattr(self, name) <= 2.0:
                raise ConfigError(f"{where}.{name}: must be in [0.1, 2] (1 keeps the model's), got "
                                  f"{getattr(self, name)}")
        if self.actuator_lag_s < 0.0:
            raise ConfigError(f"{where}.actuator_lag_s: must be >= 0 s, got {self.actuator_lag_s}")

    @classmethod
    def from_mapping(cls, mapping: Any, where: str, built_later: bool = False) -> FmuParams:
        """From ``params.yaml``: ``model: fmu:<path>`` (required), ``mapping``, ``parameters`` (name: value) and
        the backend settings. The JSBSim-only keys a profile inherits from a JSBSim target are accepted at their
        neutral values only (``fbw_override: false``, mass changes 0): an FMU changes its own parameters. The FMU
        and its mapping are read and checked here, so a typo stops the run before it starts; with ``built_later``
        (a pipeline whose fmu stage builds it) a missing FMU is checked when the aircraft is made instead."""
        if not isinstance(mapping, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {mapping!r}")
        known = ("model", "mapping", "parameters", *_BACKEND_KEYS, *_JSBSIM_NEUTRAL)
        for key in mapping:
            if key not in known:
                raise unknown_key_error(where, key, list(known))
        model = mapping.get("model")
        if not isinstance(model, str) or not is_fmu_name(model):
            raise ConfigError(f"{where}.model: expected fmu:<path of an FMU>, got {model!r}")
        for key, neutral in _JSBSIM_NEUTRAL.items():
            if key in mapping and mapping[key] != neutral:
                raise ConfigError(f"{where}.{key}: a JSBSim setting; an FMU target changes its own parameters "
                                  f"(parameters:), so set it to {neutral!r} or leave it out")
        if "mapping" in mapping and (not isinstance(mapping["mapping"], str) or not mapping["mapping"]):
            raise ConfigError(f"{where}.mapping: expected the path of a mapping file, got {mapping['mapping']!r}")
        numbers: dict[str, Any] = {k: _number(f"{where}.{k}", mapping[k]) for k in _BACKEND_KEYS if k in mapping}
        params = cls(fmu=model[len("fmu:"):], mapping=mapping.get("mapping", ""), **numbers)
        params.validate(where)
        raw = mapping.get("parameters") or {}
        if built_later and not Path(params.fmu).exists():
            if not isinstance(raw, Mapping):
                raise ConfigError(f"{where}.parameters: expected a mapping of FMU parameter names to numbers")
            return params.with_parameters({str(k): _number(f"{where}.parameters.{k}", v) for k, v in raw.items()})
        md = describe(Path(params.fmu))
        read_mapping(mapping_path(Path(params.fmu), params.mapping), md)
        return params.with_parameters(_parameters(f"{where}.parameters", raw, md))


_BACKEND_KEYS = ("elevator_authority", "aileron_authority", "rudder_authority", "actuator_lag_s")
"""The settings applied between the normalised command and any black box (the JSBSim backend's too)."""
_JSBSIM_NEUTRAL: dict[str, Any] = {"fbw_override": False, "empty_weight_lbf": 0.0, "ixx_slugft2": 0.0,
                                   "iyy_slugft2": 0.0, "izz_slugft2": 0.0, "ixz_slugft2": 0.0, "cg_aft_in": 0.0}
"""JSBSim's target keys and the value at which each changes nothing."""


def is_fmu_name(name: str) -> bool:
    """Whether an aircraft name is an FMU spec ``fmu:<path>``."""
    return name.startswith("fmu:") and len(name) > len("fmu:")


def heavier(params: FmuParams, fraction: float) -> tuple[FmuParams, float]:
    """``params`` made heavier by ``fraction`` of its weight, the inertias scaled alike (the mapping's ``mass``
    names which parameters), and the new weight in the FMU's unit of the weight parameter."""
    md = describe(Path(params.fmu))
    mapping = read_mapping(mapping_path(Path(params.fmu), params.mapping), md)
    if not mapping.weight:
        raise ConfigError(f"{mapping.path}: mass: names no weight parameter, so a weight sweep cannot scale it")
    values = {**md.parameter_starts, **mapping.parameters, **params.parameter_values()}
    scale = 1.0 + fraction
    scaled = {name: values[name] * scale for name in (mapping.weight, *mapping.inertias)}
    heavy = params if fraction == 0.0 else params.with_parameters({**params.parameter_values(), **scaled})
    return heavy, values[mapping.weight] * scale




def _extract(fmu: Path) -> Path:
    """The FMU unpacked once per content into the cache folder (instances share it; never written again)."""
    import fmpy

    digest = hashlib.sha256(fmu.read_bytes()).hexdigest()[:16]
    folder = Path(os.environ.get("PILOTCORE_CACHE", Path.home() / ".cache" / "pilotcore")) / "fmu" / digest
    if not (folder / "modelDescription.xml").exists():
        staging = folder.with_name(f"{digest}.tmp-{os.getpid()}")
        fmpy.extract(str(fmu), unzipdir=str(staging))
        try:
            os.replace(staging, folder)
        except OSError:  # another process unpacked it first
            import shutil

            shutil.rmtree(staging, ignore_errors=True)
    return folder


class _Log:
    """The FMU log messages of every instance in this process, by instance name (the last few kept), for the line
    that names a failure. One logger serves all instances: fmpy's logger proxy calls the logger registered last."""

    def __init__(self) -> None:
        self.messages: dict[bytes, list[str]] = {}
        self.callbacks: Any = None

    def __call__(self, component: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
        self.messages[instance] = [*self.messages.get(instance, [])[-4:], message.decode("utf-8", "replace")]

    def last(self, instance: str) -> str:
        found = self.messages.get(instance.encode())
        return f": {found[-1]}" if found else ""

    def forget(self, instance: str) -> None:
        self.messages.pop(instance.encode(), None)

    def callbacks_struct(self) -> Any:
        """The FMI callbacks every instance is given (made once)."""
        if self.callbacks is None:
            from fmpy import calloc, free
            from fmpy.fmi2 import (
                fmi2CallbackAllocateMemoryTYPE,
                fmi2CallbackFreeMemoryTYPE,
                fmi2CallbackFunctions,
                fmi2CallbackLoggerTYPE,
            )
            from fmpy.logging import addLoggerProxy

            callbacks = fmi2CallbackFunctions()
            callbacks.logger = fmi2CallbackLoggerTYPE(self)
            callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            addLoggerProxy(ctypes.byref(callbacks))
            self.callbacks = callbacks
        return self.callbacks


_LOG = _Log()
_NAMES = itertools.count()
"""Numbers the FMU instances of this process, so each has its own name in the log."""


class _Instance:
    """One FMU instance: (re)initialised at a start state with commands, stepped, read."""

    def __init__(self, md: FmuDescription, unzipped: Path, mapping: FmuMapping, index: int) -> None:
        from fmpy.fmi2 import FMU2Slave

        self.md, self.mapping = md, mapping
        self.name = f"pilotcore-{next(_NAMES)}" + ("-trim" if index < 0 else "")
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier=md.model_identifier,
                               instanceName=self.name)
        self.slave.instantiate(callbacks=_LOG.callbacks_struct())
        self.initialised = False
        self.out_refs = [v.reference for v in mapping.outputs.values()]
        self.out_scale = np.array([v.sign * v.factor for v in mapping.outputs.values()])
        self.in_refs = [v.reference for v in mapping.inputs]

    def fail(self, what: str, exc: BaseException) -> PilotcoreError:
        return PilotcoreError(f"fmu {self.md.path.name}: {what} failed ({_one_line(exc)}){_LOG.last(self.name)}")

    def start(self, state: Mapping[str, float], model_commands: FloatArray, parameters: Mapping[str, float]) -> None:
        """Reset and initialise at ``state`` (pilotcore units, keys of :data:`_INITIAL`) holding
        ``model_commands`` (mapped commands after authority: FMU input = sign x limit x command)."""
        slave = self.slave
        try:
            if self.initialised:
                slave.reset()
            values = {**self.mapping.parameters, **parameters}
            refs = [self.md.variables[name].valueReference for name in values]
            if refs:
                slave.setReal(refs, list(values.values()))
            initial = self.mapping.initial
            slave.setReal([initial[k].reference for k in _INITIAL],
                          [float(state.get(k, 0.0)) / initial[k].factor for k in _INITIAL])
            self.set_inputs(model_commands)
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            slave.exitInitializationMode()
        except Exception as exc:  # fmpy raises FMICallException (or a bare Exception) with the status
            self.initialised = True  # reset before the next start
            raise self.fail("initialisation", exc) from None
        self.initialised = True
        self.t_s = 0.0

    def set_inputs(self, model_commands: FloatArray) -> None:
        values = [float(v.sign * v.factor * c) for v, c in zip(self.mapping.inputs, model_commands, strict=True)]
        self.slave.setReal(self.in_refs, values)

    def step(self, model_commands: FloatArray) -> None:
        self.set_inputs(model_commands)
        try:
            self.slave.doStep(currentCommunicationPoint=self.t_s, communicationStepSize=self.mapping.step_s)
        except Exception as exc:
            raise self.fail(f"fmi2DoStep at t={self.t_s:.2f} s", exc) from None
        self.t_s += self.mapping.step_s

    def outputs(self) -> FloatArray:
        """The mapped outputs in pilotcore units, in the order of :data:`_OUTPUTS`."""
        values: FloatArray = np.asarray(self.slave.getReal(self.out_refs), dtype=np.float64) * self.out_scale
        return values

    def close(self) -> None:
        with contextlib.suppress(Exception):
            if self.initialised:
                self.slave.terminate()
            self.slave.freeInstance()
        _LOG.forget(self.name)


_OUT_COLUMNS = [int(column) for column, _ in _OUTPUTS.values()]


@dataclass
class _Trim:
    """A solved trim: the start state and the normalised commands that hold it."""

    state: dict[str, float]
    """Start state in pilotcore units (keys of the mapping's ``initial``)."""
    commands: FloatArray = field(default_factory=lambda: np.zeros(4))
    """Normalised commands (throttle 0-1, surfaces -1..1) that hold the trim."""


def perturbed_state(trim: Mapping[str, float], d_alpha_rad: float, d_phi_rad: float,
                    d_pqr_rps: Sequence[float]) -> dict[str, float]:
    """A trim's start state moved as the source's perturbed starts move it: alpha and bank incremented, pitch
    attitude held (the flight path tilts by the alpha increment), body rates added."""
    out = dict(trim)
    out["alpha_rad"] += d_alpha_rad
    out["phi_rad"] += d_phi_rad
    for key, increment in zip(("p_rps", "q_rps", "r_rps"), d_pqr_rps, strict=True):
        out[key] += float(increment)
    return out


class FmuAircraft:
    """N instances of one FMU target; the same interface as the source and :class:`JSBSimAircraft`.

    :param params: the FMU, its mapping and design parameters; every instance's unless :meth:`reset_to` or
        :meth:`reset_instances` gives an instance its own (the same FMU, other parameter values).
    """

    def __init__(self, params: FmuParams) -> None:
        self.params = params
        self.name = params.model
        self.md = describe(Path(params.fmu))
        self.mapping = read_mapping(mapping_path(Path(params.fmu), params.mapping), self.md)
        _parameters("parameters", params.parameter_values(), self.md)
        self.dt_s = self.mapping.step_s
        self.t_s = 0.0
        self._unzipped = _extract(Path(params.fmu))
        self._instances: list[_Instance] = []
        self._commands = np.zeros((0, 4))
        self._model_commands = np.zeros((0, 4))
        self._row_params: list[FmuParams] = []
        self._trims: list[_Trim] = []
        self._psi = np.zeros(0)
        self._started_s = np.zeros(0)
        self._faults: list[str] = []
        self._as_trimmed = np.zeros(0, dtype=bool)
        self._trim_cache: dict[tuple[float, float, FmuParams], _Trim] = {}
        self._trimmer: _Instance | None = None

    @property
    def n(self) -> int:
        return len(self._instances)

    @property
    def row_params(self) -> list[FmuParams]:
        return list(self._row_params)

    @property
    def trim_commands(self) -> FloatArray:
        """Normalised commands that hold the trims (after :meth:`reset_to`)."""
        return self._commands.copy()

    def fault(self, row: int) -> str:
        """Why instance ``row`` stopped (an FMU call failed), or ""."""
        return self._faults[row] if row < len(self._faults) else ""

    def _grow(self, n: int) -> None:
        while len(self._instances) < n:
            self._instances.append(_Instance(self.md, self._unzipped, self.mapping, len(self._instances)))
        for extra in self._instances[n:]:
            extra.close()
        del self._instances[n:]

    def _params_per_row(self, params: Sequence[FmuParams] | None, n: int) -> list[FmuParams]:
        if params is None:
            return [self.params] * n
        rows = list(params)
        if len(rows) != n:
            raise ValueError(f"params must hold one FmuParams per instance ({n}), got {len(rows)}")
        for p in rows:
            if (p.fmu, p.mapping) != (self.params.fmu, self.params.mapping):
                raise ConfigError(f"{self.name}: every instance flies this FMU, got {p.fmu}")
        return rows

    def reset_to(self, vt_fps: npt.ArrayLike, h_ft: npt.ArrayLike,
                 params: Sequence[FmuParams] | None = None) -> FloatArray:
        """Trim and start one instance per point (wings level); returns the first observation."""
        vt, h = np.broadcast_arrays(np.atleast_1d(np.asarray(vt_fps, float)), np.atleast_1d(np.asarray(h_ft, float)))
        n = len(vt)
        rows = self._params_per_row(params, n)
        self._grow(n)
        self._commands, self._model_commands = np.zeros((n, 4)), np.zeros((n, 4))
        self._row_params, self._trims = [self.params] * n, [_Trim({})] * n
        self._psi, self._started_s, self.t_s = np.zeros(n), np.zeros(n), 0.0
        self._faults, self._as_trimmed = [""] * n, np.zeros(n, dtype=bool)
        self._build(range(n), vt, h, rows)
        return self.observation()

    def reset_instances(self, rows: npt.ArrayLike, vt_fps: npt.ArrayLike, h_ft: npt.ArrayLike,
                        params: Sequence[FmuParams] | None = None) -> None:
        """Trim and start the instances ``rows`` afresh (the others fly on); their time column starts at 0."""
        index = np.atleast_1d(np.asarray(rows, dtype=int))
        vt, h = np.broadcast_arrays(np.atleast_1d(np.asarray(vt_fps, float)), np.atleast_1d(np.asarray(h_ft, float)))
        self._build(index, np.broadcast_to(vt, index.shape), np.broadcast_to(h, index.shape),
                    self._params_per_row(params, len(index)))
        self._started_s[index] = self.t_s

    def _build(self, rows: Any, vt: FloatArray, h: FloatArray, params: list[FmuParams]) -> None:
        for i, v, a, p in zip(rows, vt, h, params, strict=True):
            trim = self.trim(float(v), float(a), p)
            model = np.clip(trim.commands, [0.0, -1.0, -1.0, -1.0], 1.0) * p.authority
            self._instances[i].start(trim.state, model, p.parameter_values())
            self._row_params[i], self._trims[i], self._faults[i] = p, trim, ""
            self._commands[i], self._model_commands[i] = trim.commands, model
            self._as_trimmed[i] = True
            self._psi[i] = (trim.state["psi_rad"] + np.pi) % (2.0 * np.pi) - np.pi

    def trim(self, vt_fps: float, h_ft: float, params: FmuParams | None = None) -> _Trim:
        """Wings-level trim at (vt, h) of the FMU with ``params`` (cached per point and design)."""
        params = params or self.params
        key = (vt_fps, h_ft, params)
        if key not in self._trim_cache:
            if not (math.isfinite(vt_fps) and vt_fps > 0.0 and math.isfinite(h_ft)):
                raise ConfigError(f"{self.name}: a trim needs a finite airspeed > 0 and a finite altitude, got "
                                  f"{vt_fps!r} ft/s, {h_ft!r} ft")
            if self._trimmer is None:  # an instance of its own: trimming must not touch the batch's
                self._trimmer = _Instance(self.md, self._unzipped, self.mapping, -1)
            self._trim_cache[key] = _solve_trim(self._trimmer, vt_fps, h_ft, params, self.name)
        return self._trim_cache[key]

    def perturb_instances(self, rows: npt.ArrayLike, alpha_rad: npt.ArrayLike, phi_rad: npt.ArrayLike,
                          pqr_rps: npt.ArrayLike) -> None:
        """Start the trimmed instances ``rows`` perturbed (alpha and bank incremented with pitch attitude held,
        body rates added), re-initialised without trimming again; as :meth:`JSBSimAircraft.perturb_instances`."""
        index = np.atleast_1d(np.asarray(rows, dtype=int))
        if not self._as_trimmed[index].all():
            raise ValueError(f"perturb_instances: rows {index[~self._as_trimmed[index]].tolist()} have been "
                             "stepped or perturbed since their trim (reset them first)")
        alpha = np.broadcast_to(np.asarray(alpha_rad, float), index.shape)
        phi = np.broadcast_to(np.asarray(phi_rad, float), index.shape)
        pqr = np.broadcast_to(np.asarray(pqr_rps, float), (*index.shape, 3))
        for i, d_alpha, d_phi, d_pqr in zip(index, alpha, phi, pqr, strict=True):
            state = perturbed_state(self._trims[i].state, float(d_alpha), float(d_phi), d_pqr)
            self._instances[i].start(state, self._model_commands[i], self._row_params[i].parameter_values())
            self._as_trimmed[i] = False

    def hold(self, commands: FloatArray) -> None:
        self._commands = np.array(commands, dtype=np.float64).reshape(self.n, 4)

    def step(self, commands: FloatArray, n_steps: int = 1) -> None:
        """Hold the normalised ``commands`` (N, 4) for ``n_steps`` communication steps, each instance through
        its own authority and actuator lag. An instance whose FMU call fails stops there (:meth:`fault`)."""
        if commands.shape != (self.n, 4):
            raise ValueError(f"commands must have shape {(self.n, 4)}, got {commands.shape}")
        self.hold(commands)
        wanted = np.clip(commands, [0.0, -1.0, -1.0, -1.0], 1.0)
        for i, instance in enumerate(self._instances):
            if self._faults[i]:
                continue
            p = self._row_params[i]
            target = wanted[i] * p.authority
            gain = 1.0 - math.exp(-self.dt_s / p.actuator_lag_s) if p.actuator_lag_s > 0.0 else 1.0
            model = self._model_commands[i]
            try:
                for _ in range(n_steps):
                    model[0] = target[0]
                    model[1:] += gain * (target[1:] - model[1:])
                    instance.step(model)
            except PilotcoreError as exc:
                self._faults[i] = str(exc)
        self._as_trimmed[:] = False
        self.t_s += self.dt_s * n_steps

    def observation(self) -> FloatArray:
        obs = np.full((self.n, N_OBSERVATION_COLUMNS), np.nan)
        obs[:, ObsIndex.T_S] = self.t_s - self._started_s
        for i, instance in enumerate(self._instances):
            if not self._faults[i]:
                obs[i, _OUT_COLUMNS] = instance.outputs()
        # Unwrap the heading against the last observation (an FMU may wrap it), as the source integrates it.
        psi = obs[:, ObsIndex.PSI_RAD]
        self._psi = np.where(np.isfinite(psi), self._psi + (psi - self._psi + np.pi) % (2.0 * np.pi) - np.pi,
                             self._psi)
        obs[:, ObsIndex.PSI_RAD] = np.where(np.isfinite(psi), self._psi, np.nan)
        clipped = np.clip(self._commands, [0.0, -1.0, -1.0, -1.0], 1.0)
        obs[:, ObsIndex.THROTTLE] = clipped[:, 0]
        obs[:, ObsIndex.ELEVATOR_DEG :] = clipped[:, 1:] * SURFACE_LIMITS_DEG
        return obs

    def close(self) -> None:
        """Free every FMU instance (also done when the aircraft is collected)."""
        for instance in [*self._instances, *([self._trimmer] if self._trimmer else [])]:
            instance.close()
        self._instances, self._trimmer = [], None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


def _start_state(vt_fps: float, h_ft: float, alpha_rad: float, beta_rad: float) -> dict[str, float]:
    """Wings-level, level flight: theta = alpha holds the flight path level for any beta at zero bank."""
    return {"vt_fps": vt_fps, "h_ft": h_ft, "alpha_rad": alpha_rad, "beta_rad": beta_rad, "phi_rad": 0.0,
            "theta_rad": alpha_rad, "psi_rad": 0.0, "p_rps": 0.0, "q_rps": 0.0, "r_rps": 0.0}


def _residual(instance: _Instance, z: FloatArray, vt_fps: float, h_ft: float, params: FmuParams) -> FloatArray:
    """The trim equations at free variables ``z``: the change over one communication step of vt, alpha, beta,
    P, Q, R, per second (scaled); a failed FMU call or a non-finite flight reads as infinite."""
    state = _start_state(vt_fps, h_ft, float(z[2]), float(z[5]))
    commands = np.array([z[0], z[1], z[3], z[4]]) * params.authority
    instance.start(state, commands, params.parameter_values())
    before = instance.outputs()
    instance.step(commands)
    after = instance.outputs()
    change = (after[_RESIDUAL_OUTPUTS] - before[_RESIDUAL_OUTPUTS]) / instance.mapping.step_s * _RESIDUAL_SCALE
    return np.where(np.isfinite(change), change, np.inf)


def _solve_trim(instance: _Instance, vt_fps: float, h_ft: float, params: FmuParams, name: str) -> _Trim:
    """Gauss-Newton with finite differences over (throttle, elevator, alpha, aileron, rudder, beta), from a few
    starting alphas; refused with one line when no start converges or the trim needs a command beyond its
    travel."""
    best: tuple[float, FloatArray] = (math.inf, np.zeros(6))
    for alpha_deg in (3.0, 8.0, 0.0, 15.0):
        z = np.array([0.3, 0.0, alpha_deg * RAD_PER_DEG, 0.0, 0.0, 0.0])
        try:
            z, size = _newton(instance, z, vt_fps, h_ft, params)
        except PilotcoreError as exc:
            raise TrimError(f"{name}: cannot trim at {vt_fps:g} ft/s, {h_ft:g} ft: {exc}") from None
        if size < best[0]:
            best = (size, z)
        if size < TRIM_TOLERANCE:
            break
    size, z = best
    commands = np.array([z[0], z[1], z[3], z[4]])
    if not size < TRIM_TOLERANCE:
        raise TrimError(f"{name}: cannot trim at {vt_fps:g} ft/s, {h_ft:g} ft (residual {size:.2g} after "
                        f"{_TRIM_ITERATIONS} iterations from every start)")
    if not 0.0 <= commands[0] <= 1.0 or np.any(np.abs(commands[1:]) > 1.0):
        raise TrimError(f"{name}: cannot trim at {vt_fps:g} ft/s, {h_ft:g} ft: it needs commands "
                        f"{np.round(commands, 3).tolist()} beyond their travel")
    return _Trim(_start_state(vt_fps, h_ft, float(z[2]), float(z[5])), commands)


def _newton(instance: _Instance, z: FloatArray, vt_fps: float, h_ft: float, params: FmuParams
            ) -> tuple[FloatArray, float]:
    r = _residual(instance, z, vt_fps, h_ft, params)
    size = float(np.sqrt(np.sum(r * r)))
    for _ in range(_TRIM_ITERATIONS):
        if size < TRIM_TOLERANCE or not math.isfinite(size):
            break
        jacobian = np.empty((6, 6))
        for j in range(6):
            dz = np.zeros(6)
            dz[j] = _FREE_STEPS[j]
            jacobian[:, j] = (_residual(instance, z + dz, vt_fps, h_ft, params) - r) / _FREE_STEPS[j]
        if not np.all(np.isfinite(jacobian)):
            break
        step = np.linalg.lstsq(jacobian, -r, rcond=None)[0]
        for damping in (1.0, 0.5, 0.25, 0.1):  # a step that does not reduce the residual is shortened
            trial = z + damping * step
            r_trial = _residual(instance, trial, vt_fps, h_ft, params)
            size_trial = float(np.sqrt(np.sum(r_trial * r_trial)))
            if size_trial < size:
                z, r, size = trial, r_trial, size_trial
                break
        else:
            break
    return z, size
