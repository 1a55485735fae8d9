"""Recording demonstrations: the synthetic pilot on an aircraft, written in the demonstration schema."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pilotcore import __version__, maneuvers
from pilotcore.control.pilot import Flight, PilotConfig, fly
from pilotcore.data.compatibility import CompatibilityConfig
from pilotcore.data.demos import Limits, validate, write_demo
from pilotcore.errors import ConfigError, DataError
from pilotcore.settings import unknown_key_error


def record(aircraft: Any, maneuver_id: str, vt_fps: float, h_ft: float, pilot: PilotConfig, seed: int,
           sample_dt_s: float) -> tuple[Flight, dict[str, Any]]:
    """Fly one demonstration; returns the flight and the metadata it is written with."""
    flight = fly(aircraft, maneuvers.get(maneuver_id), vt_fps, h_ft, pilot, seed, control_dt_s=sample_dt_s)
    metadata = {
        "maneuver": maneuver_id,
        "aircraft": aircraft.name,
        "aircraft_params_hash": aircraft.params.content_hash(),
        "trim": {"vt_fps": vt_fps, "h_ft": h_ft},
        "producer": "synthetic-pilot",
        "producer_version": __version__,
        "pilot": dataclasses.asdict(pilot),
        "seed": seed,
        "sample_dt_s": sample_dt_s,
        "completed": flight.assessment.completed,
        "assessment": dataclasses.asdict(flight.assessment),
        "phases": [list(p) for p in flight.phases],
        "departed": flight.departed,
    }
    return flight, metadata


def write_recorded(flight: Flight, metadata: dict[str, Any], out: Path, limits: Limits,
                   allow_incomplete: bool = False) -> Path:
    """Write a recorded demo; refuse (and write nothing) if it did not complete or does not validate."""
    if not flight.assessment.completed and not allow_incomplete:
        raise DataError(f"{out}: the pilot did not complete {metadata['maneuver']} "
                        f"({'; '.join(flight.assessment.reasons) or flight.departed}); nothing written")
    rollout = out.stem
    write_demo(flight.table, out, rollout, metadata)
    problems = validate(out, limits)
    if problems:
        out.unlink()
        raise DataError("; ".join(problems))
    return out


@dataclass(frozen=True)
class DemosConfig:
    """The demonstration set flown by the synthetic pilot on the target (``datasets/demos``)."""

    aircraft: str = "target"
    """The aircraft the demonstrations are flown on, by name (:func:`pilotcore.aircraft.factory.make_aircraft`)."""
    folder: str = "datasets/demos"
    """Where the set lives (inside the DVC-tracked ``datasets/``); a profile with another target points here."""
    maneuvers: tuple[str, ...] = ("split_s", "chandelle")
    """Ids of the maneuvers flown from every trim (keys of :data:`pilotcore.maneuvers.MANEUVERS`)."""
    vt_fps: tuple[float, ...] = (750.0, 650.0, 700.0)
    """Trim airspeeds of the demos, ft/s, paired one to one with ``h_ft``; the first pair is the transfer demo."""
    h_ft: tuple[float, ...] = (15000.0, 14000.0, 16000.0)
    """Trim altitudes of the demos, ft, paired one to one with ``vt_fps``."""
    seed: int = 2026
    """Seeds the synthetic pilot's tremor: maneuver i at trim j is flown with ``seed + 100 i + j``."""
    sample_dt_s: float = 0.05
    """Sample (and pilot control) period of a demonstration, s."""
    min_samples: int = 100
    """Fewest samples a demonstration must have to validate."""
    pilot: PilotConfig = field(default_factory=PilotConfig)
    """The synthetic pilot (``demos.pilot``)."""
    compatibility: CompatibilityConfig = field(default_factory=CompatibilityConfig)
    """When a demonstration's columns are refused as inconsistent with each other (``demos.compatibility``)."""

    def limits(self) -> Limits:
        """What every demonstration read is checked against."""
        return Limits(sample_dt_s=self.sample_dt_s, min_samples=self.min_samples, compatibility=self.compatibility)

    def validate(self, where: str) -> None:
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
