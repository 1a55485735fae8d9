"""Transfer learning that can rescale, on other airframes: each TL option added in turn, judged on test trims.

    .venv/bin/python benchmarks/tl_rescale.py [--aircraft jsbsim:T38,jsbsim:f15] [--maneuvers split_s,chandelle]
        [--rows 0,1,2,3,4] [--json reports/tl-rescale/records.json] [--report reports/tl-rescale/table.md]

Reads the source policies (``models/<tl.source_stage>``) and ``params.yaml``. Per aircraft and maneuver the
synthetic pilot flies one demonstration on the aircraft at the demo trim (as ``pilot airframes`` does); each row
fine-tunes the source policy on it with the row's ``tl`` options and flies the result at the demo trim and from
the evaluation's off-grid trims (the test: ``stop_on: flight`` chooses its epoch on its own validation trims).
Zero-shot (the source policy untouched) is flown from the same starts. Each finished (row, aircraft, maneuver)
is appended to the JSON file at once, and a rerun skips it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.recording import record, write_recorded
from pilotcore.data.demos import read_demo
from pilotcore.data.io import atomic_path, write_json
from pilotcore.errors import PilotcoreError
from pilotcore.evaluate.coverage import off_grid_points
from pilotcore.evaluate.rollout import WindowPolicyController, envelope_summary, evaluate_points
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.policy import CompositeLSTMPolicy, load_model
from pilotcore.learn.transfer import fine_tune, fit_windows, transfer_model
from pilotcore.maneuvers.reference import demo_name, load_reference, write_references
from pilotcore.stages import tl
from pilotcore.stages.airframes import as_target
from pilotcore.stages.project import ProjectParams, load_params

ROWS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("the paper's TL (LSTMs frozen, early stopping on the demo's last 15 %)", {}),
    ("+ the whole demo fitted, the epoch kept chosen by flights from 4 validation trims", {"stop_on": "flight"}),
    ("+ an output scale and offset per command channel", {"adapter": "output"}),
    ("+ the encoder reads the past commands mapped back (tied adapter)", {"adapter": "tied"}),
    ("+ the top encoder LSTM layer unfrozen (L2 to the source, weight 1)", {"unfreeze": "top"}),
)
"""Cumulative: each row's ``tl`` fields are added to the rows above."""


def row_config(project: ProjectParams, row: int) -> ProjectParams:
    fields: dict[str, Any] = {}
    for _, changes in ROWS[: row + 1]:
        fields |= changes
    return dataclasses.replace(project, tl=dataclasses.replace(project.tl, **fields))


def _flown(model: CompositeLSTMPolicy, project: ProjectParams, maneuver_id: str, reference: Any
           ) -> dict[str, Any]:
    maneuver, config = maneuvers.get(maneuver_id), project.evaluate
    point, aircraft = project.sweep.demo_trim, make_aircraft("target", project.fleet)
    drawn = off_grid_points(config)
    trims = [point, *(trim for trim in drawn if tl.trims_at(aircraft, trim))]
    runs = evaluate_points(aircraft, WindowPolicyController(TorchPolicy(model), config.sample_dt_s), reference,
                           maneuver, config, trims)
    test = envelope_summary(runs[1:])
    untrimmable = len(drawn) - (len(trims) - 1)
    return {"demo_pqr_mse": runs[0].metrics["pqr_mse"], "demo_completed": runs[0].completed,
            "off_grid_completion": test["completion_rate"], "off_grid_pqr_mse_median": test["pqr_mse_median"],
            "off_grid": f"{sum(r.completed for r in runs[1:])}/{len(runs) - 1}"
                        + (f" ({untrimmable} untrimmable)" if untrimmable else "")}


def one(project: ProjectParams, aircraft: str, maneuver_id: str, rows: list[int], work: Path,
        done: set[tuple[int, str, str]], source_models: Path) -> list[dict[str, Any]]:
    """Every row not yet ``done`` on one aircraft and maneuver (and zero-shot as row -1)."""
    target = as_target(project, aircraft)  # "target": the profile's own
    target = dataclasses.replace(target, evaluate=project.evaluate)  # the test: the evaluation's off-grid trims
    point = project.sweep.demo_trim
    flight, meta = record(make_aircraft("target", target.fleet), maneuver_id, *point, project.demos.pilot,
                          project.demos.seed, project.demos.sample_dt_s)
    demo = write_recorded(flight, meta, work / "demos" / f"{demo_name(maneuver_id, *point)}.parquet",
                          project.demos.limits())
    write_references([demo], work / "references", project.references, project.demos.limits())
    observations, _ = read_demo(demo, project.demos.limits())
    reference = load_reference(work / "references" / demo.name)
    source_dir = source_models / maneuver_id
    out = []
    if (-1, aircraft, maneuver_id) not in done:
        out.append({"row": -1, "aircraft": aircraft, "maneuver": maneuver_id,
                    **_flown(load_model(source_dir)[0], target, maneuver_id, reference)})
    for row in rows:
        if (row, aircraft, maneuver_id) in done:
            continue
        config = row_config(target, row)
        model = transfer_model(load_model(source_dir)[0], config.tl)
        window = model.arch.window
        score = tl.flight_score(config, maneuver_id, reference) if config.tl.stop_on == "flight" else None
        start = time.perf_counter()
        training = fine_tune(model, *fit_windows(observations, window, config.tl), config.tl,
                             project.bc.reconstruction_weight, label=f"rescale {row} {aircraft} {maneuver_id}",
                             threads=1, score=score)
        out.append({"row": row, "aircraft": aircraft, "maneuver": maneuver_id,
                    "seconds": time.perf_counter() - start, "epochs_run": training["epochs_run"],
                    "kept_epoch": training.get("kept_epoch"), "adapter": training.get("adapter"),
                    **_flown(model, target, maneuver_id, reference)})
        print(f"[tl-rescale] row {row} {aircraft} {maneuver_id}: {out[-1]}", file=sys.stderr, flush=True)
    return out


def _cell(rec: dict[str, Any] | None) -> str:
    if rec is None:
        return "—"
    mark = "✓" if rec["demo_completed"] else "✗"
    return f"{rec['demo_pqr_mse']:.3g} {mark}, {rec['off_grid']}"


def table(records: list[dict[str, Any]], command: str) -> str:
    cases = list(dict.fromkeys((r["aircraft"], r["maneuver"]) for r in records))
    rows = sorted({r["row"] for r in records})
    by = {(r["row"], r["aircraft"], r["maneuver"]): r for r in records}
    names = {-1: "zero-shot (the source policy untouched)", **{i: name for i, (name, _) in enumerate(ROWS)}}
    lines = [f"Made by `{command}`.", "",
             "Per aircraft and maneuver: PQR-MSE (rad²/s²) and completion at the demo trim (750 ft/s, 15,000 ft), "
             "then the off-grid test trims completed.", "",
             "| row | " + " | ".join(f"{a.removeprefix('jsbsim:')} {m}{'' if _checked(records, a, m) else ' †'}"
                                     for a, m in cases)
             + " | demo trims completed |",
             "|---|" + "---|" * (len(cases) + 1)]
    for row in rows:
        cells = [by.get((row, a, m)) for a, m in cases]
        completed = sum(bool(c and c["demo_completed"]) for c in cells)
        lines.append(f"| {row if row >= 0 else ''} {names[row]} | " + " | ".join(_cell(c) for c in cells)
                     + f" | {completed}/{sum(c is not None for c in cells)} |")
    if not all(_checked(records, a, m) for a, m in cases):
        lines += ["", "† its demonstration recorded without the data-compatibility check (`--no-compatibility`)."]
    return "\n".join(lines) + "\n"


def _checked(records: list[dict[str, Any]], aircraft: str, maneuver: str) -> bool:
    return all(r.get("demo_checked", True) for r in records if (r["aircraft"], r["maneuver"]) == (aircraft, maneuver))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aircraft", default="jsbsim:T38,jsbsim:f15,jsbsim:A4,jsbsim:F4N")
    parser.add_argument("--maneuvers", default="split_s,chandelle")
    parser.add_argument("--rows", default=",".join(str(i) for i in range(len(ROWS))))
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--profile", default="", help="a params overlay (params-t38.yaml: its target is the T-38)")
    parser.add_argument("--source-models", default="", help="the source policies (default models/<tl.source_stage>)")
    parser.add_argument("--json", default="reports/tl-rescale/records.json")
    parser.add_argument("--report", default="")
    parser.add_argument("--no-compatibility", action="store_true",
                        help="record the demos without the data-compatibility check (a model whose nz_g the check "
                             "refuses)")
    args = parser.parse_args()
    project = load_params(args.params, args.profile or None)
    source_models = Path(args.source_models or f"models/{project.tl.source_stage}")
    if args.no_compatibility:
        unchecked = dataclasses.replace(project.demos.compatibility, enabled=False)
        project = dataclasses.replace(project, demos=dataclasses.replace(project.demos, compatibility=unchecked))
    out = Path(args.json)
    records: list[dict[str, Any]] = json.loads(out.read_text())["runs"] if out.exists() else []
    rows = [int(r) for r in args.rows.split(",")]
    command = " ".join(["python", f"benchmarks/{Path(sys.argv[0]).name}", *sys.argv[1:]])
    for aircraft in args.aircraft.split(","):
        for maneuver_id in args.maneuvers.split(","):
            done = {(r["row"], r["aircraft"], r["maneuver"]) for r in records}
            with tempfile.TemporaryDirectory(prefix="tl-rescale-") as work:
                try:
                    found = one(project, aircraft, maneuver_id, rows, Path(work), done, source_models)
                    records += [{**r, "demo_checked": not args.no_compatibility} for r in found]
                except PilotcoreError as exc:  # a demo the aircraft cannot fly or the checks refuse: say so, go on
                    print(f"[tl-rescale] {aircraft} {maneuver_id}: skipped: {exc}", file=sys.stderr, flush=True)
                    continue
            write_json({"command": command, "runs": records}, out)
    write_json({"command": command, "runs": records}, out)
    text = table(records, command)
    print(text)
    if args.report:
        with atomic_path(Path(args.report)) as tmp:
            tmp.write_text("# TL that can rescale, on other airframes\n\n" + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
