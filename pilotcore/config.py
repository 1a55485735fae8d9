"""Typed configuration from ``params.yaml``: one frozen dataclass per section, validated as a whole.

Every problem is one :class:`ConfigError` whose message starts with the dotted key: an unknown key (with a
did-you-mean), a wrong type, a value out of range or an inconsistent grid. Nothing runs on a bad file.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pilotcore.errors import ConfigError

T = TypeVar("T")


def unknown_key_error(where: str, key: object, known: list[str]) -> ConfigError:
    hint = difflib.get_close_matches(str(key), known, n=1)
    did_you_mean = f" (did you mean '{hint[0]}'?)" if hint else ""
    return ConfigError(f"{where}.{key}: unknown key{did_you_mean}; known: {', '.join(sorted(known))}")


def _check_number(path: str, value: Any, kind: type) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{path}: expected a number, got {type(value).__name__} {value!r}")
    if kind is int:
        if not float(value).is_integer():
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return int(value)
    if not math.isfinite(value):
        raise ConfigError(f"{path}: must be finite, got {value!r}")
    return float(value)


def _check_value(path: str, value: Any, annotation: Any) -> Any:
    origin = typing.get_origin(annotation)
    if annotation is float or annotation is int:
        return _check_number(path, value, annotation)
    if annotation is str:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{path}: expected a non-empty string, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if origin is tuple:
        (item,) = {a for a in typing.get_args(annotation) if a is not Ellipsis}
        if not isinstance(value, list | tuple) or not value:
            raise ConfigError(f"{path}: expected a non-empty list, got {value!r}")
        return tuple(_check_value(f"{path}[{i}]", v, item) for i, v in enumerate(value))
    if dataclasses.is_dataclass(annotation):
        return from_mapping(typing.cast(type, annotation), value, path)
    if origin in (types.UnionType, typing.Union):
        raise TypeError(f"{path}: unions are not supported in config sections")
    raise TypeError(f"{path}: unsupported annotation {annotation!r}")


def from_mapping(cls: type[T], mapping: Any, where: str) -> T:
    """Build dataclass ``cls`` from a partial mapping; defaults fill the rest; every key is checked."""
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(mapping).__name__} {mapping!r}")
    hints = typing.get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")]  # type: ignore[arg-type]
    values = {}
    for key, value in mapping.items():
        if key not in known:
            raise unknown_key_error(where, key, known)
        values[key] = _check_value(f"{where}.{key}", value, hints[key])
    instance = cls(**values)
    validate = getattr(instance, "validate", None)
    if validate is not None:
        validate(where)
    return instance


@dataclass(frozen=True)
class SimConfig:
    """Integration settings of the source simulator."""

    dt_s: float = 0.01
    """Fixed RK4 step, seconds."""

    def validate(self, where: str) -> None:
        if not 0.0 < self.dt_s <= 0.05:
            raise ConfigError(f"{where}.dt_s: must be in (0, 0.05] s, got {self.dt_s!r}")


@dataclass(frozen=True)
class GridConfig:
    """The trim grid of the sweep: every airspeed at every altitude (wings-level trims)."""

    vt_fps: tuple[float, ...] = (700.0, 750.0, 800.0)
    h_ft: tuple[float, ...] = (15000.0,)

    def validate(self, where: str) -> None:
        for name, values, lo, hi in (("vt_fps", self.vt_fps, 100.0, 2000.0), ("h_ft", self.h_ft, 0.0, 50000.0)):
            for i, v in enumerate(values):
                if not lo <= v <= hi:
                    raise ConfigError(f"{where}.{name}[{i}]: {v!r} is outside [{lo:g}, {hi:g}]")
            if len(set(values)) != len(values):
                raise ConfigError(f"{where}.{name}: duplicate grid values {list(values)}")
            if list(values) != sorted(values):
                raise ConfigError(f"{where}.{name}: grid values must be increasing, got {list(values)}")

    def points(self) -> tuple[tuple[float, float], ...]:
        """(vt, h) for every grid point, airspeed varying fastest."""
        return tuple((vt, h) for h in self.h_ft for vt in self.vt_fps)


@dataclass(frozen=True)
class SweepConfig:
    """The NDI sweep: every demo maneuver replicated on the source at every grid trim."""

    grid: GridConfig = field(default_factory=GridConfig)
    maneuvers: tuple[str, ...] = ("split_s", "chandelle")
    demo_vt_fps: float = 750.0
    """The demonstration whose references are replicated (by trim): the transfer demo."""
    demo_h_ft: float = 15000.0
    chunks: int = 2
    """Rollout tasks per maneuver (grid points split evenly), fanned out by the task runner."""
    task_runner: str = "threads"
    """``threads`` or ``dask``; the environment variable PILOTCORE_DASK_ADDRESS selects dask too."""
    dask_address: str = "local"
    """``local`` starts a LocalCluster; otherwise a scheduler address such as tcp://host:8786."""

    def validate(self, where: str) -> None:
        from pilotcore import maneuvers

        for i, m in enumerate(self.maneuvers):
            if m not in maneuvers.MANEUVERS:
                raise unknown_key_error(f"{where}.maneuvers[{i}]", m, list(maneuvers.MANEUVERS))
        if self.chunks < 1:
            raise ConfigError(f"{where}.chunks: must be >= 1, got {self.chunks}")
        if self.task_runner not in ("threads", "dask"):
            raise ConfigError(f"{where}.task_runner: must be 'threads' or 'dask', got {self.task_runner!r}")


@dataclass(frozen=True)
class BenchConfig:
    """``pilot bench sim`` settings."""

    batch_sizes: tuple[int, ...] = (1, 64, 1024, 4096, 16384)
    min_seconds: float = 1.0
    """Measure each size for at least this long (best of three repeats)."""

    def validate(self, where: str) -> None:
        for i, n in enumerate(self.batch_sizes):
            if n < 1:
                raise ConfigError(f"{where}.batch_sizes[{i}]: must be >= 1, got {n}")
        if self.min_seconds <= 0.0:
            raise ConfigError(f"{where}.min_seconds: must be > 0, got {self.min_seconds!r}")


@dataclass(frozen=True)
class DemosConfig:
    """The demonstration set flown by the synthetic pilot on the target (``datasets/demos``)."""

    aircraft: str = "target"
    maneuvers: tuple[str, ...] = ("split_s", "chandelle")
    vt_fps: tuple[float, ...] = (750.0, 650.0, 700.0)
    """Trim airspeeds of the demos, paired one to one with ``h_ft``; the first pair is the transfer demo."""
    h_ft: tuple[float, ...] = (15000.0, 14000.0, 16000.0)
    seed: int = 2026
    sample_dt_s: float = 0.05
    """Sample (and pilot control) period of a demonstration."""
    min_samples: int = 100
    pilot: Any = None
    """The synthetic pilot's :class:`PilotConfig` (filled in by :func:`load_params`)."""

    def validate(self, where: str) -> None:
        from pilotcore import maneuvers

        if len(self.vt_fps) != len(self.h_ft):
            raise ConfigError(f"{where}.h_ft: {len(self.h_ft)} altitudes for {len(self.vt_fps)} airspeeds; "
                              "demo trims are (vt_fps[i], h_ft[i]) pairs")
        for i, m in enumerate(self.maneuvers):
            if m not in maneuvers.MANEUVERS:
                raise unknown_key_error(f"{where}.maneuvers[{i}]", m, list(maneuvers.MANEUVERS))
        if not 0.005 <= self.sample_dt_s <= 0.2:
            raise ConfigError(f"{where}.sample_dt_s: must be in [0.005, 0.2] s, got {self.sample_dt_s!r}")
        if self.min_samples < 2:
            raise ConfigError(f"{where}.min_samples: must be >= 2, got {self.min_samples}")

    def trims(self) -> tuple[tuple[float, float], ...]:
        return tuple(zip(self.vt_fps, self.h_ft, strict=True))


SECTIONS = ("aircraft", "sim", "sweep", "bench", "demos", "references", "ndi", "evaluate", "bc", "cdagger",
            "tl", "adapt")


@dataclass(frozen=True)
class ProjectParams:
    """The whole of ``params.yaml``, validated."""

    aircraft: Mapping[str, Any]
    """Raw aircraft sections (``source``, ...), validated into :class:`AircraftParams` by name."""
    sim: SimConfig
    sweep: SweepConfig
    bench: BenchConfig
    demos: DemosConfig
    references: Any
    """:class:`pilotcore.maneuvers.reference.ReferenceConfig`."""
    ndi: Any
    """:class:`pilotcore.control.ndi.NDIConfig`."""
    evaluate: Any
    """:class:`pilotcore.evaluate.rollout.RolloutConfig`."""
    bc: Any
    """:class:`pilotcore.learn.bc.BCConfig`."""
    cdagger: Any
    """:class:`pilotcore.learn.cdagger.CDaggerConfig`."""
    tl: Any
    """:class:`pilotcore.learn.transfer.TransferConfig`."""
    adapt: Any
    """:class:`pilotcore.learn.residual.AdaptConfig`."""
    path: str


def load_params(path: Path | str = "params.yaml") -> ProjectParams:
    """Read and validate ``params.yaml``; a missing file means all defaults."""
    from pilotcore.aircraft.params import AircraftParams

    path = Path(path)
    raw: Any = {}
    if path.exists():
        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{path}: expected a mapping of sections, got {type(raw).__name__}")
    for key in raw:
        if key not in SECTIONS:
            raise unknown_key_error(str(path), key, list(SECTIONS))
    aircraft = raw.get("aircraft") or {}
    if not isinstance(aircraft, Mapping):
        raise ConfigError(f"{path}.aircraft: expected a mapping of aircraft, got {aircraft!r}")
    for name in aircraft:
        if name not in AIRCRAFT_SECTIONS:
            raise unknown_key_error("aircraft", name, list(AIRCRAFT_SECTIONS))
    AircraftParams.from_mapping(aircraft.get("source") or {}, where="aircraft.source")
    for name in ("target", "updated_target"):
        target_params(aircraft, name)
    return ProjectParams(
        aircraft=aircraft,
        sim=from_mapping(SimConfig, raw.get("sim"), "sim"),
        sweep=from_mapping(SweepConfig, raw.get("sweep"), "sweep"),
        bench=from_mapping(BenchConfig, raw.get("bench"), "bench"),
        demos=_demos(raw.get("demos")),
        references=_references(raw.get("references")),
        ndi=_ndi(raw.get("ndi")),
        evaluate=_evaluate(raw.get("evaluate")),
        bc=_bc(raw.get("bc")),
        cdagger=_cdagger(raw.get("cdagger")),
        tl=_tl(raw.get("tl")),
        adapt=_adapt(raw.get("adapt")),
        path=str(path),
    )


def _demos(raw: Any) -> DemosConfig:
    from pilotcore.control.pilot import PilotConfig

    if raw is not None and not isinstance(raw, Mapping):
        raise ConfigError(f"demos: expected a mapping, got {raw!r}")
    raw = dict(raw or {})
    pilot = from_mapping(PilotConfig, raw.pop("pilot", None), "demos.pilot")
    demos = from_mapping(DemosConfig, raw, "demos")
    return dataclasses.replace(demos, pilot=pilot)


def _references(raw: Any) -> Any:
    from pilotcore.maneuvers.reference import ReferenceConfig

    config = from_mapping(ReferenceConfig, raw, "references")
    if not 0.0 <= config.smoothing_s <= 2.0:
        raise ConfigError(f"references.smoothing_s: must be in [0, 2] s, got {config.smoothing_s!r}")
    if not 0.001 <= config.dt_s <= 0.1:
        raise ConfigError(f"references.dt_s: must be in [0.001, 0.1] s, got {config.dt_s!r}")
    return config


def _ndi(raw: Any) -> Any:
    from pilotcore.control.ndi import NDIConfig

    config = from_mapping(NDIConfig, raw, "ndi")
    for name in ("kp_p_rps", "kp_q_rps", "kp_r_rps", "fd_step_deg"):
        if getattr(config, name) <= 0.0:
            raise ConfigError(f"ndi.{name}: must be > 0, got {getattr(config, name)!r}")
    for name in ("ki_p", "ki_q", "ki_r"):
        if getattr(config, name) < 0.0:
            raise ConfigError(f"ndi.{name}: must be >= 0, got {getattr(config, name)!r}")
    return config


def _evaluate(raw: Any) -> Any:
    from pilotcore.evaluate.rollout import RolloutConfig

    config = from_mapping(RolloutConfig, raw, "evaluate")
    if config.pqr_deviation_limit_rps <= 0.0:
        raise ConfigError(f"evaluate.pqr_deviation_limit_rps: must be > 0, got {config.pqr_deviation_limit_rps!r}")
    if not 0.005 <= config.sample_dt_s <= 0.2:
        raise ConfigError(f"evaluate.sample_dt_s: must be in [0.005, 0.2] s, got {config.sample_dt_s!r}")
    return config


def _bc(raw: Any) -> Any:
    from pilotcore.learn.bc import BCConfig

    config = from_mapping(BCConfig, raw, "bc")
    arch = config.architecture
    for name in ("window", "encoder_hidden", "encoder_layers", "decoder_hidden"):
        if getattr(arch, name) < 1:
            raise ConfigError(f"bc.architecture.{name}: must be >= 1, got {getattr(arch, name)}")
    for name in ("epochs", "batch_size", "patience", "threads"):
        if getattr(config, name) < 1:
            raise ConfigError(f"bc.{name}: must be >= 1, got {getattr(config, name)}")
    if not 0.0 < config.learning_rate < 1.0:
        raise ConfigError(f"bc.learning_rate: must be in (0, 1), got {config.learning_rate!r}")
    return config


def _cdagger(raw: Any) -> Any:
    from pilotcore.learn.cdagger import CDaggerConfig

    config = from_mapping(CDaggerConfig, raw, "cdagger")
    if config.iterations < 1:
        raise ConfigError(f"cdagger.iterations: must be >= 1, got {config.iterations}")
    if any(g <= 0.0 for g in config.gain_candidates):
        raise ConfigError(f"cdagger.gain_candidates: every gain must be > 0, got {list(config.gain_candidates)}")
    return config


def _tl(raw: Any) -> Any:
    from pilotcore.learn.transfer import TransferConfig

    return from_mapping(TransferConfig, raw, "tl")


def _adapt(raw: Any) -> Any:
    from pilotcore.learn.residual import AdaptConfig

    return from_mapping(AdaptConfig, raw, "adapt")


def target_params(aircraft: Mapping[str, Any], name: str) -> Any:
    """The validated :class:`TargetParams` of ``aircraft.<name>`` (target or updated_target)."""
    from pilotcore.aircraft.jsbsim_backend import TargetParams

    return TargetParams.from_mapping(aircraft.get(name) or {}, f"aircraft.{name}")


AIRCRAFT_SECTIONS = ("source", "target", "updated_target")


def source_params(project: ProjectParams) -> Any:
    """The validated :class:`AircraftParams` of ``aircraft.source``."""
    from pilotcore.aircraft.params import AircraftParams

    return AircraftParams.from_mapping(project.aircraft.get("source") or {}, where="aircraft.source")
