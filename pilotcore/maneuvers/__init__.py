"""Maneuvers as data: phases with targets and exit conditions, and a completion criterion per maneuver.

A phase says what the pilot aims for (bank angle, or a bank schedule over heading change; a load factor,
or hold the pitch attitude, or level off; throttle) and when the phase is over. The criterion says whether a
flown trajectory counts as the maneuver. Pilots (synthetic or the NDI expert's references) read these; no
aircraft code lives here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pilotcore.data.schema import ObsIndex
from pilotcore.errors import ConfigError
from pilotcore.units import DEG_PER_RAD

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Phase:
    """One phase of a maneuver; angles in degrees, heading change measured from the maneuver's start."""

    name: str
    """The phase's name, as the pilot's phase log records it."""
    roll: str
    """``bank``: fly ``bank_deg`` (or ``bank_schedule``); ``hold``: no roll input (p -> 0)."""
    pitch: str
    """``nz``: pull ``nz_g``; ``hold_pitch``: keep the pitch attitude of the phase entry; ``level``: level off."""
    throttle: float
    """Throttle setting the pilot moves to in this phase (0 to 1, set for the reference aircraft)."""
    bank_deg: float = 0.0
    """Bank angle a ``bank`` phase flies, deg."""
    bank_schedule: tuple[tuple[float, float], ...] = ()
    """(heading change deg, bank deg) points, interpolated; overrides ``bank_deg`` when given."""
    nz_g: float = 1.0
    """Load factor an ``nz`` phase pulls, g."""
    exit_bank_within_deg: float | None = None
    """Phase ends once |bank - target| is below this many deg ..."""
    exit_heading_change_deg: float | None = None
    """... or once the heading has changed by at least this many deg ..."""
    exit_upright_climbing: bool = False
    """... or once the aircraft is upright again with the nose at or above the horizon (after a pull-through)."""
    exit_level_s: float | None = None
    """... or once it has been wings level and level (|bank| < 10, |theta - alpha| < 5 deg) this many s."""
    min_duration_s: float = 0.5
    """No exit condition ends the phase before this, s."""
    max_duration_s: float = 40.0
    """The phase ends after this whatever its exit conditions, s."""

    def bank_target_deg(self, heading_change_deg: float) -> float:
        if not self.bank_schedule:
            return self.bank_deg
        x, y = zip(*self.bank_schedule, strict=True)
        return float(np.interp(heading_change_deg, x, y))


@dataclass(frozen=True)
class Criterion:
    """When a flown maneuver counts as completed."""

    heading_change_deg: float = 180.0
    """Heading change the maneuver must achieve, deg."""
    heading_tolerance_deg: float = 15.0
    """Largest |heading change - heading_change_deg| accepted, deg."""
    exit_bank_within_deg: float = 15.0
    """Largest |bank| at the last sample, deg."""
    min_altitude_ft: float = 1000.0
    """Lowest altitude allowed anywhere in the flight, ft."""
    min_airspeed_fps: float = 200.0
    """Lowest true airspeed allowed anywhere in the flight, ft/s."""
    alpha_range_deg: tuple[float, float] = (-20.0, 30.0)
    """Angle of attack (low, high) the flight must stay within, deg; inverted flight (the split-S entry) flies
    at negative alpha."""
    climb: bool | None = None
    """True: must end higher than it started (chandelle); False: lower (split-S); None: either."""


@dataclass(frozen=True)
class Maneuver:
    """A maneuver as data: what the pilot flies, phase by phase, and when it counts as completed."""

    id: str
    """Short name, as params.yaml and file names spell it (``split_s``)."""
    description: str
    """What the maneuver is, in a pilot's words."""
    phases: tuple[Phase, ...]
    """The phases in the order they are flown."""
    criterion: Criterion = field(default_factory=Criterion)
    """When a flown trajectory counts as this maneuver."""


SPLIT_S = Maneuver(
    id="split_s",
    description="Half roll to inverted, then a pull-through of half a loop to upright level flight, heading "
    "reversed, altitude traded for the turn.",
    phases=(
        Phase("roll_inverted", roll="bank", pitch="hold_pitch", throttle=0.2, bank_deg=180.0,
              exit_bank_within_deg=10.0, max_duration_s=6.0),
        Phase("pull_through", roll="hold", pitch="nz", throttle=0.2, nz_g=5.0, exit_upright_climbing=True,
              min_duration_s=2.0, max_duration_s=25.0),
        Phase("recover", roll="bank", pitch="level", throttle=0.6, bank_deg=0.0, exit_level_s=1.5,
              max_duration_s=10.0),
    ),
    criterion=Criterion(climb=False),
)

CHANDELLE = Maneuver(
    id="chandelle",
    description="Maximum-performance climbing turn of 180 deg: bank about 60 deg, pull into the climb, hold "
    "the bank to 90 deg of turn, then roll out progressively to wings level at 180 deg, near minimum speed.",
    phases=(
        Phase("bank_in", roll="bank", pitch="nz", throttle=0.77, bank_deg=60.0, nz_g=1.5,
              exit_bank_within_deg=8.0, max_duration_s=5.0),
        Phase("climbing_turn", roll="bank", pitch="nz", throttle=0.77, bank_deg=60.0, nz_g=3.5,
              exit_heading_change_deg=90.0, max_duration_s=25.0),
        Phase("roll_out", roll="bank", pitch="hold_pitch", throttle=0.77,
              bank_schedule=((90.0, 60.0), (160.0, 45.0), (180.0, 0.0)), exit_heading_change_deg=172.0,
              max_duration_s=35.0),
        Phase("level_wings", roll="bank", pitch="hold_pitch", throttle=0.77, bank_deg=0.0,
              exit_bank_within_deg=5.0, max_duration_s=4.0),
    ),
    criterion=Criterion(climb=True),
)

MANEUVERS: dict[str, Maneuver] = {m.id: m for m in (SPLIT_S, CHANDELLE)}


def get(maneuver_id: str) -> Maneuver:
    """The maneuver with this id, or a ValueError that lists the known ones."""
    try:
        return MANEUVERS[maneuver_id]
    except KeyError:
        raise ConfigError(f"unknown maneuver '{maneuver_id}'; known: {', '.join(MANEUVERS)}") from None


def wrap_deg(angle: FloatArray | float) -> FloatArray | float:
    return (np.asarray(angle) + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class Assessment:
    """A maneuver's criterion applied to one flown trajectory (:func:`assess`)."""

    completed: bool
    """Every test of the criterion passed (and the trajectory is finite)."""
    reasons: tuple[str, ...]
    """One line per failed test; empty when completed."""
    heading_change_deg: float
    """|Heading at the end - heading at the start| (unwrapped), deg."""
    exit_bank_deg: float
    """Bank angle at the last sample, wrapped to [-180, 180), deg."""
    altitude_change_ft: float
    """Altitude at the end minus altitude at the start, ft."""
    min_altitude_ft: float
    """Lowest altitude of the flight, ft."""
    min_airspeed_fps: float
    """Lowest true airspeed of the flight, ft/s."""
    alpha_min_deg: float = 0.0
    """Lowest angle of attack of the flight, deg."""
    alpha_max_deg: float = 0.0
    """Highest angle of attack of the flight, deg."""


MARGINS = ("heading_deg", "exit_bank_deg", "altitude_ft", "airspeed_fps", "alpha_deg", "climb_ft")
"""What :func:`margins` reports, one per test of the criterion."""


def margins(criterion: Criterion, a: Assessment) -> dict[str, float]:
    """How far inside each test of the criterion a flight ended, in the test's unit: positive inside, negative
    outside (the criterion holds when every margin is positive). ``climb_ft`` is the altitude gained (chandelle)
    or lost (split-S), 0 for either."""
    lo, hi = criterion.alpha_range_deg
    climb = {True: a.altitude_change_ft, False: -a.altitude_change_ft, None: 0.0}[criterion.climb]
    return {"heading_deg": criterion.heading_tolerance_deg - abs(a.heading_change_deg - criterion.heading_change_deg),
            "exit_bank_deg": criterion.exit_bank_within_deg - abs(a.exit_bank_deg),
            "altitude_ft": a.min_altitude_ft - criterion.min_altitude_ft,
            "airspeed_fps": a.min_airspeed_fps - criterion.min_airspeed_fps,
            "alpha_deg": min(a.alpha_min_deg - lo, hi - a.alpha_max_deg),
            "climb_ft": climb}


def assess(maneuver: Maneuver, table: FloatArray) -> Assessment:
    """Apply the maneuver's criterion to a flown trajectory (rows in the 18-column observation order)."""
    crit = maneuver.criterion
    psi = np.unwrap(table[:, ObsIndex.PSI_RAD])
    heading = abs(float(psi[-1] - psi[0])) * DEG_PER_RAD
    exit_bank = float(wrap_deg(table[-1, ObsIndex.PHI_RAD] * DEG_PER_RAD))
    dh = float(table[-1, ObsIndex.H_FT] - table[0, ObsIndex.H_FT])
    alpha = table[:, ObsIndex.ALPHA_RAD] * DEG_PER_RAD
    reasons = []
    if not np.all(np.isfinite(table)):
        reasons.append("trajectory is not finite")
    if abs(heading - crit.heading_change_deg) > crit.heading_tolerance_deg:
        reasons.append(f"heading change {heading:.0f} deg, wanted {crit.heading_change_deg:.0f} "
                       f"+/- {crit.heading_tolerance_deg:.0f}")
    if abs(exit_bank) > crit.exit_bank_within_deg:
        reasons.append(f"bank {exit_bank:.0f} deg at exit, wanted within {crit.exit_bank_within_deg:.0f}")
    if table[:, ObsIndex.H_FT].min() < crit.min_altitude_ft:
        reasons.append(f"altitude fell to {table[:, ObsIndex.H_FT].min():.0f} ft")
    if table[:, ObsIndex.VT_FPS].min() < crit.min_airspeed_fps:
        reasons.append(f"airspeed fell to {table[:, ObsIndex.VT_FPS].min():.0f} ft/s")
    lo, hi = crit.alpha_range_deg
    if alpha.min() < lo or alpha.max() > hi:
        reasons.append(f"alpha left [{lo:g}, {hi:g}] deg ({alpha.min():.1f} to {alpha.max():.1f})")
    if crit.climb is True and dh <= 0.0:
        reasons.append(f"ended {-dh:.0f} ft lower, a climb was wanted")
    if crit.climb is False and dh >= 0.0:
        reasons.append(f"ended {dh:.0f} ft higher, a descent was wanted")
    return Assessment(not reasons, tuple(reasons), heading, exit_bank, dh,
                      float(table[:, ObsIndex.H_FT].min()), float(table[:, ObsIndex.VT_FPS].min()),
                      float(alpha.min()), float(alpha.max()))

