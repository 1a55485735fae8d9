"""``pilot``: the command line of pilotcore. Every command that computes numbers accepts ``--json``.

Errors from bad input are printed as one line (``error: <what and where>``) with exit status 2.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import numpy as np
import pyarrow as pa
import typer

from pilotcore.errors import PilotcoreError

app = typer.Typer(help="pilotcore: pilot models for agile aircraft.", no_args_is_help=True)
bench_app = typer.Typer(help="Benchmarks (ratios against a baseline measured in the same run).")
app.add_typer(bench_app, name="bench")

F = TypeVar("F", bound=Callable[..., Any])

ParamsOption = Annotated[Path, typer.Option("--params", help="params.yaml to read.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
AircraftOption = Annotated[str, typer.Option("--aircraft", help="Aircraft: source or f16.")]
VtOption = Annotated[float, typer.Option("--vt-fps", help="True airspeed of the trim, ft/s.")]
HOption = Annotated[float, typer.Option("--h-ft", help="Altitude of the trim, ft.")]
XcgOption = Annotated[float | None, typer.Option("--xcg", help="CG position, fraction of mean chord.")]
TurnOption = Annotated[float, typer.Option("--turn-rate-rps", help="Coordinated-turn rate, rad/s (0: level).")]
PullUpOption = Annotated[float, typer.Option("--pull-up-rate-rps", help="Wings-level pull-up rate, rad/s.")]

_SOURCE_NAMES = ("source", "f16")


def _friendly_errors(func: F) -> F:
    """Turn a :class:`PilotcoreError` into one line on stderr and exit status 2."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except PilotcoreError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from None

    return wrapper  # type: ignore[return-value]


def _print_json(payload: Any) -> None:
    typer.echo(json.dumps(payload, indent=2, sort_keys=True, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _source_params(aircraft: str, params_path: Path) -> Any:
    from pilotcore.config import load_params, source_params

    if aircraft not in _SOURCE_NAMES:
        raise PilotcoreError(f"--aircraft: unknown aircraft '{aircraft}'; available: {', '.join(_SOURCE_NAMES)}")
    return source_params(load_params(params_path))


@app.command("trim")
@_friendly_errors
def trim_command(
    vt_fps: VtOption,
    h_ft: HOption,
    aircraft: AircraftOption = "source",
    xcg: XcgOption = None,
    turn_rate_rps: TurnOption = 0.0,
    pull_up_rate_rps: PullUpOption = 0.0,
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Trim the aircraft at one flight condition (wings level, coordinated turn or pull-up)."""
    from pilotcore.aircraft.trim import trim

    result = trim(
        _source_params(aircraft, params), vt_fps, h_ft, xcg_cbar=xcg,
        turn_rate_rps=turn_rate_rps, pull_up_rate_rps=pull_up_rate_rps,
    )
    payload = result.as_dict(0)
    if as_json:
        _print_json(payload)
    else:
        for key, value in payload.items():
            typer.echo(f"{key:>14}: {value}")
    if not result.converged[0]:
        typer.echo(f"error: cannot trim at vt={vt_fps:g} ft/s h={h_ft:g} ft: {result.reasons[0]}", err=True)
        raise typer.Exit(code=1)


@app.command("sim")
@_friendly_errors
def sim_command(
    vt_fps: VtOption,
    h_ft: HOption,
    inputs: Annotated[Path, typer.Option("--inputs", help="Control time series (.parquet or .csv): "
                                         "t_s, throttle, elevator_deg, aileron_deg, rudder_deg.")],
    out: Annotated[Path, typer.Option("--out", help="Output Parquet: the 18-column state table.")],
    aircraft: AircraftOption = "source",
    xcg: XcgOption = None,
    turn_rate_rps: TurnOption = 0.0,
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Open-loop replay of a control time series from a trim; writes the state at the input's times."""
    from pilotcore.aircraft.source import SourceAircraft, replay
    from pilotcore.aircraft.trim import trim
    from pilotcore.config import load_params
    from pilotcore.data.io import write_parquet
    from pilotcore.data.schema import OBSERVATION_COLUMNS, OBSERVATION_SCHEMA, UNITS
    from pilotcore.data.validate import read_control_series

    aircraft_params = _source_params(aircraft, params)
    t_s, controls = read_control_series(inputs)
    trims = trim(aircraft_params, vt_fps, h_ft, xcg_cbar=xcg, turn_rate_rps=turn_rate_rps)
    trims.require_all()
    dt_s = load_params(params).sim.dt_s
    states = replay(SourceAircraft(aircraft_params, dt_s), trims, t_s, controls)
    table = pa.Table.from_arrays([pa.array(states[:, i]) for i in range(states.shape[1])],
                                 schema=OBSERVATION_SCHEMA)
    metadata = {
        "producer": "pilot sim",
        "aircraft": aircraft_params.name,
        "aircraft_params_hash": aircraft_params.content_hash(),
        "trim": {"vt_fps": vt_fps, "h_ft": h_ft, "xcg_cbar": xcg, "turn_rate_rps": turn_rate_rps},
        "inputs": str(inputs),
        "dt_s": dt_s,
        "units": UNITS,
    }
    write_parquet(table, out, metadata)
    final = dict(zip(OBSERVATION_COLUMNS, states[-1].tolist(), strict=True))
    summary = {"out": str(out), "rows": int(states.shape[0]), "final": final}
    if as_json:
        _print_json(summary)
    else:
        typer.echo(f"wrote {summary['rows']} rows to {out}")


@app.command("trim-grid")
@_friendly_errors
def trim_grid_command(
    params: ParamsOption = Path("params.yaml"),
    out: Annotated[Path, typer.Option("--out", help="Output Parquet.")] = Path("data/trim/source.parquet"),
    metrics_out: Annotated[Path, typer.Option("--metrics", help="Metrics JSON.")] = Path("metrics/trim.json"),
    as_json: JsonOption = False,
) -> None:
    """Stage ``trim``: trim the source aircraft over the sweep grid of params.yaml."""
    from pilotcore.aircraft import trim_grid
    from pilotcore.config import load_params, source_params

    project = load_params(params)
    summary = trim_grid.write(source_params(project), project.sweep.grid, out, metrics_out)
    if as_json:
        _print_json(summary)
    else:
        typer.echo(f"trimmed {summary['trimmed']} of {summary['points']} grid points -> {out}")
    if summary["trimmed"] < summary["points"]:
        raise typer.Exit(code=1)


@bench_app.command("sim")
@_friendly_errors
def bench_sim_command(
    params: ParamsOption = Path("params.yaml"),
    sizes: Annotated[str | None, typer.Option("--sizes", help="Comma-separated batch sizes.")] = None,
    min_seconds: Annotated[float | None, typer.Option("--min-seconds", help="Seconds per measurement.")] = None,
    as_json: JsonOption = False,
) -> None:
    """Source-model aircraft-steps/s at several batch sizes vs JSBSim's f16 in the same run."""
    from pilotcore.aircraft.bench import bench_sim
    from pilotcore.config import load_params, source_params

    project = load_params(params)
    batch_sizes = project.bench.batch_sizes if sizes is None else tuple(int(s) for s in sizes.split(","))
    seconds = project.bench.min_seconds if min_seconds is None else min_seconds
    result = bench_sim(source_params(project), batch_sizes, seconds)
    if as_json:
        _print_json(result)
        return
    reference = result["jsbsim"][0]["aircraft_steps_per_s"]
    typer.echo(f"{'backend':>10} {'N':>6} {'steps/s':>14} {'x JSBSim':>9} {'peak RSS MB':>12}")
    for row in result["source"]:
        typer.echo(f"{'source':>10} {row['n']:>6} {row['aircraft_steps_per_s']:>14,.0f} "
                   f"{row['aircraft_steps_per_s'] / reference:>9.1f} {row['peak_rss_mb']:>12.0f}")
    for row in result["jsbsim"]:
        typer.echo(f"{'jsbsim:' + row['model']:>10} {row['n']:>6} {row['aircraft_steps_per_s']:>14,.0f} {1.0:>9.1f}")
    typer.echo(f"second process start: {result['process_start']['second_process_s']:.2f} s")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
