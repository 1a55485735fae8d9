"""Aircraft by name: ``source``/``f16`` (the Stevens & Lewis F-16), ``target`` and ``updated_target``
(params.yaml), a JSBSim model spec ``jsbsim:<model>`` with the model's own parameters, or an FMU ``fmu:<path>``
with the mapping file beside it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pilotcore.aircraft.fmu_backend import FmuAircraft, FmuParams, is_fmu_name
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, TargetParams
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft
from pilotcore.errors import PilotcoreError

NAMES = ("source", "f16", "target", "updated_target", "jsbsim:<model>", "fmu:<path>")

Target = TargetParams | FmuParams
"""A black-box target's parameters: a JSBSim model's or an FMU's."""


@dataclass(frozen=True)
class Fleet:
    """The named aircraft of a project, as concrete parameters (``params.yaml: aircraft`` and ``sim``)."""

    source: AircraftParams
    """The source F-16's parameters."""
    dt_s: float
    """The source simulator's fixed RK4 step, seconds."""
    targets: Mapping[str, Target]
    """The black-box targets by name: ``target`` and ``updated_target``."""


def make_aircraft(name: str, fleet: Fleet) -> Any:
    """A fresh, un-reset aircraft of the given name (the interface of :class:`SourceAircraft`)."""
    if name in ("source", "f16"):
        return SourceAircraft(fleet.source, fleet.dt_s)
    if name in fleet.targets:
        return target_aircraft(fleet.targets[name])
    if name.startswith("jsbsim:") and name[len("jsbsim:"):]:
        return JSBSimAircraft(TargetParams.from_mapping({"model": name[len("jsbsim:"):]}, f"--aircraft {name}"))
    if is_fmu_name(name):
        return FmuAircraft(FmuParams.from_mapping({"model": name}, f"--aircraft {name}"))
    raise PilotcoreError(f"--aircraft: unknown aircraft '{name}'; available: {', '.join(NAMES)}")


def target_aircraft(params: Target) -> Any:
    """A fresh, un-reset black box of these parameters: JSBSim's or an FMU's."""
    return FmuAircraft(params) if isinstance(params, FmuParams) else JSBSimAircraft(params)
