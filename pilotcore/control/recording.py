"""Recording demonstrations: the synthetic pilot on an aircraft, written in the demonstration schema."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from pilotcore import __version__, maneuvers
from pilotcore.control.pilot import Flight, PilotConfig, fly
from pilotcore.data.demos import Limits, validate, write_demo
from pilotcore.errors import DataError


def demo_name(maneuver_id: str, vt_fps: float, h_ft: float) -> str:
    return f"{maneuver_id}_vt{vt_fps:g}_h{h_ft:g}"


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
