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

from flows import quiet_input_error_tracebacks
from pilotcore import kernels
from pilotcore.errors import PilotcoreError
from pilotcore.maneuvers.reference import load_reference, reference_path

app = typer.Typer(help="pilotcore: pilot models for agile aircraft.", no_args_is_help=True)
bench_app = typer.Typer(help="Benchmarks (ratios against a baseline measured in the same run).")
app.add_typer(bench_app, name="bench")
demos_app = typer.Typer(help="Pilot demonstrations: record with the synthetic pilot, validate your own.")
app.add_typer(demos_app, name="demos")

F = TypeVar("F", bound=Callable[..., Any])

ParamsOption = Annotated[Path, typer.Option("--params", help="params.yaml to read.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
TlModelsOption = Annotated[Path, typer.Option("--tl-models", help="The tl stage's policies.")]
ReferencesOption = Annotated[Path, typer.Option("--references", help="Folder of references.")]
AircraftOption = Annotated[str, typer.Option(
    "--aircraft", help="source (f16), or for trim also target, updated_target, jsbsim:<model>.")]
VtOption = Annotated[float, typer.Option("--vt-fps", help="True airspeed of the trim, ft/s.")]
HOption = Annotated[float, typer.Option("--h-ft", help="Altitude of the trim, ft.")]
XcgOption = Annotated[float | None, typer.Option("--xcg", help="CG position, fraction of mean chord.")]
TurnOption = Annotated[float, typer.Option("--turn-rate-rps", help="Coordinated-turn rate, rad/s (0: level).")]
PullUpOption = Annotated[float, typer.Option("--pull-up-rate-rps", help="Wings-level pull-up rate, rad/s.")]

_SOURCE_NAMES = ("source", "f16")


def _friendly_errors(func: F) -> F:
    """Turn a :class:`PilotcoreError` into one line on stderr and exit status 2, an ``OSError`` (disk full,
    unwritable folder) into one line naming the file and exit status 3."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except PilotcoreError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from None
        except OSError as exc:  # disk full, file too large, unwritable or missing folder: the machine, not a bug
            where = exc.filename or "an output file"
            typer.echo(f"error: cannot write or read {where}: {exc.strerror or exc}", err=True)
            raise typer.Exit(code=3) from None

    return wrapper  # type: ignore[return-value]


@app.callback()
def _check_kernels() -> None:
    """A mistyped PILOT_KERNELS stops every command in one line before anything runs."""
    try:
        kernels.mode()
    except PilotcoreError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None


@app.command("kernels")
@_friendly_errors
def kernels_command(as_json: JsonOption = False) -> None:
    """The math kernels a run of this process uses: portable (the default; the same bytes on any x86-64 CPU with
    AVX2) or native (PILOT_KERNELS=native), the settings, the CPU, torch's kernel level and threads."""
    import numpy  # noqa: F401  (loaded, so its dispatch is reported)
    import torch

    from pilotcore.learn import policy  # noqa: F401  (torch held as the stages hold it)

    described = kernels.describe(torch.get_num_threads())
    if as_json:
        _print_json(described)
        return
    typer.echo(f"{described['mode']} kernels on {described['cpu']} ({described['cores']} cores): torch "
               f"{described['torch_capability']}, {described['torch_threads']} threads, numpy AVX-512 "
               f"{'on' if described['numpy_avx512'] else 'off'}")
    for name, value in described["env"].items():
        typer.echo(f"  {name}={value}")


def _require_policies(option: str, folder: Path, maneuvers: tuple[str, ...], stage: str) -> None:
    """Refuse a stage whose input policies are missing before any flow starts."""
    for maneuver in maneuvers:
        if not (folder / maneuver / "card.json").exists():
            raise PilotcoreError(f"{option}: no {maneuver} policy in {folder} (run the {stage} stage first)")


def _print_json(payload: Any) -> None:
    typer.echo(json.dumps(payload, indent=2, sort_keys=True, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _source_params(aircraft: str, params_path: Path) -> Any:
    from pilotcore.stages.project import load_params, source_params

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

    if aircraft not in _SOURCE_NAMES:
        _trim_black_box(aircraft, vt_fps, h_ft, params, as_json)
        return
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


def _trim_black_box(aircraft: str, vt_fps: float, h_ft: float, params: Path, as_json: bool) -> None:
    """A JSBSim target trims itself (wings level); we report what its outputs show."""
    from pilotcore.aircraft.factory import make_aircraft
    from pilotcore.data.schema import OBSERVATION_COLUMNS
    from pilotcore.stages.project import load_params

    obs = make_aircraft(aircraft, load_params(params).fleet).reset_to(vt_fps, h_ft)[0]
    row = dict(zip(OBSERVATION_COLUMNS, obs.tolist(), strict=True))
    keys = ("throttle", "elevator_deg", "aileron_deg", "rudder_deg", "alpha_rad", "beta_rad", "phi_rad",
            "theta_rad", "p_rps", "q_rps", "r_rps", "vt_fps", "h_ft")
    payload: dict[str, Any] = {"converged": True, "aircraft": aircraft, "residual": None,
                               **{k: row[k] for k in keys}}
    if as_json:
        _print_json(payload)
    else:
        for key, value in payload.items():
            typer.echo(f"{key:>14}: {value}")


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
    from pilotcore.data.io import write_parquet
    from pilotcore.data.schema import OBSERVATION_COLUMNS, OBSERVATION_SCHEMA, UNITS
    from pilotcore.data.validate import read_control_series
    from pilotcore.stages.project import load_params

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
    from pilotcore.stages import trim as trim_stage
    from pilotcore.stages.project import load_params, source_params

    project = load_params(params)
    summary = trim_stage.write(source_params(project), project.sweep.grid, out, metrics_out)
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
    from pilotcore.bench.sim import bench_sim
    from pilotcore.stages.project import load_params, source_params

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
    for row in result["jsbsim_interface"]:
        typer.echo(f"{'target':>10} {row['n']:>6} {row['aircraft_steps_per_s']:>14,.0f} "
                   f"{row['aircraft_steps_per_s'] / reference:>9.2f}   (JSBSim through JSBSimAircraft)")
    typer.echo(f"second process start: {result['process_start']['second_process_s']:.2f} s")


def main() -> None:
    app()




def _limits(project: Any) -> Any:
    from pilotcore.data.demos import Limits

    return Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples)


@demos_app.command("record")
@_friendly_errors
def demos_record_command(
    maneuver: Annotated[str, typer.Option("--maneuver", help="split_s or chandelle.")],
    vt_fps: VtOption,
    h_ft: HOption,
    out: Annotated[Path, typer.Option("--out", help="Output Parquet.")],
    aircraft: Annotated[str, typer.Option("--aircraft", help="source, target, updated_target, jsbsim:<model>.")]
    = "target",
    seed: Annotated[int, typer.Option("--seed", help="Seed of the pilot's tremor.")] = 0,
    allow_incomplete: Annotated[bool, typer.Option("--allow-incomplete", help="Write even if not completed.")]
    = False,
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Fly one maneuver with the synthetic pilot and write it as a demonstration."""
    from pilotcore.aircraft.factory import make_aircraft
    from pilotcore.control.recording import record, write_recorded
    from pilotcore.stages.project import load_params

    project = load_params(params)
    flight, meta = record(make_aircraft(aircraft, project.fleet), maneuver, vt_fps, h_ft, project.demos.pilot, seed,
                          project.demos.sample_dt_s)
    write_recorded(flight, meta, out, _limits(project), allow_incomplete)
    summary = {"out": str(out), "rows": int(flight.table.shape[0]), "completed": meta["completed"],
               "assessment": meta["assessment"], "phases": meta["phases"]}
    if as_json:
        _print_json(summary)
    else:
        typer.echo(f"{maneuver} on {aircraft} at {vt_fps:g} ft/s {h_ft:g} ft: "
                   f"{'completed' if meta['completed'] else 'NOT completed'}, {summary['rows']} samples -> {out}")


@demos_app.command("record-set")
@_friendly_errors
def demos_record_set_command(
    out_dir: Annotated[Path | None, typer.Option(
        "--out", help="Folder of the demonstration set (default: demos.folder).")] = None,
    params: ParamsOption = Path("params.yaml"),
    profile: Annotated[Path | None, typer.Option(
        "--profile", help="A profile on top of params.yaml (params-t38.yaml: the T-38's set).")] = None,
) -> None:
    """Record the whole demonstration set of params.yaml (every maneuver at every demo trim)."""
    from pilotcore.aircraft.factory import make_aircraft
    from pilotcore.control.recording import record, write_recorded
    from pilotcore.maneuvers.reference import demo_name
    from pilotcore.stages.project import load_params

    project = load_params(params, profile)
    demos = project.demos
    out_dir = out_dir or Path(demos.folder)
    for i, maneuver in enumerate(demos.maneuvers):
        for j, (vt, h) in enumerate(demos.trims()):
            flight, meta = record(make_aircraft(demos.aircraft, project.fleet), maneuver, vt, h, demos.pilot,
                                  demos.seed + 100 * i + j, demos.sample_dt_s)
            path = write_recorded(flight, meta, out_dir / f"{demo_name(maneuver, vt, h)}.parquet", _limits(project))
            typer.echo(f"{path}: {flight.table.shape[0]} samples, heading change "
                       f"{flight.assessment.heading_change_deg:.0f} deg, altitude change "
                       f"{flight.assessment.altitude_change_ft:+.0f} ft")


def _expand(paths: list[Path]) -> list[Path]:
    out: list[Path] = []
    for path in paths:
        out += sorted([*path.glob("**/*.parquet"), *path.glob("**/*.csv")]) if path.is_dir() else [path]
    return out


@demos_app.command("validate")
@_friendly_errors
def demos_validate_command(
    paths: Annotated[list[Path], typer.Argument(help="Demonstration files or folders (.parquet, .csv).")],
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Check demonstrations against the schema; one line per problem (file, column, row); exit 1 if any."""
    from pilotcore.data.demos import validate
    from pilotcore.stages.project import load_params

    limits = _limits(load_params(params))
    files = _expand(paths)
    report = {str(f): validate(f, limits) for f in files}
    problems = [line for lines in report.values() for line in lines]
    if as_json:
        _print_json({"files": len(files), "valid": sum(not v for v in report.values()), "problems": problems})
    else:
        for line in problems:
            typer.echo(line, err=True)
        typer.echo(f"{len(files) - sum(bool(v) for v in report.values())} of {len(files)} files valid")
    if problems or not files:
        raise typer.Exit(code=1)


@app.command("references")
@_friendly_errors
def references_command(
    demos: Annotated[Path, typer.Option("--demos", help="Folder of demonstrations.")] = Path("datasets/demos"),
    out_dir: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("data/references"),
    params: ParamsOption = Path("params.yaml"),
) -> None:
    """Stage ``references``: the P, Q, R and throttle references of every demonstration."""
    from pilotcore.maneuvers.reference import write_references
    from pilotcore.stages.project import load_params

    project = load_params(params)
    written = write_references(_expand([demos]), out_dir, project.references, _limits(project))
    typer.echo(f"wrote {len(written)} references to {out_dir}")


@demos_app.command("plot")
@_friendly_errors
def demos_plot_command(
    paths: Annotated[list[Path], typer.Argument(help="Demonstration files or folders.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Folder of the PNG figures.")] = Path("reports/demos"),
    params: ParamsOption = Path("params.yaml"),
) -> None:
    """One PNG per demonstration: 3-D path, attitude, body rates, controls."""
    from pilotcore.data.demos import read_demo
    from pilotcore.evaluate.figures import plot_flight
    from pilotcore.stages.project import load_params

    limits = _limits(load_params(params))
    for path in _expand(paths):
        observations, meta = read_demo(path, limits)
        title = f"{meta.get('maneuver', path.stem)} on {meta.get('aircraft', '?')} ({meta.get('producer', '?')})"
        typer.echo(str(plot_flight(observations, title, out_dir / f"{path.stem}.png")))


@app.command("sweep")
@_friendly_errors
def sweep_command(
    params: ParamsOption = Path("params.yaml"),
    references: ReferencesOption = Path("data/references"),
    out_dir: Annotated[Path, typer.Option("--out", help="Parquet lake.")] = Path("data/sweep"),
    metrics_out: Annotated[Path, typer.Option("--metrics", help="Metrics JSON.")] = Path("metrics/sweep.json"),
    report: Annotated[Path, typer.Option("--report", help="Markdown table.")] = Path("reports/sweep.md"),
    recording: Annotated[Path, typer.Option("--recording", help="Rerun recording.")] = Path("recordings/sweep.rrd"),
    as_json: JsonOption = False,
) -> None:
    """Stage ``sweep``: the NDI expert replicates every demo over the trim grid (a Prefect flow)."""
    from flows.sweep import run

    quiet_input_error_tracebacks()  # after Prefect's import set up logging

    metrics = run(params, references, out_dir, metrics_out, report, recording)
    if as_json:
        _print_json(metrics)
        return
    for maneuver, m in metrics.items():
        typer.echo(f"{maneuver}: {m['completed']}/{m['trims']} trims completed, {m['samples']} samples, "
                   f"PQR-MSE median {m['pqr_mse_median']:.2e} max {m['pqr_mse_max']:.2e} rad^2/s^2")


def _values(text: str, name: str) -> list[float]:
    """``750`` or an inclusive range ``600:900:50``."""
    try:
        parts = [float(x) for x in text.split(":")]
    except ValueError:
        raise PilotcoreError(f"{name}: expected a number or start:stop:step, got '{text}'") from None
    if len(parts) == 1:
        return parts
    if len(parts) != 3 or parts[2] <= 0 or parts[1] < parts[0]:
        raise PilotcoreError(f"{name}: a range is start:stop:step with step > 0 and stop >= start, got '{text}'")
    return [float(v) for v in np.arange(parts[0], parts[1] + 1e-9, parts[2])]


@app.command("eval")
@_friendly_errors
def eval_command(
    maneuver: Annotated[str, typer.Option("--maneuver", help="split_s or chandelle.")],
    vt_fps: Annotated[str, typer.Option("--vt-fps", help="Trim airspeed ft/s, or a grid start:stop:step.")],
    h_ft: Annotated[str, typer.Option("--h-ft", help="Trim altitude ft, or a grid start:stop:step.")],
    policy: Annotated[str, typer.Option("--policy", help="ndi (the expert, source only) or a model directory.")]
    = "ndi",
    aircraft: Annotated[str, typer.Option("--aircraft", help="source, target, updated_target, jsbsim:<model>.")]
    = "source",
    perturb: Annotated[bool, typer.Option("--perturb", help="Start from a seeded perturbed state.")] = False,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the perturbation.")] = 0,
    references: ReferencesOption = Path("data/references"),
    recordings: Annotated[Path, typer.Option("--recordings", help="Folder of recordings.")] = Path("recordings/eval"),
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Fly a policy along a maneuver's reference from one trim or a grid; the paper's P/Q/R MSE, completion."""
    from pilotcore import maneuvers
    from pilotcore.aircraft.factory import make_aircraft
    from pilotcore.data.io import rollout_id
    from pilotcore.evaluate.rollout import NDIPolicy, eval_record, fly_reference
    from pilotcore.maneuvers.reference import load_reference, reference_path
    from pilotcore.record import write_recording
    from pilotcore.stages.project import load_params

    project = load_params(params)
    make_aircraft(aircraft, project.fleet)  # an unknown name is refused before anything else
    if policy == "ndi":
        if aircraft not in _SOURCE_NAMES:
            raise PilotcoreError(f"--aircraft: the NDI expert reads the source model's state; "
                                 f"'{aircraft}' is a black box")
        controller: Any = NDIPolicy(project.ndi)
    maneuver_def = maneuvers.get(maneuver)
    if policy != "ndi":
        card_path = Path(policy) / "card.json"
        trained_for = json.loads(card_path.read_text()).get("maneuver") if card_path.exists() else None
        if trained_for not in (None, maneuver):
            raise PilotcoreError(f"--policy: {policy} was trained for {trained_for}, not {maneuver}")
    path_of_reference = reference_path(references, project.sweep.demo_trim, maneuver)
    if not path_of_reference.exists():
        raise PilotcoreError(f"--references: no {path_of_reference.name} in {references} (run the references stage)")
    reference = load_reference(path_of_reference)
    if policy != "ndi":
        from pilotcore.learn.load import load_policy

        controller, _ = load_policy(Path(policy), reference, project.evaluate.sample_dt_s)
    points = [(v, h) for h in _values(h_ft, "--h-ft") for v in _values(vt_fps, "--vt-fps")]
    plane = make_aircraft(aircraft, project.fleet)
    plane.reset_to([p[0] for p in points], [p[1] for p in points])
    if perturb:
        from pilotcore.evaluate.perturb import perturb_start

        perturb_start(plane, seed)
    rollouts = fly_reference(plane, controller, reference, maneuver_def, project.evaluate,
                             [rollout_id(maneuver, v, h) for v, h in points])
    label = "ndi" if policy == "ndi" else Path(policy).name
    tag = f"-perturbed{seed}" if perturb else ""
    path = recordings / (f"{label}-{aircraft}-{rollouts[0].rollout_id}{tag}.rrd" if len(points) == 1
                         else f"{label}-{aircraft}-{maneuver}-grid{tag}.rrd")
    write_recording(path, "eval", [(r.rollout_id, r.table, f"policy {policy} on {aircraft}") for r in rollouts])
    results = [eval_record(r, maneuver, aircraft, policy, str(path)) for r in rollouts]
    if as_json:
        _print_json(results[0] if len(results) == 1 else results)
        return
    typer.echo(f"{'vt_fps':>7} {'h_ft':>7} {'p_mse':>9} {'q_mse':>9} {'r_mse':>9} {'pqr_mse':>9} completed")
    for r in results:
        typer.echo(f"{r['vt_fps']:>7g} {r['h_ft']:>7g} {r['p_mse']:>9.2e} {r['q_mse']:>9.2e} {r['r_mse']:>9.2e} "
                   f"{r['pqr_mse']:>9.2e} {'yes' if r['completed'] else 'no: ' + (r['terminated_reason'] or '')}")
    typer.echo(f"recording: {path}")


@bench_app.command("tl")
@_friendly_errors
def bench_tl_command(
    source_model: Annotated[Path, typer.Option("--source-model", help="A source policy directory.")]
    = Path("models/cdagger/chandelle"),
    demo: Annotated[Path, typer.Option("--demo", help="The target demonstration.")]
    = Path("datasets/demos/chandelle_vt750_h15000.parquet"),
    epochs: Annotated[int, typer.Option("--epochs", help="Epochs timed per variant.")] = 100,
    as_json: JsonOption = False,
) -> None:
    """Transfer-learning fine-tuning: cached frozen layers vs the plain forward pass, in this process."""
    from pilotcore.bench.tl import bench

    if epochs < 1:
        raise PilotcoreError(f"--epochs: must be >= 1, got {epochs}")
    rows = bench(source_model, demo, epochs)
    if as_json:
        _print_json(rows)
        return
    for name in ("plain", "cached"):
        r = rows[name]
        typer.echo(f"{name:>7}: {r['epochs_per_s']:8.1f} epochs/s   2,000 epochs in {r['paper_2000_epochs_s']:7.1f} s")
    typer.echo(f"speedup cached vs plain: {rows['speedup_cached_vs_plain']:.1f}x   "
               f"peak RSS {rows['peak_rss_mb']:.0f} MB")


@bench_app.command("adapt")
@_friendly_errors
def bench_adapt_command(
    params: ParamsOption = Path("params.yaml"),
    maneuver: Annotated[str, typer.Option("--maneuver", help="split_s or chandelle.")] = "split_s",
    tl_models: TlModelsOption = Path("models/tl"),
    references: ReferencesOption = Path("data/references"),
    timesteps: Annotated[int, typer.Option("--timesteps", help="Environment steps per row.")] = 20000,
    paper_size_base: Annotated[bool, typer.Option(
        "--paper-size-base", help="Time with an untrained base policy of the paper's size (the paper profile's "
        "cost per call); its tracking numbers mean nothing.")] = False,
    only: Annotated[int | None, typer.Option("--only", help="Run the first row and this row only.")] = None,
    as_json: JsonOption = False,
) -> None:
    """Residual TD3's levers side by side, from the paper's single-environment TD3 to params.yaml's, each at the
    same number of environment steps: steps/s and what the kept actor flies."""
    from pilotcore import maneuvers
    from pilotcore.bench.adapt import bench
    from pilotcore.stages.project import load_params

    if timesteps < 1:
        raise PilotcoreError(f"--timesteps: must be >= 1, got {timesteps}")
    project = load_params(params)
    maneuvers.get(maneuver)
    _require_policies("--tl-models", tl_models, (maneuver,), "tl")
    result = bench(project, maneuver, tl_models, references, timesteps, paper_size_base, only)
    if as_json:
        _print_json(result)
        return
    tl = result["tl_alone"]
    typer.echo(f"{maneuver} on {result['aircraft']} (deviation {result['deviation']:.3f}, C_RL {result['c_rl']:.3g}); "
               f"TL alone: PQR-MSE {tl['pqr_mse']:.3e}, {'completed' if tl['completed'] else 'not completed'}")
    typer.echo(f"{'lever':<46} {'steps/s':>8} {'x':>5} {'kept':>6} {'PQR-MSE':>9} completed")
    for r in result["rows"]:
        typer.echo(f"{r['lever']:<46} {r['steps_per_s']:>8.0f} {r['speedup_vs_single_env']:>5.1f} "
                   f"{r['kept_actor_of_step']:>6} {r['pqr_mse']:>9.3e} {'yes' if r['completed'] else 'no'}")
    typer.echo(f"peak RSS {result['peak_rss_mb']:.0f} MB")


@bench_app.command("sweep")
@_friendly_errors
def bench_sweep_command(
    params: ParamsOption = Path("params.yaml"),
    references: ReferencesOption = Path("data/references"),
    report: Annotated[Path | None, typer.Option("--report", help="Also write the PQR-MSE grid table here.")] = None,
    as_json: JsonOption = False,
) -> None:
    """The paper-grid NDI sweep (vt 600..900 step 50 x 8 altitudes 10,000..20,000 ft, both maneuvers), timed."""
    import dataclasses
    import time

    import numpy as np

    from pilotcore.stages import sweep
    from pilotcore.stages.project import GridConfig, load_params

    project = load_params(params)
    grid = GridConfig(vt_fps=tuple(np.arange(600.0, 901.0, 50.0)), h_ft=tuple(np.linspace(10000.0, 20000.0, 8)))
    project = dataclasses.replace(project, sweep=dataclasses.replace(project.sweep, grid=grid, chunks=1))
    rows: list[dict[str, Any]] = []
    flown: dict[str, Any] = {}
    for chunk in sweep.chunks(project):
        reference = load_reference(reference_path(references, project.sweep.demo_trim, chunk.maneuver))
        start = time.perf_counter()
        rollouts = sweep.run_chunk(project, chunk, reference)
        wall = time.perf_counter() - start
        flown[chunk.maneuver] = rollouts
        simulated = sum(r.duration_s for r in rollouts)
        rows.append({"maneuver": chunk.maneuver, "trims": len(rollouts),
                     "completed": sum(r.completed for r in rollouts),
                     "samples": sum(len(r.table) for r in rollouts), "wall_s": wall,
                     "simulated_aircraft_s_per_wall_s": simulated / wall})
    result = {"sweep": rows, "total_wall_s": sum(r["wall_s"] for r in rows)}
    if report is not None:
        from pilotcore.data.io import atomic_path

        with atomic_path(report) as tmp:
            tmp.write_text(sweep.report_markdown(flown).replace("over the trim grid", "over the paper's grid"))
    if as_json:
        _print_json(result)
        return
    for r in rows:
        typer.echo(f"{r['maneuver']:>10}: {r['completed']}/{r['trims']} completed, {r['samples']} samples, "
                   f"{r['wall_s']:.1f} s wall, {r['simulated_aircraft_s_per_wall_s']:.0f}x real time")
    typer.echo(f"total {result['total_wall_s']:.1f} s")


@app.command("bc")
@_friendly_errors
def bc_command(
    params: ParamsOption = Path("params.yaml"),
    lake: Annotated[Path, typer.Option("--lake", help="The sweep's Parquet lake.")] = Path("data/sweep"),
    references: ReferencesOption = Path("data/references"),
    models: Annotated[Path, typer.Option("--models", help="Model directories go here.")] = Path("models/bc"),
    metrics_out: Annotated[Path, typer.Option("--metrics", help="Metrics JSON.")] = Path("metrics/bc.json"),
    recording: Annotated[Path, typer.Option("--recording", help="Rerun recording.")] = Path("recordings/bc.rrd"),
    reports: Annotated[Path, typer.Option("--reports", help="Folder of the figures.")] = Path("reports/bc"),
    as_json: JsonOption = False,
) -> None:
    """Stage ``bc``: behaviour cloning, one policy per maneuver (a Prefect flow), evaluated beside the NDI."""
    from flows.bc import bc_flow
    from pilotcore.stages.project import load_params

    quiet_input_error_tracebacks()  # after Prefect's import set up logging

    load_params(params)  # the whole file is checked before a flow (and a Prefect server) starts
    metrics = bc_flow(params, lake, references, models, metrics_out, recording, reports)
    if as_json:
        _print_json(metrics)
        return
    for maneuver, m in metrics.items():
        outcome = "completed" if m["bc"]["completed"] else "not completed"
        typer.echo(f"{maneuver}: BC PQR-MSE {m['bc']['pqr_mse']:.4f} ({outcome}), "
                   f"NDI {m['ndi']['pqr_mse']:.2e}; envelope completion {m['bc']['completion_rate']:.0%}")


@bench_app.command("bc")
@_friendly_errors
def bench_bc_command(
    seconds: Annotated[float, typer.Option("--seconds", help="Seconds per measurement.")] = 5.0,
    quick: Annotated[bool, typer.Option("--quick", help="The quick profile's small network instead.")] = False,
    batch_sizes: Annotated[str, typer.Option(
        "--batch-sizes", help="Comma-separated batch sizes for the training-loop rows.")] = "64,256",
    fit_windows: Annotated[int, typer.Option("--fit-windows", help="Windows of the training-loop epoch.")] = 2048,
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Training windows/s (float32 vs bfloat16 autocast; the training loop per batch size), paper epoch time,
    inference for 56 aircraft; on params.yaml's ``bc.threads`` torch threads, as the pipeline trains."""
    from pilotcore.bench.bc import bench
    from pilotcore.learn.policy import PolicyArchitecture
    from pilotcore.stages.project import load_params

    try:
        sizes = tuple(int(b) for b in batch_sizes.split(","))
    except ValueError:
        raise PilotcoreError(f"--batch-sizes: expected comma-separated integers, got '{batch_sizes}'") from None
    if not sizes or min(sizes) < 1 or fit_windows < max(sizes):
        raise PilotcoreError(f"--batch-sizes/--fit-windows: need sizes >= 1 and at most {fit_windows} windows")
    project = load_params(params)
    arch = project.bc.architecture if quick else PolicyArchitecture()
    result = bench(arch, seconds, threads=project.bc.threads, batch_sizes=sizes, fit_windows=fit_windows)
    if as_json:
        _print_json(result)
        return
    typer.echo(f"parameters: {result['parameters']['total']:,}")
    typer.echo(f"kernels: {result['kernels']['mode']} ({result['kernels']['cpu']})")
    for name in ("float32", "bfloat16_autocast"):
        row = result[name]
        typer.echo(f"{name:>18}: " + (f"{row['train_windows_per_s']:,.0f} windows/s, paper epoch "
                                      f"{row['paper_epoch_s']:.0f} s" if row else "native kernels only"))
    typer.echo(f"training loop (fit), one epoch of {fit_windows} windows:")
    for name, row in result["fit"].items():
        typer.echo(f"{name:>18}: {row['windows_per_s']:,.0f} windows/s, {row['vs_float32_batch64']:.2f}x float32 "
                   "batch 64")
    inference = result["inference_56_aircraft"]
    typer.echo(f"inference, 56 aircraft: {inference['policy_calls_per_s']:,.0f} calls/s; "
               f"peak RSS {result['peak_rss_mb']:.0f} MB")


@bench_app.command("cdagger")
@_friendly_errors
def bench_cdagger_command(
    profile: Annotated[Path | None, typer.Option("--profile", help="A profile overlay (params-paper.yaml): its "
                                                 "grid, policy and C-DAgger budget.")] = None,
    maneuver: Annotated[str, typer.Option("--maneuver", help="The maneuver flown.")] = "chandelle",
    flight_s: Annotated[float, typer.Option("--flight-seconds", help="Seconds of the reference flown per "
                                            "rollout measurement (scaled to the whole maneuver).")] = 3.0,
    train_windows: Annotated[int, typer.Option("--train-windows", help="Windows of the timed training epoch "
                                               "(0: the profile's per-iteration count).")] = 0,
    references: ReferencesOption = Path("data/references"),
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Where one C-DAgger iteration's time goes (gain search, evaluation, retraining) on one thread, with the
    earlier paper budget (3 epochs on 8,000 windows) and the profile's; bfloat16 inference beside float32."""
    from pilotcore import maneuvers
    from pilotcore.bench.cdagger import bench
    from pilotcore.stages.project import load_params

    if profile is not None and not profile.is_file():
        raise PilotcoreError(f"--profile: {profile}: no such profile file")
    if flight_s <= 0.1:
        raise PilotcoreError(f"--flight-seconds: must be more than 0.1, got {flight_s:g}")
    if train_windows < 0:
        raise PilotcoreError(f"--train-windows: must be 0 or more, got {train_windows}")
    project = load_params(params, profile)
    result = bench(project, maneuvers.get(maneuver), references, flight_s, train_windows)
    if as_json:
        _print_json(result)
        return
    count = result["aircraft"]
    typer.echo(f"{maneuver} ({result['duration_s']:.1f} s, {result['flown_s']:.1f} s flown per measurement), "
               f"one thread; aircraft: gain search {count['gain_search']}, evaluation {count['evaluation']} + "
               f"{count['perturbed']}")
    typer.echo(f"kernels: {result['kernels']['mode']} ({result['kernels']['cpu']})")
    for name in ("float32", "bfloat16"):
        row = result[name]
        typer.echo(f"{name:>9} inference: " + (f"gain search {row['gain_search_s']:.0f} s, evaluation "
                                               f"{row['evaluation_s']:.0f} s" if row else "native kernels only"))
    if result["bfloat16_rollout_speedup"] is not None:
        typer.echo(f"bfloat16 rollouts {result['bfloat16_rollout_speedup']:.2f}x float32 (largest command "
                   f"difference {result['bfloat16_max_command_difference']:.2g})")
    typer.echo(f"training {result['training']['windows_per_s']:.0f} windows/s")
    for name in ("before", "after"):
        row = result[name]
        typer.echo(f"{name:>6}: {row['epochs_per_iteration']} epochs x {row['max_train_windows']} windows, epoch "
                   f"{row['epoch_s']:.0f} s, training {row['training_s']:.0f} s, iteration {row['iteration_s']:.0f} s "
                   f"(training {row['training_share']:.0%})")
    typer.echo(f"after / before: training {result['after_vs_before_training']:.2f}x, iteration "
               f"{result['after_vs_before_iteration']:.2f}x")


@app.command("cdagger")
@_friendly_errors
def cdagger_command(
    params: ParamsOption = Path("params.yaml"),
    bc_models: Annotated[Path, typer.Option("--bc-models", help="The bc stage's models.")] = Path("models/bc"),
    lake: Annotated[Path, typer.Option("--lake", help="The sweep's Parquet lake.")] = Path("data/sweep"),
    references: ReferencesOption = Path("data/references"),
    data: Annotated[Path, typer.Option("--data", help="Aggregated data per iteration.")] = Path("data/cdagger"),
    models: Annotated[Path, typer.Option("--models", help="Models per iteration.")] = Path("models/cdagger"),
    metrics_out: Annotated[Path, typer.Option("--metrics", help="Metrics JSON.")] = Path("metrics/cdagger.json"),
    method: Annotated[str, typer.Option(
        "--method", help="cdagger (Algorithm 1) or dagger (the baseline).")] = "cdagger",
    recordings: Annotated[Path | None, typer.Option(
        "--recordings", help="Folder for one Rerun file per iteration and maneuver.")] = Path("recordings/cdagger"),
    reports: Annotated[Path | None, typer.Option(
        "--reports", help="Folder for the table and envelope maps.")] = Path("reports/cdagger"),
    as_json: JsonOption = False,
) -> None:
    """Stage ``cdagger`` (or ``dagger``): (Confidence-)DAgger iterations per maneuver, resumable."""
    from pilotcore.learn.cdagger import METHODS

    if method not in METHODS:
        raise PilotcoreError(f"--method: unknown '{method}'; known: {', '.join(METHODS)}")
    from flows.cdagger import cdagger_flow
    from pilotcore.stages.project import load_params

    quiet_input_error_tracebacks()  # after Prefect's import set up logging

    load_params(params)  # the whole file is checked before a flow (and a Prefect server) starts
    summary = cdagger_flow(params, bc_models, lake, references, data, models, metrics_out, method, recordings, reports)
    if as_json:
        _print_json(summary)
        return
    for maneuver, rows in summary.items():
        cells = ", ".join(f"{name} {row['pqr_mse']:.4f}" for name, row in rows.items())
        typer.echo(f"{maneuver}: PQR-MSE at 750/15,000: {cells}")


@app.command("tl")
@_friendly_errors
def tl_command(
    params: ParamsOption = Path("params.yaml"),
    source_models: Annotated[Path | None, typer.Option(
        "--source-models", help="Source policies (default: models/<tl.source_stage>).")] = None,
    demos: Annotated[Path, typer.Option("--demos", help="Target demonstrations.")] = Path("datasets/demos"),
    references: ReferencesOption = Path("data/references"),
    models: Annotated[Path, typer.Option(
        "--models", help="Writes <models>/tl and <models>/tl_scratch.")] = Path("models"),
    metrics_out: Annotated[Path, typer.Option("--metrics", help="Metrics JSON.")] = Path("metrics/tl.json"),
    recording: Annotated[Path, typer.Option(
        "--recording", help="Rerun file of every flight.")] = Path("recordings/tl.rrd"),
    reports: Annotated[Path, typer.Option("--reports", help="Folder for the table and figures.")] = Path("reports/tl"),
    as_json: JsonOption = False,
) -> None:
    """Stage ``tl``: freeze the LSTMs, fine-tune on ONE target demo; zero-shot, scratch and heavier-target checks."""
    from pilotcore.stages.project import load_params

    project = load_params(params)
    source = source_models or Path("models") / project.tl.source_stage
    _require_policies("--source-models", source, project.sweep.maneuvers, project.tl.source_stage)
    from flows.tl import tl_flow

    quiet_input_error_tracebacks()  # after Prefect's import set up logging

    result = tl_flow(params, source, demos, references, models, metrics_out, recording, reports)
    if as_json:
        _print_json(result)
        return
    for maneuver, rows in result.items():
        cells = ", ".join(f"{name} {rows[name]['pqr_mse']:.4f}{'' if rows[name]['completed'] else ' (not completed)'}"
                          for name in ("zero_shot", "scratch", "tl"))
        typer.echo(f"{maneuver}: PQR-MSE on the target at 750/15,000: {cells}")


@app.command("adapt")
@_friendly_errors
def adapt_command(
    params: ParamsOption = Path("params.yaml"),
    tl_models: TlModelsOption = Path("models/tl"),
    references: ReferencesOption = Path("data/references"),
    models: Annotated[Path, typer.Option(
        "--models", help="Writes <models>/adapt and <models>/adapt_scratch.")] = Path("models"),
    metrics_out: Annotated[Path, typer.Option("--metrics", help="Metrics JSON.")] = Path("metrics/adapt.json"),
    recording: Annotated[Path, typer.Option(
        "--recording", help="Rerun file of every flight (and <name>_training.rrd of the curves).")]
    = Path("recordings/adapt.rrd"),
    reports: Annotated[Path, typer.Option(
        "--reports", help="Folder for the table and figures.")] = Path("reports/adapt"),
    plots: Annotated[Path, typer.Option("--plots", help="Folder of DVC plot files.")] = Path("plots/adapt"),
    as_json: JsonOption = False,
) -> None:
    """Stage ``adapt``: residual TD3 on the updated target on top of the TL policy; baselines beside it."""
    from pilotcore.stages.project import load_params

    project = load_params(params)
    _require_policies("--tl-models", tl_models, project.sweep.maneuvers, "tl")
    from flows.adapt import adapt_flow

    quiet_input_error_tracebacks()  # after Prefect's import set up logging

    result = adapt_flow(params, tl_models, references, models, metrics_out, recording, reports, plots)
    if as_json:
        _print_json(result)
        return
    for maneuver, rows in result.items():
        cells = ", ".join(f"{name} {rows[name]['pqr_mse']:.4f}{'' if rows[name]['completed'] else ' (not completed)'}"
                          for name in ("tl_nominal_target", "tl", "tl_td3", "ndi_source_model", "td3_scratch"))
        typer.echo(f"{maneuver}: PQR-MSE at 750/15,000: {cells}")


@app.command("change-sweep")
@_friendly_errors
def change_sweep_command(
    params: ParamsOption = Path("params.yaml"),
    tl_models: TlModelsOption = Path("models/tl"),
    references: ReferencesOption = Path("data/references"),
    sizes: Annotated[str, typer.Option(
        "--sizes", help="Comma-separated sizes of the change (0: the target, 1: adapt.aircraft).")]
    = "0,0.25,0.5,0.75,1,1.25,1.5",
    as_json: JsonOption = False,
) -> None:
    """TL flown on the aircraft along the design change from the target to the updated target: where it stops
    completing each maneuver, with the measured deviation of the dynamics."""
    from pilotcore.stages.adapt import tl_change_sweep
    from pilotcore.stages.project import load_params

    try:
        steps = tuple(float(x) for x in sizes.split(","))
    except ValueError as exc:
        raise PilotcoreError(f"--sizes: expected comma-separated numbers, got {sizes!r}") from exc
    if any(not 0.0 <= x <= 2.0 for x in steps):
        raise PilotcoreError(f"--sizes: every size must be in [0, 2], got {sizes!r}")
    project = load_params(params)
    _require_policies("--tl-models", tl_models, project.sweep.maneuvers, "tl")
    table = tl_change_sweep(project, tl_models, references, steps)
    if as_json:
        _print_json(table)
        return
    typer.echo(f"{'maneuver':>10} {'change':>6} {'deviation':>9} {'TL PQR-MSE':>10} completed")
    for maneuver, rows in table.items():
        for row in rows:
            tl = row["tl"]
            why = tl["terminated_reason"] or "; ".join(tl["completion_reasons"])
            typer.echo(f"{maneuver:>10} {'x' + format(row['size'], 'g'):>6} {row['deviation']:>9.3f} "
                       f"{tl['pqr_mse']:>10.3e} {'yes' if tl['completed'] else 'no: ' + why}")


@app.command("serve")
@_friendly_errors
def serve_command(
    repo: Annotated[Path, typer.Option("--repo", help="The project to retrain and re-adapt.")] = Path("."),
) -> None:
    """Serve the deployments retrain-scheduled, watch and readapt-on-change (needs PREFECT_API_URL)."""
    import os

    if not os.environ.get("PREFECT_API_URL"):
        raise PilotcoreError("PREFECT_API_URL: not set; start a server (prefect server start --host 127.0.0.1) "
                             "and point PREFECT_API_URL at it, or use infra/with-prefect-server pilot serve")
    from flows.deploy import main as serve_deployments

    quiet_input_error_tracebacks()  # after Prefect's import set up logging

    serve_deployments(str(repo.resolve()))


@app.command("airframes")
@_friendly_errors
def airframes_command(
    aircraft: Annotated[str, typer.Option("--aircraft", help="Comma-separated: source, target, jsbsim:<model>.")]
    = "source,target,jsbsim:T38,jsbsim:f15,jsbsim:A4,jsbsim:F4N",
    models: Annotated[Path, typer.Option("--models", help="The source policies, one folder per maneuver.")]
    = Path("models/cdagger"),
    out: Annotated[Path, typer.Option("--out", help="The table (Markdown; JSON beside it).")]
    = Path("reports/airframes.md"),
    params: ParamsOption = Path("params.yaml"),
) -> None:
    """The synthetic pilot's demonstrations on each aircraft, then zero-shot, TL and from-scratch from one of
    them at the demo trim: PQR-MSE and completion."""
    import sys

    from pilotcore.stages import airframes
    from pilotcore.stages.project import load_params

    project = load_params(params)
    names = [a.strip() for a in aircraft.split(",") if a.strip()]
    for name in names:  # refuse a bad name before hours of work
        make_aircraft_checked(name, project)
    for maneuver in project.demos.maneuvers:
        if not (models / maneuver / "card.json").exists():
            raise PilotcoreError(f"--models: no policy for {maneuver} in {models} (run dvc repro first)")
    records = airframes.run(project, names, models)
    command = "pilot airframes " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "pilot airframes"
    typer.echo(str(airframes.write(records, out, command)))


def make_aircraft_checked(name: str, project: Any) -> None:
    """Build the aircraft ``name`` once (a bad model name or a model without stick inputs: one line)."""
    from pilotcore.aircraft.factory import make_aircraft

    make_aircraft(name, project.fleet).reset_to(project.sweep.demo_vt_fps, project.sweep.demo_h_ft)


@app.command("view")
@_friendly_errors
def view_command(
    recordings: Annotated[list[Path], typer.Argument(help="Rerun files (.rrd) or folders of them.")],
    rollout: Annotated[list[str] | None, typer.Option(
        "--rollout", help="Only this rollout (a name such as chandelle-vt750-h15000, or a glob); two or more "
        "picked, from one file or several, are compared side by side.")] = None,
    web: Annotated[bool, typer.Option("--web", help="The bundled web viewer on 127.0.0.1.")] = False,
    port: Annotated[int, typer.Option("--port", help="Web viewer port (its data server on the next one).")] = 9090,
    screenshot: Annotated[Path | None, typer.Option(
        "--screenshot", help="Take a PNG of the web viewer in headless Chromium and exit.")] = None,
    blueprint_out: Annotated[Path | None, typer.Option(
        "--blueprint-out", help="Only write the layout (.rbl) here; do not open a viewer.")] = None,
) -> None:
    """Open recordings in the Rerun viewer with the review layout (3D paths, P/Q/R vs reference, controls,
    lambda, training curves; a tab per rollout)."""
    from flows import view

    files: list[Path] = []
    for path in recordings:
        if path.is_dir():
            files += sorted(path.rglob("*.rrd"))
        elif path.suffix == ".rrd" and path.is_file():
            files.append(path)
        else:
            raise PilotcoreError(f"{path}: not a .rrd file or a folder (run the stage that records it first)")
    if not files:
        raise PilotcoreError(f"{', '.join(map(str, recordings))}: no .rrd files found")
    files = list(dict.fromkeys(p.resolve() for p in files))  # a folder and a file in it: the file once
    folder = view.cache_folder()
    plan = view.plan(files, rollout or [], folder, screenshot=screenshot is not None, layout_out=blueprint_out)
    if blueprint_out is not None:
        typer.echo(f"wrote {', '.join(map(str, plan.layouts))} for {', '.join(map(str, plan.recordings))}")
        return
    if screenshot is not None:  # on free ports, whatever --port says: another viewer may hold that one
        shot = view.screenshot(plan, screenshot, view.free_port_pair(), folder)
        typer.echo(f"wrote {screenshot} ({shot.plotted} plotted and {shot.path} path pixels)")
        return
    if web:
        typer.echo(f"web viewer: {view.web_url(port)}")
    raise typer.Exit(code=view.open_viewer(plan, web, port, folder))


@app.command("report")
@_friendly_errors
def report_command(
    metrics: Annotated[Path, typer.Option("--metrics", help="Folder of the stages' metrics JSON.")] = Path("metrics"),
    out: Annotated[Path, typer.Option("--out", help="Markdown file to write.")] = Path("reports/results.md"),
    page: Annotated[Path | None, typer.Option(
        "--page", help="Also replace the generated results block of this page (docs/results.md).")] = None,
) -> None:
    """Stage ``report``: the paper-style tables of every stage, generated from the metrics."""
    from pilotcore.data.io import atomic_path
    from pilotcore.stages.report import results_markdown, update_page

    if not metrics.is_dir():
        raise PilotcoreError(f"--metrics: {metrics} is not a folder")
    markdown = results_markdown(metrics)
    with atomic_path(out) as tmp:
        tmp.write_text(f"# Results\n\n{markdown}\n")
    if page is not None:
        update_page(page, markdown)
    typer.echo(f"wrote {out}" + (f" and the results block of {page}" if page else ""))



@app.command("seeds")
@_friendly_errors
def seeds_command(
    seeds: Annotated[str, typer.Option("--seeds", help="Comma-separated learning seeds.")] = "0,1,2",
    settings: Annotated[list[str] | None, typer.Option(
        "--set", help="A further name=value for every seed's experiment (repeatable).")] = None,
    report_only: Annotated[bool, typer.Option(
        "--report-only", help="Aggregate the seeds' experiments already run; run none.")] = False,
    kernel_set: Annotated[str, typer.Option(
        "--kernels", help="Also run the first seed on other math kernels (native: this CPU's own; avx2: native "
        "limited to AVX2), every stage again, and report what that moves beside what the seeds move.")] = "",
    out: Annotated[Path, typer.Option("--out", help="Markdown report to write (its JSON beside it).")] = Path(
        "reports/seeds.md"),
    page: Annotated[Path | None, typer.Option(
        "--page", help="Also replace the generated seeds block of this page with the claims (README.md).")] = None,
) -> None:
    """The quick profile over seeds as DVC experiments (``seed-<n>``, one ``dvc exp run --temp`` each; a seed
    already run on this commit is kept), then every PQR-MSE and completion aggregated over them."""
    import datetime

    from flows.experiments import run_seeds, seed_metrics
    from pilotcore.data.io import atomic_path, write_json
    from pilotcore.stages.report import update_page
    from pilotcore.stages.seeds import aggregate, rounding_table, seeds_markdown

    try:
        wanted = [int(s) for s in seeds.split(",") if s.strip()]
    except ValueError:
        raise PilotcoreError(f"--seeds: expected comma-separated integers, got '{seeds}'") from None
    if not wanted:
        raise PilotcoreError("--seeds: no seed given")
    ran = [] if report_only else run_seeds(wanted, extra=tuple(settings or ()), kernels=kernel_set)
    commit, runs = seed_metrics(seeds=wanted)
    markdown = seeds_markdown(runs)
    if kernel_set:
        _, other = seed_metrics(seeds=wanted[:1], kernels=kernel_set)
        markdown += "\n".join(["", f"Seed {wanted[0]} again on {kernel_set} kernels (every stage re-run; what a "
                               "change of CPU moves, beside what a change of seed moves):", "",
                               *rounding_table(runs, other, kernel_set), ""])
    machine = kernels.describe()
    walls = "; ".join(f"{r['experiment']} {r['wall_s'] / 60:.1f} min" for r in ran if r["ran"])
    header = [f"# Results over seeds ({datetime.date.today().isoformat()})", "",
              f"`pilot seeds --seeds {seeds}{f' --kernels {kernel_set}' if kernel_set else ''}` (`make seeds`): the "
              f"experiments `seed-<n>` of commit {commit[:10]}, on {machine['cpu']}, {machine['cores']} cores, "
              f"{machine['mode']} kernels" + (f"; runs this time: {walls}" if walls else "") + ". "
              + ("The portable kernels give these numbers on any x86-64 CPU with AVX2, Intel or AMD."
                 if machine["mode"] == "portable" else
                 "Native kernels: the numbers hold for this CPU type; another CPU rounds differently."), ""]
    with atomic_path(out) as tmp:
        tmp.write_text("\n".join([*header, markdown]))
    write_json({"seeds": wanted, "commit": commit, "runs": ran, "aggregate": aggregate(runs)},
               out.with_suffix(".json"))
    if page is not None:
        update_page(page, seeds_markdown(runs, claims_only=True), block="seeds")
    typer.echo(markdown)
    typer.echo(f"wrote {out} and {out.with_suffix('.json')}" + (f" and the seeds block of {page}" if page else ""))



def _leaves(mapping: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted key, value) of every value a nested mapping sets; lists are values."""
    if not isinstance(mapping, dict):
        return [(prefix, mapping)]
    return [leaf for key, value in mapping.items() for leaf in _leaves(value, f"{prefix}.{key}" if prefix else key)]


@app.command("profile")
@_friendly_errors
def profile_command(
    overlay: Annotated[Path, typer.Argument(help="A profile: a params overlay such as params-paper.yaml.")],
    params: ParamsOption = Path("params.yaml"),
) -> None:
    """Check a profile on top of params.yaml and print it as ``dvc exp run`` options, one ``-S key=value`` per
    value it sets (``dvc exp run --temp $(pilot profile params-paper.yaml)`` runs the pipeline on it)."""
    from pilotcore.stages.project import load_params, read_yaml

    if not overlay.is_file():
        raise PilotcoreError(f"{overlay}: no such profile file")
    load_params(params, overlay)
    for key, value in _leaves(dict(read_yaml(overlay))):
        typer.echo(f"-S {params}:{key}={json.dumps(value, separators=(',', ':'))}")

@app.command("profile-run")
@_friendly_errors
def profile_run_command(
    overlay: Annotated[Path, typer.Argument(help="A profile: a params overlay such as params-paper.yaml.")],
    seed: Annotated[int, typer.Option("--seed", help="The learning seed (bc, cdagger, tl and adapt alike).")] = 0,
    out: Annotated[Path | None, typer.Option("--out", help="Where its tables, metrics and run record go "
                                             "(default reports/<profile>-profile/seed-<seed>).")] = None,
    params: ParamsOption = Path("params.yaml"),
) -> None:
    """Run the pipeline on a profile with one learning seed as a temporary DVC experiment
    (``<profile>-seed-<seed>``), timing each stage and the peak memory; its tables and metrics, the command, the
    machine and the times go to ``--out`` (``make pipeline-paper SEED=1``)."""
    from flows.experiments import run_profile
    from pilotcore.stages.project import load_params, read_yaml

    if not overlay.is_file():
        raise PilotcoreError(f"{overlay}: no such profile file")
    if seed < 0:
        raise PilotcoreError(f"--seed: must be 0 or more, got {seed}")
    load_params(params, overlay)
    settings = [arg for key, value in _leaves(dict(read_yaml(overlay)))
                for arg in ("-S", f"{params}:{key}={json.dumps(value, separators=(',', ':'))}")]
    name = overlay.stem.removeprefix("params-")
    target = out or Path("reports") / f"{name}-profile" / f"seed-{seed}"
    command = f"pilot profile-run {overlay} --seed {seed}" + (f" --out {out}" if out else "")
    run_profile(overlay, seed, target, settings, command=command)
    _write_profile_report(target.parent, name)


def _write_profile_report(folder: Path, name: str) -> Path:
    from pilotcore.data.io import atomic_path, write_json
    from pilotcore.stages import profile

    runs = profile.read_runs(folder)
    page = folder / "summary.md"
    with atomic_path(page) as tmp:
        tmp.write_text(profile.markdown(runs, f"The {name} profile over seeds"))
    write_json(profile.summary(runs), folder / "summary.json")
    typer.echo(f"wrote {page}")
    return page


@app.command("profile-report")
@_friendly_errors
def profile_report_command(
    folder: Annotated[Path, typer.Argument(help="A profile's runs (reports/paper-profile): its seed-<n>/ folders.")],
) -> None:
    """The seeds of a profile against the paper's tables (C-DAgger's selected iteration: PQR-MSE and 90 % of the
    grid; TL: PQR-MSE and completion), with each run's times and memory: ``<folder>/summary.md`` and ``.json``."""
    if not folder.is_dir():
        raise PilotcoreError(f"{folder}: no such folder")
    _write_profile_report(folder, folder.name.removesuffix("-profile"))


@app.command("dvc-deps")
@_friendly_errors
def dvc_deps_command(
    dvc_yaml: Annotated[Path, typer.Option("--dvc-yaml", help="The pipeline file.")] = Path("dvc.yaml"),
    write: Annotated[bool, typer.Option("--write", help="Rewrite the code entries of dvc.yaml.")] = False,
) -> None:
    """Check (or ``--write``) each stage's code dependencies in dvc.yaml against its import closure."""
    from flows import registry

    if write:
        changed = registry.write(dvc_yaml)
        typer.echo(f"rewrote the code deps of {', '.join(changed)}" if changed else f"{dvc_yaml}: up to date")
        return
    found = registry.differences(dvc_yaml)
    for stage, diff in found.items():
        for name in diff["missing"]:
            typer.echo(f"{dvc_yaml}: stage {stage}: missing code dep {name} (imported)", err=True)
        for name in diff["extra"]:
            typer.echo(f"{dvc_yaml}: stage {stage}: code dep {name} is not imported", err=True)
    if found:
        typer.echo("run `pilot dvc-deps --write` to fix", err=True)
        raise typer.Exit(code=1)
    typer.echo(f"{dvc_yaml}: every stage's code deps equal its import closure")

if __name__ == "__main__":
    main()
