"""An FMU against the model it implements: the same trims, the same open-loop response to a doublet.

For an FMU of the Stevens & Lewis F-16 (``pilot fmu build``) the model is the source aircraft itself, so the
black box, trimmed by the project's trimmer through its inputs and outputs only, must agree with the source's
own trim (Stevens & Lewis section 3.6, solved on the model's derivatives) and fly every doublet as the source
flies it. :func:`compare` gives both, :func:`markdown` the table ``pilot fmu check`` writes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft.change import Probe
from pilotcore.aircraft.fmu_backend import FmuAircraft, FmuParams
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft
from pilotcore.aircraft.state import ControlIndex, StateIndex
from pilotcore.aircraft.trim import trim
from pilotcore.data.schema import ObsIndex
from pilotcore.units import DEG_PER_RAD

FloatArray = npt.NDArray[np.float64]

GROUPS: dict[str, tuple[list[ObsIndex], str]] = {
    "airspeed": ([ObsIndex.VT_FPS], "ft/s"),
    "angles": ([ObsIndex.ALPHA_RAD, ObsIndex.BETA_RAD, ObsIndex.PHI_RAD, ObsIndex.THETA_RAD, ObsIndex.PSI_RAD],
               "rad"),
    "rates": ([ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS], "rad/s"),
    "position": ([ObsIndex.PN_FT, ObsIndex.PE_FT, ObsIndex.H_FT], "ft"),
    "nz": ([ObsIndex.NZ_G], "g"),
}
"""The observation columns compared, in groups of one unit each."""
SURFACES = ("elevator", "aileron", "rudder")


def _trim_row(vt_fps: float, h_ft: float, source: AircraftParams, aircraft: FmuAircraft) -> dict[str, Any]:
    """Both trims at one point: alpha (deg), throttle and the three surfaces (deg)."""
    book = trim(source, vt_fps, h_ft)
    book.require_all()
    found = aircraft.trim(vt_fps, h_ft)
    limits = np.array([1.0, source.elevator_limit_deg, source.aileron_limit_deg, source.rudder_limit_deg])
    fmu = {"alpha_deg": found.state["alpha_rad"] * DEG_PER_RAD, **dict(zip(
        ("throttle", "elevator_deg", "aileron_deg", "rudder_deg"), (found.commands * limits).tolist(), strict=True))}
    own = {"alpha_deg": float(book.states[0, StateIndex.ALPHA_RAD]) * DEG_PER_RAD,
           "throttle": float(book.controls[0, ControlIndex.THROTTLE]),
           "elevator_deg": float(book.controls[0, ControlIndex.ELEVATOR_DEG]),
           "aileron_deg": float(book.controls[0, ControlIndex.AILERON_DEG]),
           "rudder_deg": float(book.controls[0, ControlIndex.RUDDER_DEG])}
    return {"vt_fps": vt_fps, "h_ft": h_ft, "source": own, "fmu": fmu,
            "max_abs_difference": max(abs(own[k] - fmu[k]) for k in own)}


def _doublet(surface: int, probe: Probe, dt_s: float) -> list[float]:
    """The doublet's increment on ``surface`` at each step: up for ``pulse_s``, down as long, then zero."""
    n, pulse = round(probe.seconds / dt_s), round(probe.pulse_s / dt_s)
    return [probe.amplitude if k < pulse else -probe.amplitude if k < 2 * pulse else 0.0 for k in range(n)]


def _fly(aircraft: Any, start: FloatArray, surface: int, increments: list[float]) -> FloatArray:
    """Observations after each step of the doublet flown open loop from the trim's commands ``start``."""
    out = []
    for increment in increments:
        command = start.copy()
        command[0, 1 + surface] += increment
        aircraft.step(command)
        out.append(aircraft.observation()[0])
    return np.array(out)


def _doublet_row(fmu: FmuParams, source: AircraftParams, probe: Probe, surface: int) -> dict[str, Any]:
    """One surface's doublet on both from the probe's trim: the largest difference per group, and the largest
    rate difference relative to the largest rate response."""
    aircraft = FmuAircraft(fmu)
    aircraft.reset_to([probe.vt_fps], [probe.h_ft])
    book = SourceAircraft(source, aircraft.dt_s)
    book.reset(trim(source, probe.vt_fps, probe.h_ft))
    increments = _doublet(surface, probe, aircraft.dt_s)
    flown = _fly(aircraft, aircraft.trim_commands, surface, increments)
    own = _fly(book, book.trim_commands, surface, increments)
    aircraft.close()
    rates = [int(c) for c in GROUPS["rates"][0]]
    response = float(np.abs(own[:, rates] - own[0, rates]).max())
    row: dict[str, Any] = {"surface": SURFACES[surface], "samples": len(increments),
                           "rate_response_rps": response}
    for name, (columns, _) in GROUPS.items():
        row[name] = float(np.abs(flown[:, columns] - own[:, columns]).max())
    row["rates_relative"] = row["rates"] / max(response, 1e-12)
    return row


def compare(fmu: FmuParams, source: AircraftParams, points: Sequence[tuple[float, float]],
            probe: Probe | None = None) -> dict[str, Any]:
    """The trims at ``points`` and the doublet on each surface (from the probe's trim), FMU against source."""
    probe = probe or Probe()
    aircraft = FmuAircraft(fmu)
    trims = [_trim_row(vt, h, source, aircraft) for vt, h in points]
    step_s = aircraft.dt_s
    aircraft.close()
    doublets = [_doublet_row(fmu, source, probe, surface) for surface in range(3)]
    return {"fmu": fmu.fmu, "step_s": step_s, "probe": dict(probe.__dict__), "trims": trims,
            "doublets": doublets, "max_trim_difference": max(t["max_abs_difference"] for t in trims),
            "max_rate_difference_rps": max(d["rates"] for d in doublets)}


def markdown(found: dict[str, Any], command: str) -> str:
    """The equivalence table of :func:`compare`."""
    probe = found["probe"]
    lines = [f"# The FMU `{found['fmu']}` against the source F-16 it implements", "",
             f"From `{command}`.", "",
             "## Trims (wings level): the project's trimmer through the FMU's inputs and outputs, against the "
             "source's own trim", "",
             "| vt ft/s | h ft | alpha deg (source / FMU) | throttle | elevator deg | aileron deg | rudder deg | "
             "largest difference |", "|---|---|---|---|---|---|---|---|"]
    for t in found["trims"]:
        s, f = t["source"], t["fmu"]
        cells = [f"{s[k]:.6f} / {f[k]:.6f}" for k in ("alpha_deg", "throttle", "elevator_deg", "aileron_deg",
                                                        "rudder_deg")]
        lines.append(f"| {t['vt_fps']:g} | {t['h_ft']:g} | " + " | ".join(cells)
                     + f" | {t['max_abs_difference']:.2g} |")
    lines += ["", f"## Doublets: {probe['amplitude']:g} of a normalised command for {probe['pulse_s']:g} s up, "
              f"as long down, from the trim at {probe['vt_fps']:g} ft/s / {probe['h_ft']:g} ft, {probe['seconds']:g} "
              f"s at {found['step_s']:g} s steps; largest difference over the record", "",
              "| surface | " + " | ".join(f"{name} ({unit})" for name, (_, unit) in GROUPS.items())
              + " | rate response (rad/s) | rates, relative |", "|---|" + "---|" * (len(GROUPS) + 2)]
    for d in found["doublets"]:
        lines.append(f"| {d['surface']} | " + " | ".join(f"{d[name]:.2g}" for name in GROUPS)
                     + f" | {d['rate_response_rps']:.3g} | {d['rates_relative']:.2g} |")
    return "\n".join([*lines, ""])
