"""Source airframe randomisation: each aircraft row of a batch flies its own variant of the source F-16.

``params.yaml: airframes`` gives a range per factor. A row's factors are drawn from a seed made of
``airframes.seed`` and the row's key (what it flies and from where), so a row draws the same airframe whatever
batch or chunk it sits in. The factors scale the source's own parameters in the row's parameter matrix:

- ``<surface>_effectiveness``: what the surface's deflection does to the aerodynamics (forces and moments);
- ``actuator_bandwidth``: the surface actuators' bandwidth (their lag);
- ``mass``: the weight (thrust, geometry and aerodynamic data unchanged);
- ``inertia``: each moment of inertia Jx, Jy, Jz (drawn per axis; Jxz unchanged);
- ``xcg_shift_cbar``: added to the CG position, fraction of the mean chord.

The NDI expert reads the row's matrix and so knows the airframe it flies; the learner sees only its usual
inputs. Draws are plain products and sums of uniform numbers, so they are the same bits on every CPU.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft.params import ParamIndex
from pilotcore.errors import ConfigError

FloatArray = npt.NDArray[np.float64]
Range = tuple[float, float]

_SCALES: dict[str, tuple[ParamIndex, ...]] = {
    "elevator_effectiveness": (ParamIndex.ELEVATOR_EFFECTIVENESS,),
    "aileron_effectiveness": (ParamIndex.AILERON_EFFECTIVENESS,),
    "rudder_effectiveness": (ParamIndex.RUDDER_EFFECTIVENESS,),
    "actuator_bandwidth": (ParamIndex.ACTUATOR_BANDWIDTH_RPS,),
    "mass": (ParamIndex.WEIGHT_LBF,),
    "inertia": (ParamIndex.JX_SLUGFT2, ParamIndex.JY_SLUGFT2, ParamIndex.JZ_SLUGFT2),
}
"""Each multiplying factor and the parameters it scales (``inertia``: one draw per axis)."""
_XCG_LIMITS = (0.05, 0.60)
"""The CG a drawn airframe may have, fraction of the chord (the book's trims use 0.30 to 0.40)."""


@dataclass(frozen=True)
class AirframeConfig:
    """``params.yaml: airframes``: the source airframes the sweep and the C-DAgger / DAgger rollouts fly."""

    randomise: bool = False
    """Draw an airframe per aircraft row (false: every row flies the source F-16 of ``aircraft.source``)."""
    seed: int = 0
    """Seed of the draws (each row's own seed is made of it and the row's key)."""
    elevator_effectiveness: Range = (0.5, 2.0)
    """Factor on what the elevator's deflection does, [low, high]."""
    aileron_effectiveness: Range = (0.5, 2.0)
    """Factor on what the ailerons' deflection does, [low, high]."""
    rudder_effectiveness: Range = (0.5, 2.0)
    """Factor on what the rudder's deflection does, [low, high]."""
    actuator_bandwidth: Range = (0.5, 1.5)
    """Factor on the surface actuators' bandwidth, [low, high] (0.5: twice the lag)."""
    mass: Range = (0.85, 1.2)
    """Factor on the weight, [low, high]."""
    inertia: Range = (0.7, 1.4)
    """Factor on each of Jx, Jy, Jz (drawn per axis), [low, high]."""
    xcg_shift_cbar: Range = (-0.05, 0.05)
    """Added to the CG, fraction of the mean chord, [low, high]."""

    def validate(self, where: str) -> None:
        for name in (*_SCALES, "xcg_shift_cbar"):
            span = getattr(self, name)
            if len(span) != 2 or not span[0] <= span[1]:
                raise ConfigError(f"{where}.{name}: expected [low, high] with low <= high, got {list(span)}")
            if name in _SCALES and not span[0] > 0.0:
                raise ConfigError(f"{where}.{name}: a factor must be > 0, got {list(span)}")
        shift = self.xcg_shift_cbar
        if shift[0] < -0.25 or shift[1] > 0.25:
            raise ConfigError(f"{where}.xcg_shift_cbar: must lie in [-0.25, 0.25], got {list(shift)}")

    def ranges(self) -> dict[str, list[float]]:
        """Every range by name (for cards and reports)."""
        return {f.name: list(getattr(self, f.name)) for f in fields(self) if f.name not in ("randomise", "seed")}


def row_seed(seed: int, key: str) -> int:
    """The seed of the row keyed ``key`` (a hash, so neighbouring keys draw unrelated airframes)."""
    return int.from_bytes(hashlib.sha256(f"{seed}/{key}".encode()).digest()[:8], "little")


def factors(config: AirframeConfig, key: str) -> dict[str, float]:
    """The factors of the airframe keyed ``key``: one per scale (``inertia_x``, ``_y``, ``_z`` per axis) and the
    CG shift."""
    rng = np.random.default_rng(row_seed(config.seed, key))
    out: dict[str, float] = {}
    for name, indices in _SCALES.items():
        low, high = getattr(config, name)
        draws = rng.random(len(indices))
        labels = [name] if len(indices) == 1 else [f"{name}_{axis}" for axis in "xyz"]
        out.update({label: float(low + (high - low) * u) for label, u in zip(labels, draws, strict=True)})
    low, high = config.xcg_shift_cbar
    out["xcg_shift_cbar"] = float(low + (high - low) * rng.random())
    return out


def apply(row: FloatArray, drawn: dict[str, float]) -> FloatArray:
    """A copy of the parameter vector ``row`` with the factors of :func:`factors` applied."""
    out = np.array(row, dtype=np.float64, copy=True)
    for name, indices in _SCALES.items():
        labels = [name] if len(indices) == 1 else [f"{name}_{axis}" for axis in "xyz"]
        for label, index in zip(labels, indices, strict=True):
            out[index] *= drawn[label]
    out[ParamIndex.XCG_CBAR] = float(np.clip(out[ParamIndex.XCG_CBAR] + drawn["xcg_shift_cbar"], *_XCG_LIMITS))
    return out


def draw(config: AirframeConfig, base: FloatArray, keys: Sequence[str]) -> FloatArray | None:
    """The (N, N_PARAMS) matrix of one drawn airframe per key, from the source's vector ``base``; None when
    ``config.randomise`` is off (every row flies ``base`` itself)."""
    if not config.randomise:
        return None
    return np.stack([apply(base, factors(config, key)) for key in keys]) if keys else np.zeros((0, len(base)))
