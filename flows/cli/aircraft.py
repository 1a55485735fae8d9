"""The aircraft models from the command line: trim one flight condition, replay a control time series, and the
math kernels a run uses."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import pyarrow as pa
import torch
import typer

from flows.cli.common import SOURCE_NAMES, HOption, JsonOption, ParamsOption, VtOption, print_json
from pilotcore import kernels
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft, replay
from pilotcore.aircraft.trim import trim
from pilotcore.data.io import write_parquet
from pilotcore.data.schema import OBSERVATION_COLUMNS, OBSERVATION_SCHEMA, UNITS
from pilotcore.data.validate import read_control_series
from pilotcore.errors import PilotcoreError
from pilotcore.learn import policy  # noqa: F401  (torch held as the stages hold it, so its kernels are reported)
from pilotcore.stages.project import load_params, source_params

app = typer.Typer()

AircraftOption = Annotated[str, typer.Option(
    "--aircraft", help="source (f16), or for trim also target, updated_target, jsbsim:<model>, fmu:<path>.")]
XcgOption = Annotated[float | None, typer.Option("--xcg", help="CG position, fraction of mean chord.")]
TurnOption = Annotated[float, typer.Option("--turn-rate-rps", help="Coordinated-turn rate, rad/s (0: level).")]
PullUpOption = Annotated[float, typer.Option("--pull-up-rate-rps", help="Wings-level pull-up rate, rad/s.")]

_BLACK_BOX_KEYS = ("throttle", "elevator_deg", "aileron_deg", "rudder_deg", "alpha_rad", "beta_rad", "phi_rad",
                   "theta_rad", "p_rps", "q_rps", "r_rps", "vt_fps", "h_ft")


@app.command("kernels")
def kernels_command(as_json: JsonOption = False) -> None:
    """The math kernels a run of this process uses: portable (the default; the same bytes on any x86-64 CPU with
    AVX2) or native (PILOT_KERNELS=native), the settings, the CPU, torch's kernel level and threads."""
    described = kernels.describe(torch.get_num_threads())
    if as_json:
        print_json(described)
        return
    typer.echo(f"{described['mode']} kernels on {described['cpu']} ({described['cores']} cores): torch "
               f"{described['torch_capability']}, {described['torch_threads']} threads, numpy AVX-512 "
               f"{'on' if described['numpy_avx512'] else 'off'}")
    for name, value in described["env"].items():
        typer.echo(f"  {name}={value}")


def _source_params(aircraft: str, params_path: Path) -> AircraftParams:
    if aircraft not in SOURCE_NAMES:
        raise PilotcoreError(f"--aircraft: unknown aircraft '{aircraft}'; available: {', '.join(SOURCE_NAMES)}")
    return source_params(load_params(params_path))


def _print_fields(payload: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print_json(payload)
    else:
        for key, value in payload.items():
            typer.echo(f"{key:>14}: {value}")


@app.command("trim")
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
    if aircraft not in SOURCE_NAMES:
        _trim_black_box(aircraft, vt_fps, h_ft, params, as_json)
        return
    result = trim(
        _source_params(aircraft, params), vt_fps, h_ft, xcg_cbar=xcg,
        turn_rate_rps=turn_rate_rps, pull_up_rate_rps=pull_up_rate_rps,
    )
    _print_fields(result.as_dict(0), as_json)
    if not result.converged[0]:
        typer.echo(f"error: cannot trim at vt={vt_fps:g} ft/s h={h_ft:g} ft: {result.reasons[0]}", err=True)
        raise typer.Exit(code=1)


def _trim_black_box(aircraft: str, vt_fps: float, h_ft: float, params: Path, as_json: bool) -> None:
    """A JSBSim target trims itself (wings level); we report what its outputs show."""
    obs = make_aircraft(aircraft, load_params(params).fleet).reset_to(vt_fps, h_ft)[0]
    row = dict(zip(OBSERVATION_COLUMNS, obs.tolist(), strict=True))
    _print_fields({"converged": True, "aircraft": aircraft, "residual": None,
                   **{k: row[k] for k in _BLACK_BOX_KEYS}}, as_json)


@app.command("sim")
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
        print_json(summary)
    else:
        typer.echo(f"wrote {summary['rows']} rows to {out}")
