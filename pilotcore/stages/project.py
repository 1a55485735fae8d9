"""The project: ``params.yaml`` as one typed :class:`ProjectParams`, each section validated into the config
class of the module it configures (aircraft, NDI, evaluator, learning algorithms, stages).

Every problem is one :class:`ConfigError` whose message starts with the dotted key: an unknown key (with a
did-you-mean), a wrong type, a value out of range or an inconsistent grid. Nothing runs on a bad file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from pilotcore import maneuvers
from pilotcore.aircraft.airframes import AirframeConfig
from pilotcore.aircraft.factory import Fleet, Target
from pilotcore.aircraft.fmu_backend import FmuParams, is_fmu_name
from pilotcore.aircraft.jsbsim_backend import TargetParams
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SimConfig
from pilotcore.bench.sim import BenchConfig
from pilotcore.control.ndi import NDIConfig
from pilotcore.control.pilot import PilotConfig
from pilotcore.control.recording import DemosConfig
from pilotcore.data.compatibility import CompatibilityConfig
from pilotcore.errors import ConfigError
from pilotcore.evaluate.rollout import RolloutConfig
from pilotcore.learn.bc import BCConfig
from pilotcore.learn.cdagger import CDaggerConfig
from pilotcore.learn.residual import AdaptConfig
from pilotcore.learn.transfer import TransferConfig
from pilotcore.maneuvers.reference import ReferenceConfig
from pilotcore.settings import from_mapping, unknown_key_error


@dataclass(frozen=True)
class GridConfig:
    """The trim grid of the sweep: every airspeed at every altitude (wings-level trims)."""

    vt_fps: tuple[float, ...] = (700.0, 750.0, 800.0)
    """Trim airspeeds, ft/s, increasing."""
    h_ft: tuple[float, ...] = (15000.0,)
    """Trim altitudes, ft, increasing; every airspeed is trimmed at each."""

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
    """The trims every maneuver is flown from (``sweep.grid``)."""
    maneuvers: tuple[str, ...] = ("split_s", "chandelle")
    """Ids of the maneuvers flown (keys of :data:`pilotcore.maneuvers.MANEUVERS`)."""
    demo_vt_fps: float = 750.0
    """Airspeed of the demonstration whose references are replicated (by trim): the transfer demo, ft/s."""
    demo_h_ft: float = 15000.0
    """Altitude of the transfer demo, ft."""
    chunks: int = 2
    """Rollout tasks per maneuver (grid points split evenly), fanned out by the task runner."""
    task_runner: str = "threads"
    """``threads`` or ``dask``; the environment variable PILOTCORE_DASK_ADDRESS selects dask too."""
    dask_address: str = "local"
    """``local`` starts a LocalCluster; otherwise a scheduler address such as tcp://host:8786."""

    @property
    def demo_trim(self) -> tuple[float, float]:
        """(vt_fps, h_ft) of the transfer demo."""
        return (self.demo_vt_fps, self.demo_h_ft)

    def validate(self, where: str) -> None:
        for i, m in enumerate(self.maneuvers):
            if m not in maneuvers.MANEUVERS:
                raise unknown_key_error(f"{where}.maneuvers[{i}]", m, list(maneuvers.MANEUVERS))
        if self.chunks < 1:
            raise ConfigError(f"{where}.chunks: must be >= 1, got {self.chunks}")
        if self.task_runner not in ("threads", "dask"):
            raise ConfigError(f"{where}.task_runner: must be 'threads' or 'dask', got {self.task_runner!r}")


SECTIONS = ("aircraft", "airframes", "sim", "sweep", "bench", "demos", "references", "ndi", "evaluate", "bc",
            "cdagger", "tl", "adapt")


@dataclass(frozen=True)
class ProjectParams:
    """The whole of ``params.yaml``, validated."""

    aircraft: Mapping[str, Any]
    """The raw ``aircraft`` sections as written (validated into :attr:`fleet`)."""
    fleet: Fleet
    """Every named aircraft as concrete parameters."""
    airframes: AirframeConfig
    """``airframes``: the source airframes the sweep and the C-DAgger / DAgger rollouts draw per aircraft row."""
    sim: SimConfig
    """``sim``: the source simulation's integration step."""
    sweep: SweepConfig
    """``sweep``: the NDI sweep over the trim grid."""
    bench: BenchConfig
    """``bench``: the simulator benchmark's batch sizes and timing budget."""
    demos: DemosConfig
    """``demos``: the demonstrations the synthetic pilot flies."""
    references: ReferenceConfig
    """``references``: how the P, Q, R and throttle references are extracted from the demos."""
    ndi: NDIConfig
    """``ndi``: the NDI expert's gains."""
    evaluate: RolloutConfig
    """``evaluate``: sampling, termination and the envelope every policy is judged over."""
    bc: BCConfig
    """``bc``: behaviour cloning."""
    cdagger: CDaggerConfig
    """``cdagger``: Confidence-DAgger and the plain DAgger baseline."""
    tl: TransferConfig
    """``tl``: transfer learning to the target."""
    adapt: AdaptConfig
    """``adapt``: residual TD3 on the updated target."""
    path: str
    """The file the parameters were read from (the profile's overlay, when one was given)."""


def read_yaml(path: Path) -> Mapping[str, Any]:
    """The mapping of a params file; a missing file is an empty mapping (all defaults)."""
    raw: Any = {}
    if path.exists():
        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{path}: expected a mapping of sections, got {type(raw).__name__}")
    return raw


def overlaid(base: Mapping[str, Any], overlay: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``overlay`` on top: mappings merge key by key, anything else (numbers, lists) is replaced."""
    merged = dict(base)
    for key, value in overlay.items():
        below = merged.get(key)
        merged[key] = overlaid(below, value) if isinstance(below, Mapping) and isinstance(value, Mapping) else value
    return merged


def load_params(path: Path | str = "params.yaml", overlay: Path | str | None = None) -> ProjectParams:
    """Read and validate ``params.yaml`` (with a profile's ``overlay`` file on top, when given)."""
    path = Path(path)
    raw = read_yaml(path)
    if overlay is not None:
        raw = overlaid(raw, read_yaml(Path(overlay)))
        path = Path(overlay)
    return from_raw(raw, path)


def from_raw(raw: Mapping[str, Any], path: Path) -> ProjectParams:
    """Validate the mapping of a whole params file (``path`` names it in errors)."""
    for key in raw:
        if key not in SECTIONS:
            raise unknown_key_error(str(path), key, list(SECTIONS))
    aircraft = raw.get("aircraft") or {}
    if not isinstance(aircraft, Mapping):
        raise ConfigError(f"{path}.aircraft: expected a mapping of aircraft, got {aircraft!r}")
    for name in aircraft:
        if name not in AIRCRAFT_SECTIONS:
            raise unknown_key_error("aircraft", name, list(AIRCRAFT_SECTIONS))
    sim = from_mapping(SimConfig, raw.get("sim"), "sim")
    fleet = Fleet(source=AircraftParams.from_mapping(aircraft.get("source") or {}, where="aircraft.source"),
                  dt_s=sim.dt_s,
                  targets={name: target_params(aircraft, name) for name in ("target", "updated_target")})
    return ProjectParams(
        aircraft=aircraft,
        fleet=fleet,
        airframes=from_mapping(AirframeConfig, raw.get("airframes"), "airframes"),
        sim=sim,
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
    if raw is not None and not isinstance(raw, Mapping):
        raise ConfigError(f"demos: expected a mapping, got {raw!r}")
    raw = dict(raw or {})
    pilot = from_mapping(PilotConfig, raw.pop("pilot", None), "demos.pilot")
    compatibility = from_mapping(CompatibilityConfig, raw.pop("compatibility", None), "demos.compatibility")
    demos = from_mapping(DemosConfig, raw, "demos")
    return dataclasses.replace(demos, pilot=pilot, compatibility=compatibility)


def _references(raw: Any) -> ReferenceConfig:
    config = from_mapping(ReferenceConfig, raw, "references")
    if not 0.0 <= config.smoothing_s <= 2.0:
        raise ConfigError(f"references.smoothing_s: must be in [0, 2] s, got {config.smoothing_s!r}")
    if not 0.001 <= config.dt_s <= 0.1:
        raise ConfigError(f"references.dt_s: must be in [0.001, 0.1] s, got {config.dt_s!r}")
    return config


def _ndi(raw: Any) -> NDIConfig:
    config = from_mapping(NDIConfig, raw, "ndi")
    for name in ("kp_p_rps", "kp_q_rps", "kp_r_rps", "fd_step_deg"):
        if getattr(config, name) <= 0.0:
            raise ConfigError(f"ndi.{name}: must be > 0, got {getattr(config, name)!r}")
    for name in ("ki_p", "ki_q", "ki_r"):
        if getattr(config, name) < 0.0:
            raise ConfigError(f"ndi.{name}: must be >= 0, got {getattr(config, name)!r}")
    return config


def _evaluate(raw: Any) -> RolloutConfig:
    config = from_mapping(RolloutConfig, raw, "evaluate")
    if config.pqr_deviation_limit_rps <= 0.0:
        raise ConfigError(f"evaluate.pqr_deviation_limit_rps: must be > 0, got {config.pqr_deviation_limit_rps!r}")
    if not 0.005 <= config.sample_dt_s <= 0.2:
        raise ConfigError(f"evaluate.sample_dt_s: must be in [0.005, 0.2] s, got {config.sample_dt_s!r}")
    for name in ("envelope_vt_fps", "envelope_h_ft"):
        span = getattr(config, name)
        if len(span) != 2 or not span[0] < span[1]:
            raise ConfigError(f"evaluate.{name}: expected [low, high] with low < high, got {list(span)}")
    for name in ("off_grid_trims", "perturbed_starts"):
        if not 0 <= getattr(config, name) <= 256:
            raise ConfigError(f"evaluate.{name}: must be in [0, 256], got {getattr(config, name)!r}")
    return config


def _bc(raw: Any) -> BCConfig:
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


def _cdagger(raw: Any) -> CDaggerConfig:
    config = from_mapping(CDaggerConfig, raw, "cdagger")
    if config.iterations < 1:
        raise ConfigError(f"cdagger.iterations: must be >= 1, got {config.iterations}")
    if any(g <= 0.0 for g in config.gain_candidates):
        raise ConfigError(f"cdagger.gain_candidates: every gain must be > 0, got {list(config.gain_candidates)}")
    return config


def _tl(raw: Any) -> TransferConfig:
    return from_mapping(TransferConfig, raw, "tl")


def _adapt(raw: Any) -> AdaptConfig:
    return from_mapping(AdaptConfig, raw, "adapt")


def target_params(aircraft: Mapping[str, Any], name: str) -> Target:
    """The validated parameters of ``aircraft.<name>`` (target or updated_target): an FMU's where its model is
    ``fmu:<path>``, a JSBSim model's otherwise."""
    section = aircraft.get(name) or {}
    if isinstance(section, Mapping) and is_fmu_name(str(section.get("model", ""))):
        return FmuParams.from_mapping(section, f"aircraft.{name}", built_later=True)
    return TargetParams.from_mapping(section, f"aircraft.{name}")


AIRCRAFT_SECTIONS = ("source", "target", "updated_target")


def source_params(project: ProjectParams) -> AircraftParams:
    """The validated :class:`AircraftParams` of ``aircraft.source``."""
    return project.fleet.source
