"""How large a design change is: the change scaled by a factor, and the measured deviation of the dynamics.

A change is the difference between two parameter sets of one black box (the target and the updated target):
two :class:`TargetParams` of one JSBSim model, or two :class:`FmuParams` of one FMU (its own parameters and the
backend's authority and lag). :func:`scaled_change` gives the aircraft at a fraction of it (0: the target, 1:
the updated target, above 1: further along the same direction), for the change-size sweeps. :func:`dynamics_deviation`
measures the change in the aircraft's response: the same doublet on each surface from the same trim, flown
by both aircraft, compared in body rates.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft.fmu_backend import FmuAircraft, FmuParams, describe
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, TargetParams, model_mass_balance
from pilotcore.data.schema import ObsIndex
from pilotcore.errors import ConfigError

FloatArray = npt.NDArray[np.float64]

_MASS = (("empty_weight_lbf", "emptywt"), ("ixx_slugft2", "ixx"), ("iyy_slugft2", "iyy"), ("izz_slugft2", "izz"),
         ("ixz_slugft2", "ixz"))
_NEUTRAL = {"cg_aft_in": 0.0, "elevator_authority": 1.0, "aileron_authority": 1.0, "rudder_authority": 1.0,
            "actuator_lag_s": 0.0}


def _values(params: TargetParams, own: dict[str, float]) -> dict[str, float]:
    """Every changeable quantity of ``params`` with 'keep the model's' (0) replaced by the model's value."""
    out = {name: getattr(params, name) or own[tag] for name, tag in _MASS}  # ixz in the XML's sign, as both keep it
    return out | {name: getattr(params, name) for name in _NEUTRAL}


def _fmu_values(params: FmuParams) -> dict[str, float]:
    """Every changeable quantity of an FMU target: its parameters (the FMU's start values where not set) and the
    backend's authority and lag."""
    starts = describe(Path(params.fmu)).parameter_starts
    return {**starts, **params.parameter_values()} | {name: getattr(params, name) for name in _NEUTRAL
                                                        if name != "cg_aft_in"}


def _fmu_pair(nominal: Any, updated: Any) -> bool:
    """Whether the change is between two FMU parameter sets (refused when it mixes backends or FMUs)."""
    kinds = (isinstance(nominal, FmuParams), isinstance(updated, FmuParams))
    if kinds[0] != kinds[1] or (kinds[0] and (nominal.fmu, nominal.mapping) != (updated.fmu, updated.mapping)):
        raise ConfigError(f"a change is between two parameter sets of one model; got {nominal.model} and "
                          f"{updated.model}")
    return kinds[0]


def differences(nominal: Any, updated: Any) -> list[tuple[str, float, float]]:
    """(parameter, nominal value, updated value) of every quantity the change moves, with 'keep the model's'
    replaced by the model's own value."""
    if _fmu_pair(nominal, updated):
        a, b = _fmu_values(nominal), _fmu_values(updated)
        return [(name, a[name], b[name]) for name in a if a[name] != b[name]]
    own = model_mass_balance(nominal.model)
    a, b = _values(nominal, own), _values(updated, own)
    return [(name, a[name], b[name]) for name in a if a[name] != b[name]]


def _scaled_fmu(nominal: FmuParams, updated: FmuParams, size: float) -> FmuParams:
    a, b = _fmu_values(nominal), _fmu_values(updated)
    moved = {name: a[name] + size * (b[name] - a[name]) for name in a}
    backend: dict[str, Any] = {name: moved.pop(name) for name in _NEUTRAL if name != "cg_aft_in"}
    changed = dataclasses.replace(nominal.with_parameters(moved), **backend)
    changed.validate(f"change x{size:g}")
    return changed


def scaled_change(nominal: Any, updated: Any, size: float) -> Any:
    """The aircraft ``size`` of the way from ``nominal`` to ``updated`` (every quantity moved linearly)."""
    if _fmu_pair(nominal, updated):
        return nominal if size == 0.0 else updated if size == 1.0 else _scaled_fmu(nominal, updated, size)
    if (nominal.model, nominal.fbw_override) != (updated.model, updated.fbw_override):
        raise ConfigError(f"a change is between two parameter sets of one model; got {nominal.model} and "
                          f"{updated.model}")
    if size == 0.0:
        return nominal
    if size == 1.0:
        return updated
    own = model_mass_balance(nominal.model)
    a, b = _values(nominal, own), _values(updated, own)
    moved: dict[str, Any] = {name: a[name] + size * (b[name] - a[name]) for name in a}
    mass_changed = any(moved[name] != a[name] for name, _ in _MASS)
    if not mass_changed:
        moved |= {name: getattr(nominal, name) for name, _ in _MASS}
    changed = dataclasses.replace(nominal, **moved)
    changed.validate(f"change x{size:g}")
    return changed


@dataclasses.dataclass(frozen=True)
class Probe:
    """The doublet flown on each surface: ``amplitude`` (normalised command) for ``pulse_s`` up, as long
    down, then back to trim, recorded for ``seconds`` at ``(vt_fps, h_ft)``."""

    vt_fps: float = 750.0
    """Airspeed of the trim every doublet starts from, ft/s."""
    h_ft: float = 15000.0
    """Altitude of that trim, ft."""
    amplitude: float = 0.05
    """Size of the doublet, in normalised command (added, then subtracted, on one surface at a time)."""
    pulse_s: float = 0.5
    """Length of each half of the doublet, s."""
    seconds: float = 3.0
    """Length of the record, from the start of the doublet, s."""


def rate_responses(params: TargetParams | FmuParams, probe: Probe) -> FloatArray:
    """(3 surfaces, samples, 3 rates): P, Q, R minus their trim values after a doublet on the elevator, the
    aileron and the rudder, each from a fresh trim."""
    aircraft: Any = FmuAircraft(params) if isinstance(params, FmuParams) else JSBSimAircraft(params)
    every = 1
    n = round(probe.seconds / aircraft.dt_s)
    pulse = round(probe.pulse_s / aircraft.dt_s)
    out = np.zeros((3, n, 3))
    for surface in range(3):
        first = aircraft.reset_to([probe.vt_fps], [probe.h_ft])
        trim = aircraft.trim_commands
        for k in range(n):
            command = trim.copy()
            sign = 1.0 if k < pulse else -1.0 if k < 2 * pulse else 0.0
            command[0, 1 + surface] += sign * probe.amplitude
            aircraft.step(command, every)
            obs = aircraft.observation()[0]
            out[surface, k] = obs[[ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]] - first[0, [
                ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]]
    return out


def dynamics_deviation(nominal: Any, updated: Any, probe: Probe | None = None) -> dict[str, Any]:
    """The relative change of the body-rate response to each surface's doublet: ``|w_updated - w_nominal| /
    |w_nominal|`` over the record (the response's own axis and the cross-coupled ones together), per surface,
    and their maximum (``deviation``): 0 for the same aircraft, 0.5 when a response is half as large."""
    probe = probe or Probe()
    a, b = rate_responses(nominal, probe), rate_responses(updated, probe)
    per = [float(np.linalg.norm(b[s] - a[s]) / max(float(np.linalg.norm(a[s])), 1e-12)) for s in range(3)]
    return {"elevator": per[0], "aileron": per[1], "rudder": per[2], "deviation": max(per),
            "probe": dataclasses.asdict(probe)}
