"""Other airframes: the synthetic pilot on each aircraft, and transfer from the F-16 source policy to each.

For every aircraft named (the source F-16, the F-16 target, any JSBSim jet): the pilot's demonstrations of both
maneuvers at the demo trims (completed, heading change, exit bank, altitude change); then, at the transfer demo's
trim (750 ft/s, 15,000 ft), the source policy flown as it is (zero-shot), transfer-learned from that one demo, and
trained from scratch on it, each with its PQR-MSE and completion: the transfer stage's own code
(:func:`pilotcore.stages.tl.run_maneuver`) with the aircraft as target, on the demo trim only.
``pilot airframes`` writes the table (``reports/airframes.md``, ``.json``).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.jsbsim_backend import TargetParams
from pilotcore.control.recording import record, write_recorded
from pilotcore.data.io import atomic_path
from pilotcore.errors import DataError
from pilotcore.maneuvers.reference import demo_name, write_references
from pilotcore.stages import tl
from pilotcore.stages.project import ProjectParams

POLICIES = ("zero_shot", "tl", "scratch")


def pilot_rows(project: ProjectParams, aircraft: str) -> list[dict[str, Any]]:
    """The synthetic pilot's flights of every demo maneuver at every demo trim on ``aircraft``."""
    demos, rows = project.demos, []
    for i, maneuver in enumerate(demos.maneuvers):
        for j, (vt, h) in enumerate(demos.trims()):
            flight, _ = record(make_aircraft(aircraft, project.fleet), maneuver, vt, h, demos.pilot,
                                  demos.seed + 100 * i + j, demos.sample_dt_s)
            a = flight.assessment
            rows.append({"aircraft": aircraft, "maneuver": maneuver, "vt_fps": vt, "h_ft": h,
                         "completed": a.completed, "heading_change_deg": a.heading_change_deg,
                         "exit_bank_deg": a.exit_bank_deg, "altitude_change_ft": a.altitude_change_ft,
                         "reasons": list(a.reasons)})
    return rows


def as_target(project: ProjectParams, aircraft: str) -> ProjectParams:
    """``project`` with ``aircraft`` as its target, evaluated at the demo trim only (no grid, off-grid trims or
    weight sweep: those are the transfer stage's, on its own target)."""
    targets = dict(project.fleet.targets)
    if aircraft != "target":
        targets["target"] = TargetParams.from_mapping(
            {"model": aircraft.removeprefix("jsbsim:"), "fbw_override": aircraft == "jsbsim:f16"}, aircraft)
    point = (project.sweep.demo_vt_fps,), (project.sweep.demo_h_ft,)
    grid = dataclasses.replace(project.sweep.grid, vt_fps=point[0], h_ft=point[1])
    return dataclasses.replace(
        project, fleet=dataclasses.replace(project.fleet, targets=targets),
        sweep=dataclasses.replace(project.sweep, grid=grid),
        evaluate=dataclasses.replace(project.evaluate, off_grid_trims=0, perturbed_starts=0),
        tl=dataclasses.replace(project.tl, weight_sweep=()))


def transfer_rows(project: ProjectParams, aircraft: str, maneuver: str, source_models: Path,
                  work: Path) -> dict[str, Any]:
    """Zero-shot, TL and from-scratch on ``aircraft`` from one pilot demonstration at the demo trim."""
    target = as_target(project, aircraft)
    point = (project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
    flight, meta = record(make_aircraft("target", target.fleet), maneuver, *point, project.demos.pilot,
                          project.demos.seed, project.demos.sample_dt_s)
    demo = write_recorded(flight, meta, work / "demos" / f"{demo_name(maneuver, *point)}.parquet",
                          project.demos.limits())
    write_references([demo], work / "references", project.references, project.demos.limits())
    result = tl.run_maneuver(target, maneuver, tl.TLInputs(source_models, work / "demos", work / "references"))
    return {name: {k: result.rows[name][k] for k in ("pqr_mse", "completed", "terminated_reason")}
            for name in POLICIES}


def run(project: ProjectParams, aircraft: list[str], source_models: Path) -> list[dict[str, Any]]:
    """One record per aircraft: its pilot flights and, for each maneuver, its transfer results. A maneuver whose
    demonstration the data checks refuse (``demos.compatibility``) is recorded as ``refused`` with the reason, and
    the run goes on with the next."""
    out = []
    for name in aircraft:
        transfers: dict[str, Any] = {}
        if name not in ("source", "f16"):
            with tempfile.TemporaryDirectory(prefix="pilot-airframes-") as work:
                for m in project.demos.maneuvers:
                    try:
                        transfers[m] = transfer_rows(project, name, m, source_models, Path(work) / m)
                    except DataError as exc:
                        reason = str(exc).replace(f"{Path(work) / m / 'demos'}/", "")
                        print(f"[airframes] {name} {m}: refused: {reason}", file=sys.stderr, flush=True)
                        transfers[m] = {"refused": reason}
        out.append({"aircraft": name, "pilot": pilot_rows(project, name), "transfer": transfers})
    return out


def _flight(row: dict[str, Any]) -> str:
    mark = "✓" if row["completed"] else "✗"
    return (f"{mark} {row['heading_change_deg']:.0f}° / {row['exit_bank_deg']:+.0f}° / "
            f"{row['altitude_change_ft']:+,.0f} ft")


def markdown(records: list[dict[str, Any]], command: str) -> str:
    """The two tables: the pilot's demonstrations, then transfer at the demo trim."""
    trims = sorted({(r["vt_fps"], r["h_ft"]) for rec in records for r in rec["pilot"]}, reverse=True)
    maneuvers = list(dict.fromkeys(r["maneuver"] for rec in records for r in rec["pilot"]))
    head = " | ".join(f"{m} {vt:g}/{h:g}" for m in maneuvers for vt, h in trims)
    lines = [f"Made by `{command}`.", "", "## The synthetic pilot's demonstrations",
             "", "Completed (✓/✗), heading change / exit bank / altitude change, per maneuver and trim (ft/s / ft).",
             "", f"| aircraft | {head} |", "|---|" + "---|" * (len(maneuvers) * len(trims))]
    for rec in records:
        cells = {(r["maneuver"], r["vt_fps"], r["h_ft"]): _flight(r) for r in rec["pilot"]}
        lines.append(f"| {rec['aircraft']} | " + " | ".join(cells[(m, vt, h)] for m in maneuvers
                                                           for vt, h in trims) + " |")
    lines += ["", "## Transfer from the F-16 source policy, at 750 ft/s / 15,000 ft",
              "", "PQR-MSE (rad²/s²) and completion (✓/✗) of the source policy as it is (zero-shot), after "
              "transfer learning from the one demonstration (TL), and trained from scratch on it.", "",
              "| aircraft | maneuver | zero-shot | TL | from scratch |", "|---|---|---|---|---|"]
    for rec in records:
        for maneuver, rows in rec["transfer"].items():
            if "refused" in rows:
                lines.append(f"| {rec['aircraft']} | {maneuver} | its demonstration refused: {rows['refused']} | | |")
                continue
            scores = [f"{rows[p]['pqr_mse']:.3g} {'✓' if rows[p]['completed'] else '✗'}" for p in POLICIES]
            lines.append(f"| {rec['aircraft']} | {maneuver} | {scores[0]} | {scores[1]} | {scores[2]} |")
    return "\n".join(lines) + "\n"


def write(records: list[dict[str, Any]], out: Path, command: str) -> Path:
    """``out`` (Markdown) and the records beside it as JSON. Atomic."""
    with atomic_path(out.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps(records, indent=1, default=float) + "\n")
    with atomic_path(out) as tmp:
        tmp.write_text("# Other airframes\n\n" + markdown(records, command))
    return out
