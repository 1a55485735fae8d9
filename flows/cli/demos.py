"""Pilot demonstrations: record with the synthetic pilot, validate your own."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flows.cli.common import (
    HOption,
    JsonOption,
    ParamsOption,
    StagePaths,
    VtOption,
    expand,
    print_json,
    stage_paths,
)
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.recording import record, write_recorded
from pilotcore.data.demos import Limits, compatibility_report, read_demo, validate
from pilotcore.data.io import atomic_path
from pilotcore.evaluate.figures import plot_compatibility, plot_flight
from pilotcore.maneuvers.reference import demo_name
from pilotcore.stages.project import load_params

app = typer.Typer(name="demos", help=__doc__)


@app.command("record")
def demos_record_command(
    maneuver: Annotated[str, typer.Option("--maneuver", help="split_s or chandelle.")],
    vt_fps: VtOption,
    h_ft: HOption,
    out: Annotated[Path, typer.Option("--out", help="Output Parquet.")],
    aircraft: Annotated[str, typer.Option(
        "--aircraft", help="source, target, updated_target, jsbsim:<model>, fmu:<path>.")]
    = "target",
    seed: Annotated[int, typer.Option("--seed", help="Seed of the pilot's tremor.")] = 0,
    allow_incomplete: Annotated[bool, typer.Option("--allow-incomplete", help="Write even if not completed.")]
    = False,
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Fly one maneuver with the synthetic pilot and write it as a demonstration."""
    project = load_params(params)
    flight, meta = record(make_aircraft(aircraft, project.fleet), maneuver, vt_fps, h_ft, project.demos.pilot, seed,
                          project.demos.sample_dt_s)
    write_recorded(flight, meta, out, project.demos.limits(), allow_incomplete)
    summary = {"out": str(out), "rows": int(flight.table.shape[0]), "completed": meta["completed"],
               "assessment": meta["assessment"], "phases": meta["phases"]}
    if as_json:
        print_json(summary)
    else:
        typer.echo(f"{maneuver} on {aircraft} at {vt_fps:g} ft/s {h_ft:g} ft: "
                   f"{'completed' if meta['completed'] else 'NOT completed'}, {summary['rows']} samples -> {out}")


@app.command("record-set")
def demos_record_set_command(
    out_dir: Annotated[Path | None, typer.Option(
        "--out", help="Folder of the demonstration set (default: demos.folder).")] = None,
    params: ParamsOption = Path("params.yaml"),
    profile: Annotated[Path | None, typer.Option(
        "--profile", help="A profile on top of params.yaml (params-t38.yaml: the T-38's set).")] = None,
) -> None:
    """Record the whole demonstration set of params.yaml (every maneuver at every demo trim)."""
    project = load_params(params, profile)
    demos = project.demos
    out_dir = out_dir or Path(demos.folder)
    for i, maneuver in enumerate(demos.maneuvers):
        for j, (vt, h) in enumerate(demos.trims()):
            flight, meta = record(make_aircraft(demos.aircraft, project.fleet), maneuver, vt, h, demos.pilot,
                                  demos.seed + 100 * i + j, demos.sample_dt_s)
            path = write_recorded(flight, meta, out_dir / f"{demo_name(maneuver, vt, h)}.parquet",
                                  project.demos.limits())
            typer.echo(f"{path}: {flight.table.shape[0]} samples, heading change "
                       f"{flight.assessment.heading_change_deg:.0f} deg, altitude change "
                       f"{flight.assessment.altitude_change_ft:+.0f} ft")


@app.command("validate")
def demos_validate_command(
    paths: Annotated[list[Path], typer.Argument(help="Demonstration files or folders (.parquet, .csv).")],
    params: ParamsOption = Path("params.yaml"),
    report_dir: Annotated[Path | None, typer.Option(
        "--report", help="Also write the data-compatibility table (compatibility.md) and each file's residual plot "
        "here.")] = None,
    as_json: JsonOption = False,
) -> None:
    """Check demonstrations against the schema and against each other's kinematics (the data-compatibility check:
    rates against attitudes, airspeed against positions, the load factor); one line per problem (file, column,
    row or estimate); exit 1 if any."""
    limits = load_params(params).demos.limits()
    files = expand(paths)
    report = {str(f): validate(f, limits) for f in files}
    problems = [line for lines in report.values() for line in lines]
    if report_dir is not None:
        _compatibility_report(files, limits, report_dir)
    if as_json:
        print_json({"files": len(files), "valid": sum(not v for v in report.values()), "problems": problems})
    else:
        for line in problems:
            typer.echo(line, err=True)
        typer.echo(f"{len(files) - sum(bool(v) for v in report.values())} of {len(files)} files valid")
    if problems or not files:
        raise typer.Exit(code=1)


@app.command("plot")
@stage_paths("demo_figures")
def demos_plot_command(
    *,
    paths: Annotated[list[Path], typer.Argument(help="Demonstration files or folders.")],
    figures: StagePaths,
    params: ParamsOption = Path("params.yaml"),
) -> None:
    """One PNG per demonstration: 3-D path, attitude, body rates, controls."""
    limits = load_params(params).demos.limits()
    for path in expand(paths):
        observations, meta = read_demo(path, limits)
        title = f"{meta.get('maneuver', path.stem)} on {meta.get('aircraft', '?')} ({meta.get('producer', '?')})"
        typer.echo(str(plot_flight(observations, title, figures["out"] / f"{path.stem}.png")))


def _compatibility_report(files: list[Path], limits: Limits, folder: Path) -> None:
    """``compatibility.md`` and ``<folder of the file>-<stem>_compatibility.png`` under ``folder`` for every file
    whose columns pass their own checks."""
    page, results = compatibility_report(files, limits)
    for name, result in results.items():
        path = Path(name)
        plot_compatibility(result, f"{path}: data-compatibility residuals",
                           folder / f"{path.parent.name}-{path.stem}_compatibility.png")
    with atomic_path(folder / "compatibility.md") as tmp:
        tmp.write_text(page)
    typer.echo(f"wrote {folder / 'compatibility.md'} and {len(results)} residual plots")
