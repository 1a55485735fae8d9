"""Policies flown from the command line: one policy along a maneuver's reference, TL along a design change of the
aircraft, and the transfer to other airframes."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
import yaml

from flows.cli.common import (
    SOURCE_NAMES,
    JsonOption,
    ParamsOption,
    ReferencesOption,
    TlModelsOption,
    print_json,
    require_policies,
)
from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.data.io import rollout_id
from pilotcore.errors import PilotcoreError
from pilotcore.evaluate.perturb import perturb_start
from pilotcore.evaluate.rollout import NDIPolicy, eval_record, fly_reference
from pilotcore.learn.load import load_policy
from pilotcore.maneuvers.reference import load_reference, reference_path
from pilotcore.record import write_recording
from pilotcore.stages import airframes
from pilotcore.stages.adapt import tl_change_sweep
from pilotcore.stages.project import ProjectParams, from_raw, load_params, overlaid, read_yaml

app = typer.Typer()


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
def eval_command(
    maneuver: Annotated[str, typer.Option("--maneuver", help="split_s or chandelle.")],
    vt_fps: Annotated[str, typer.Option("--vt-fps", help="Trim airspeed ft/s, or a grid start:stop:step.")],
    h_ft: Annotated[str, typer.Option("--h-ft", help="Trim altitude ft, or a grid start:stop:step.")],
    policy: Annotated[str, typer.Option("--policy", help="ndi (the expert, source only) or a model directory.")]
    = "ndi",
    aircraft: Annotated[str, typer.Option(
        "--aircraft", help="source, target, updated_target, jsbsim:<model>, fmu:<path>.")]
    = "source",
    perturb: Annotated[bool, typer.Option("--perturb", help="Start from a seeded perturbed state.")] = False,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the perturbation.")] = 0,
    references: ReferencesOption = Path("data/references"),
    recordings: Annotated[Path, typer.Option("--recordings", help="Folder of recordings.")] = Path("recordings/eval"),
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Fly a policy along a maneuver's reference from one trim or a grid; the paper's P/Q/R MSE, completion."""
    project = load_params(params)
    make_aircraft(aircraft, project.fleet)  # an unknown name is refused before anything else
    if policy == "ndi" and aircraft not in SOURCE_NAMES:
        raise PilotcoreError(f"--aircraft: the NDI expert reads the source model's state; '{aircraft}' is a black box")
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
    controller: Any = (NDIPolicy(project.ndi) if policy == "ndi"
                       else load_policy(Path(policy), reference, project.evaluate.sample_dt_s)[0])
    points = [(v, h) for h in _values(h_ft, "--h-ft") for v in _values(vt_fps, "--vt-fps")]
    plane = make_aircraft(aircraft, project.fleet)
    plane.reset_to([p[0] for p in points], [p[1] for p in points])
    if perturb:
        perturb_start(plane, seed)
    rollouts = fly_reference(plane, controller, reference, maneuver_def, project.evaluate,
                             [rollout_id(maneuver, v, h) for v, h in points])
    label = "ndi" if policy == "ndi" else Path(policy).name
    tag = f"-perturbed{seed}" if perturb else ""
    plane_name = re.sub(r"[^\w.-]+", "-", aircraft.removesuffix(".fmu"))  # fmu:<path> names no folder
    path = recordings / (f"{label}-{plane_name}-{rollouts[0].rollout_id}{tag}.rrd" if len(points) == 1
                         else f"{label}-{plane_name}-{maneuver}-grid{tag}.rrd")
    write_recording(path, "eval", [(r.rollout_id, r.table, f"policy {policy} on {aircraft}") for r in rollouts])
    results = [eval_record(r, maneuver, aircraft, policy, str(path)) for r in rollouts]
    if as_json:
        print_json(results[0] if len(results) == 1 else results)
        return
    typer.echo(f"{'vt_fps':>7} {'h_ft':>7} {'p_mse':>9} {'q_mse':>9} {'r_mse':>9} {'pqr_mse':>9} completed")
    for r in results:
        typer.echo(f"{r['vt_fps']:>7g} {r['h_ft']:>7g} {r['p_mse']:>9.2e} {r['q_mse']:>9.2e} {r['r_mse']:>9.2e} "
                   f"{r['pqr_mse']:>9.2e} {'yes' if r['completed'] else 'no: ' + (r['terminated_reason'] or '')}")
    typer.echo(f"recording: {path}")


@app.command("change-sweep")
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
    try:
        steps = tuple(float(x) for x in sizes.split(","))
    except ValueError as exc:
        raise PilotcoreError(f"--sizes: expected comma-separated numbers, got {sizes!r}") from exc
    if any(not 0.0 <= x <= 2.0 for x in steps):
        raise PilotcoreError(f"--sizes: every size must be in [0, 2], got {sizes!r}")
    project = load_params(params)
    require_policies("--tl-models", tl_models, project.sweep.maneuvers, "tl")
    table = tl_change_sweep(project, tl_models, references, steps)
    if as_json:
        print_json(table)
        return
    typer.echo(f"{'maneuver':>10} {'change':>6} {'deviation':>9} {'TL PQR-MSE':>10} completed")
    for maneuver, rows in table.items():
        for row in rows:
            tl = row["tl"]
            why = tl["terminated_reason"] or "; ".join(tl["completion_reasons"])
            typer.echo(f"{maneuver:>10} {'x' + format(row['size'], 'g'):>6} {row['deviation']:>9.3f} "
                       f"{tl['pqr_mse']:>10.3e} {'yes' if tl['completed'] else 'no: ' + why}")


@app.command("airframes")
def airframes_command(
    aircraft: Annotated[str, typer.Option("--aircraft", help="Comma-separated: source, target, jsbsim:<model>.")]
    = "source,target,jsbsim:T38,jsbsim:f15,jsbsim:A4,jsbsim:F4N",
    models: Annotated[Path, typer.Option("--models", help="The source policies, one folder per maneuver.")]
    = Path("models/cdagger"),
    out: Annotated[Path, typer.Option("--out", help="The table (Markdown; JSON beside it).")]
    = Path("reports/airframes.md"),
    params: ParamsOption = Path("params.yaml"),
    tl_settings: Annotated[list[str] | None, typer.Option(
        "--tl", help="A tl setting for the transfer, NAME=VALUE (YAML value), e.g. stop_on=flight; repeatable.")]
    = None,
) -> None:
    """The synthetic pilot's demonstrations on each aircraft, then zero-shot, TL and from-scratch from one of
    them at the demo trim: PQR-MSE and completion."""
    project = load_params(params)
    if tl_settings:
        project = from_raw(overlaid(read_yaml(params), {"tl": _settings(tl_settings, "--tl")}), params)
    names = [a.strip() for a in aircraft.split(",") if a.strip()]
    for name in names:  # refuse a bad name before hours of work
        _check_flies(name, project)
    for maneuver in project.demos.maneuvers:
        if not (models / maneuver / "card.json").exists():
            raise PilotcoreError(f"--models: no policy for {maneuver} in {models} (run dvc repro first)")
    records = airframes.run(project, names, models)
    command = "pilot airframes " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "pilot airframes"
    typer.echo(str(airframes.write(records, out, command)))


def _settings(pairs: list[str], option: str) -> dict[str, Any]:
    """``NAME=VALUE`` pairs as a mapping, each value read as YAML (a bad pair: one line naming it)."""
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name.strip():
            raise PilotcoreError(f"{option}: expected NAME=VALUE, got {pair!r}")
        try:
            out[name.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise PilotcoreError(f"{option}: {name.strip()}: not a YAML value: {value!r}") from None
    return out


def _check_flies(name: str, project: ProjectParams) -> None:
    """Build the aircraft ``name`` once (a bad model name or a model without stick inputs: one line)."""
    make_aircraft(name, project.fleet).reset_to(project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
