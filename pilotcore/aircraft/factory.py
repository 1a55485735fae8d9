"""Aircraft by name: ``source``/``f16`` (the Stevens & Lewis F-16), ``target`` and ``updated_target``
(params.yaml), or a JSBSim model spec ``jsbsim:<model>`` with the model's own parameters."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, TargetParams
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft
from pilotcore.errors import PilotcoreError

NAMES = ("source", "f16", "target", "updated_target", "jsbsim:<model>")


@dataclass(frozen=True)
class Fleet:
    """The named aircraft of a project, as concrete parameters (``params.yaml: aircraft`` and ``sim``)."""

    source: AircraftParams
    """The source F-16's parameters."""
    dt_s: float
    """The source simulator's fixed RK4 step, seconds."""
    targets: Mapping[str, TargetParams]
    """The JSBSim targets by name: ``target`` and ``updated_target``."""


def make_aircraft(name: str, fleet: Fleet) -> Any:
    """A fresh, un-reset aircraft of the given name (the interface of :class:`SourceAircraft`)."""
    if name in ("source", "f16"):
        return SourceAircraft(fleet.source, fleet.dt_s)
    if name in fleet.targets:
        return JSBSimAircraft(fleet.targets[name])
    if name.startswith("jsbsim:") and name[len("jsbsim:"):]:
        return JSBSimAircraft(TargetParams.from_mapping({"model": name[len("jsbsim:"):]}, f"--aircraft {name}"))
    raise PilotcoreError(f"--aircraft: unknown aircraft '{name}'; available: {', '.join(NAMES)}")
