"""Aircraft by name: ``source``/``f16`` (the Stevens & Lewis F-16), ``target`` and ``updated_target``
(params.yaml), or a JSBSim model spec ``jsbsim:<model>`` with the model's own parameters."""

from __future__ import annotations

from typing import Any

from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, TargetParams
from pilotcore.aircraft.source import SourceAircraft
from pilotcore.config import ProjectParams, source_params, target_params
from pilotcore.errors import PilotcoreError

NAMES = ("source", "f16", "target", "updated_target", "jsbsim:<model>")


def make_aircraft(name: str, project: ProjectParams) -> Any:
    """A fresh, un-reset aircraft of the given name (the interface of :class:`SourceAircraft`)."""
    if name in ("source", "f16"):
        return SourceAircraft(source_params(project), project.sim.dt_s)
    if name in ("target", "updated_target"):
        return JSBSimAircraft(target_params(project.aircraft, name))
    if name.startswith("jsbsim:") and name[len("jsbsim:"):]:
        return JSBSimAircraft(TargetParams.from_mapping({"model": name[len("jsbsim:"):]}, f"--aircraft {name}"))
    raise PilotcoreError(f"--aircraft: unknown aircraft '{name}'; available: {', '.join(NAMES)}")

