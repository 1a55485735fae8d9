"""Design parameters of an aircraft as one frozen, typed, hashable record.

Defaults are the Stevens & Lewis F-16 (Stevens & Lewis, Appendix A; NASA TP-1538). Surface
rate limits are the F-16 values of Stevens & Lewis section 4.x (60, 80 and 120 deg/s) since the book's
Appendix A model itself has no actuators.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.errors import ConfigError
from pilotcore.settings import unknown_key_error
from pilotcore.units import G0_FPS2


class ParamIndex(IntEnum):
    """Layout of :meth:`AircraftParams.as_vector`, the form the compiled kernels read."""

    WEIGHT_LBF = 0
    G_FPS2 = 1
    JX_SLUGFT2 = 2
    JY_SLUGFT2 = 3
    JZ_SLUGFT2 = 4
    JXZ_SLUGFT2 = 5
    WING_AREA_FT2 = 6
    SPAN_FT = 7
    CBAR_FT = 8
    XCG_REF_CBAR = 9
    XCG_CBAR = 10
    ENGINE_MOMENTUM_SLUGFT2PS = 11
    THRUST_SCALE = 12
    ACTUATOR_BANDWIDTH_RPS = 13
    ELEVATOR_LIMIT_DEG = 14
    AILERON_LIMIT_DEG = 15
    RUDDER_LIMIT_DEG = 16
    ELEVATOR_RATE_LIMIT_DPS = 17
    AILERON_RATE_LIMIT_DPS = 18
    RUDDER_RATE_LIMIT_DPS = 19
    ELEVATOR_EFFECTIVENESS = 20
    AILERON_EFFECTIVENESS = 21
    RUDDER_EFFECTIVENESS = 22


N_PARAMS = len(ParamIndex)
N_DESIGN_PARAMS = int(ParamIndex.ELEVATOR_EFFECTIVENESS)
"""The entries of :class:`ParamIndex` that are fields of :class:`AircraftParams`; after them come the per-row
control effectiveness scales, 1 in every design and drawn per aircraft row by
:mod:`pilotcore.aircraft.airframes` (each scales what its surface's deflection does to the aerodynamics)."""
ROW_SCALES = (ParamIndex.ELEVATOR_EFFECTIVENESS, ParamIndex.AILERON_EFFECTIVENESS, ParamIndex.RUDDER_EFFECTIVENESS)


@dataclass(frozen=True)
class AircraftParams:
    """Every design parameter of the source aircraft; units are in the names."""

    name: str = "f16"
    """Free-text label; not part of the physics but part of the hash."""
    weight_lbf: float = 20490.446
    """Gross weight, lbf; the book's mass is 636.94 slug at g = 32.17 ft/s^2."""
    g_fps2: float = G0_FPS2
    """Gravitational acceleration, ft/s^2 (weight / g is the mass)."""
    jx_slugft2: float = 9496.0
    """Roll moment of inertia Jx about the body x axis, slug·ft²."""
    jy_slugft2: float = 55814.0
    """Pitch moment of inertia Jy about the body y axis, slug·ft²."""
    jz_slugft2: float = 63100.0
    """Yaw moment of inertia Jz about the body z axis, slug·ft²."""
    jxz_slugft2: float = 982.0
    """Product of inertia Jxz, slug·ft² (Jx Jz must exceed Jxz²)."""
    wing_area_ft2: float = 300.0
    """Wing reference area S, ft²."""
    span_ft: float = 30.0
    """Wing span b (reference length of the roll and yaw moments), ft."""
    cbar_ft: float = 11.32
    """Mean aerodynamic chord c-bar (reference length of the pitch moment), ft."""
    xcg_ref_cbar: float = 0.35
    """Reference CG of the aerodynamic data, fraction of the mean chord (cbar)."""
    xcg_cbar: float = 0.35
    """Actual CG position, fraction of the mean chord (cbar; the book's trims use 0.30 to 0.40)."""
    engine_momentum_slugft2ps: float = 160.0
    """Engine angular momentum HX along the body x axis (gyroscopic term), slug·ft²/s."""
    thrust_scale: float = 1.0
    """Multiplies the thrust tables (an engine-sizing design parameter)."""
    actuator_bandwidth_rps: float = 20.2
    """Bandwidth of the first-order surface actuators (the book's 20.2 rad/s lag), rad/s."""
    elevator_limit_deg: float = 25.0
    """Elevator travel, ± deg; a normalised command of 1 asks for this much."""
    aileron_limit_deg: float = 21.5
    """Aileron travel, ± deg; a normalised command of 1 asks for this much."""
    rudder_limit_deg: float = 30.0
    """Rudder travel, ± deg; a normalised command of 1 asks for this much."""
    elevator_rate_limit_dps: float = 60.0
    """Elevator actuator rate limit, deg/s."""
    aileron_rate_limit_dps: float = 80.0
    """Aileron actuator rate limit, deg/s."""
    rudder_rate_limit_dps: float = 120.0
    """Rudder actuator rate limit, deg/s."""
    _vector: Any = field(default=None, init=False, repr=False, compare=False, hash=False)
    """The numeric fields in :class:`ParamIndex` order, read-only, filled once by ``__post_init__`` (what
    :meth:`as_vector` returns)."""

    def __post_init__(self) -> None:
        vector = np.array([getattr(self, p.name.lower()) for p in ParamIndex if p < N_DESIGN_PARAMS]
                          + [1.0] * len(ROW_SCALES), dtype=np.float64)
        vector.setflags(write=False)
        object.__setattr__(self, "_vector", vector)

    @property
    def mass_slug(self) -> float:
        return self.weight_lbf / self.g_fps2

    def as_vector(self) -> npt.NDArray[np.float64]:
        """The parameters in :class:`ParamIndex` order (read-only)."""
        return self._vector  # type: ignore[no-any-return]

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if not f.name.startswith("_")}

    def content_hash(self) -> str:
        """Stable 16-hex-digit hash of every field (canonical JSON, floats by ``repr``)."""
        canonical = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()[:16]

    def replace(self, **changes: Any) -> AircraftParams:
        """A copy with some fields changed, validated like a loaded one."""
        merged = {**self.to_dict(), **changes}
        return AircraftParams.from_mapping(merged, where="AircraftParams.replace")

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "aircraft.source") -> AircraftParams:
        """Build from a (partial) mapping such as ``params.yaml: aircraft.source``; defaults fill the rest.

        Raises :class:`ConfigError` naming the key for an unknown key, a wrong type or an impossible value.
        """
        if not isinstance(mapping, Mapping):
            raise ConfigError(f"{where}: expected a mapping of parameter names, got {type(mapping).__name__}")
        known = [f.name for f in fields(cls) if not f.name.startswith("_")]
        values: dict[str, Any] = {}
        for key, value in mapping.items():
            if key not in known:
                raise unknown_key_error(where, key, known)
            values[key] = _checked_value(f"{where}.{key}", key, value)
        params = cls(**values)
        _check_physical(params, where)
        return params


def _checked_value(path: str, key: str, value: Any) -> Any:
    if key == "name":
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{path}: expected a non-empty string, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{path}: expected a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{path}: must be finite, got {value!r}")
    return float(value)


_MAY_BE_ZERO_OR_NEGATIVE = ("name", "xcg_cbar", "xcg_ref_cbar", "jxz_slugft2", "engine_momentum_slugft2ps")
"""Every other numeric field must be strictly positive (weights, inertias, geometry, limits, bandwidth)."""


def _check_physical(params: AircraftParams, where: str) -> None:
    for name in FIELD_NAMES:
        if name in _MAY_BE_ZERO_OR_NEGATIVE:
            continue
        value = getattr(params, name)
        if not value > 0.0:
            raise ConfigError(f"{where}.{name}: must be > 0, got {value!r}")
    for name in ("xcg_cbar", "xcg_ref_cbar"):
        value = getattr(params, name)
        if not 0.0 < value < 1.0:
            raise ConfigError(f"{where}.{name}: must lie on the chord (0 < x < 1), got {value!r}")
    if params.jx_slugft2 * params.jz_slugft2 <= params.jxz_slugft2**2:
        raise ConfigError(
            f"{where}.jxz_slugft2: inertia tensor not positive definite (jx*jz must exceed jxz^2), "
            f"got jxz={params.jxz_slugft2!r}"
        )


DEFAULT_F16 = AircraftParams()
FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(AircraftParams) if f.name[0] != "_")
