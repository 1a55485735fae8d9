"""The DVC stages of dvc.yaml as ``pilot`` commands. Each takes its path options from the stage registry
(:data:`flows.registry.STAGES`), so a command run bare reads and writes what its stage's ``cmd`` names; the whole
params.yaml is checked, and the inputs a stage needs are looked for, before a flow (and a Prefect server) starts."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from flows import quiet_input_error_tracebacks, sweep
from flows.adapt import adapt_flow
from flows.bc import bc_flow
from flows.cdagger import cdagger_flow
from flows.cli.common import (
    JsonOption,
    ParamsOption,
    StagePaths,
    expand,
    print_json,
    require_policies,
    stage_paths,
)
from flows.tl import tl_flow
from pilotcore.errors import PilotcoreError
from pilotcore.learn.cdagger import METHODS
from pilotcore.maneuvers.reference import write_references
from pilotcore.stages import report
from pilotcore.stages import trim as trim_stage
from pilotcore.stages.project import load_params

app = typer.Typer()


@app.command("trim-grid")
@stage_paths("trim")
def trim_grid_command(*, params: ParamsOption = Path("params.yaml"), paths: StagePaths,
                      as_json: JsonOption = False) -> None:
    """Stage ``trim``: trim the source aircraft over the sweep grid of params.yaml."""
    project = load_params(params)
    outputs = trim_stage.TrimOutputs(table=paths["out"], metrics=paths["metrics"])
    summary = trim_stage.write(project, trim_stage.run(project), outputs)
    if as_json:
        print_json(summary)
    else:
        typer.echo(f"trimmed {summary['trimmed']} of {summary['points']} grid points -> {paths['out']}")
    if summary["trimmed"] < summary["points"]:
        raise typer.Exit(code=1)


@app.command("references")
@stage_paths("references")
def references_command(*, paths: StagePaths, params: ParamsOption = Path("params.yaml")) -> None:
    """Stage ``references``: the P, Q, R and throttle references of every demonstration."""
    project = load_params(params)
    written = write_references(expand([paths["demos"]]), paths["out"], project.references, project.demos.limits())
    typer.echo(f"wrote {len(written)} references to {paths['out']}")


@app.command("sweep")
@stage_paths("sweep")
def sweep_command(*, params: ParamsOption = Path("params.yaml"), paths: StagePaths,
                  as_json: JsonOption = False) -> None:
    """Stage ``sweep``: the NDI expert replicates every demo over the trim grid (a Prefect flow)."""
    quiet_input_error_tracebacks()  # after Prefect's import set up logging
    _show(sweep.run(params=params, **paths), as_json, lambda m: (
        f"{m['completed']}/{m['trims']} trims completed, {m['samples']} samples, "
        f"PQR-MSE median {m['pqr_mse_median']:.2e} max {m['pqr_mse_max']:.2e} rad^2/s^2"))


@app.command("bc")
@stage_paths("bc")
def bc_command(*, params: ParamsOption = Path("params.yaml"), paths: StagePaths,
               as_json: JsonOption = False) -> None:
    """Stage ``bc``: behaviour cloning, one policy per maneuver (a Prefect flow), evaluated beside the NDI."""
    quiet_input_error_tracebacks()  # after Prefect's import set up logging
    load_params(params)  # the whole file is checked before a flow (and a Prefect server) starts
    _show(bc_flow(params=params, **paths), as_json, lambda m: (
        f"BC PQR-MSE {m['bc']['pqr_mse']:.4f} ({'completed' if m['bc']['completed'] else 'not completed'}), "
        f"NDI {m['ndi']['pqr_mse']:.2e}; envelope completion {m['bc']['completion_rate']:.0%}"))


@app.command("cdagger")
@stage_paths("cdagger")
def cdagger_command(
    *,
    params: ParamsOption = Path("params.yaml"),
    paths: StagePaths,
    method: Annotated[str, typer.Option(
        "--method", help="cdagger (Algorithm 1) or dagger (the baseline).")] = "cdagger",
    as_json: JsonOption = False,
) -> None:
    """Stage ``cdagger`` (or ``dagger``): (Confidence-)DAgger iterations per maneuver, resumable."""
    if method not in METHODS:
        raise PilotcoreError(f"--method: unknown '{method}'; known: {', '.join(METHODS)}")
    quiet_input_error_tracebacks()  # after Prefect's import set up logging
    load_params(params)  # the whole file is checked before a flow (and a Prefect server) starts
    _show(cdagger_flow(params=params, method=method, **paths), as_json, lambda rows: "PQR-MSE at 750/15,000: "
          + ", ".join(f"{name} {row['pqr_mse']:.4f}" for name, row in rows.items()))


def _pqr_cells(rows: dict[str, dict[str, float]], names: tuple[str, ...]) -> str:
    return ", ".join(f"{name} {rows[name]['pqr_mse']:.4f}{'' if rows[name]['completed'] else ' (not completed)'}"
                     for name in names)


def _show(metrics: dict[str, Any], as_json: bool, line: Callable[[Any], str]) -> None:
    """A stage's metrics: one JSON object with ``--json``, else ``line`` of each maneuver's part."""
    if as_json:
        print_json(metrics)
        return
    for maneuver, part in metrics.items():
        typer.echo(f"{maneuver}: {line(part)}")


@app.command("tl")
@stage_paths("tl")
def tl_command(
    *,
    params: ParamsOption = Path("params.yaml"),
    source_models: Annotated[Path | None, typer.Option(
        "--source-models", help="Source policies (default: models/<tl.source_stage>).")] = None,
    paths: StagePaths,
    as_json: JsonOption = False,
) -> None:
    """Stage ``tl``: freeze the LSTMs, fine-tune on ONE target demo; zero-shot, scratch and heavier-target checks."""
    project = load_params(params)
    source = source_models or Path("models") / project.tl.source_stage
    require_policies("--source-models", source, project.sweep.maneuvers, project.tl.source_stage)
    quiet_input_error_tracebacks()  # after Prefect's import set up logging
    _show(tl_flow(params=params, source_models=source, **paths), as_json, lambda rows: (
        f"PQR-MSE on the target at 750/15,000: {_pqr_cells(rows, ('zero_shot', 'scratch', 'tl'))}"))


@app.command("adapt")
@stage_paths("adapt")
def adapt_command(*, params: ParamsOption = Path("params.yaml"), paths: StagePaths,
                  as_json: JsonOption = False) -> None:
    """Stage ``adapt``: residual TD3 on the updated target on top of the TL policy; baselines beside it."""
    project = load_params(params)
    require_policies("--tl-models", paths["tl_models"], project.sweep.maneuvers, "tl")
    quiet_input_error_tracebacks()  # after Prefect's import set up logging
    _show(adapt_flow(params=params, **paths), as_json, lambda rows: "PQR-MSE at 750/15,000: " + _pqr_cells(
        rows, ("tl_nominal_target", "tl", "tl_td3", "ndi_source_model", "td3_scratch")))


@app.command("report")
@stage_paths("report")
def report_command(
    *,
    paths: StagePaths,
    page: Annotated[Path | None, typer.Option(
        "--page", help="Also replace the generated results block of this page (docs/results.md).")] = None,
) -> None:
    """Stage ``report``: the paper-style tables of every stage, generated from the metrics."""
    metrics, out = paths["metrics"], paths["out"]
    if not metrics.is_dir():
        raise PilotcoreError(f"--metrics: {metrics} is not a folder")
    report.write(report.run(report.ReportInputs(metrics)), report.ReportOutputs(out, page))
    typer.echo(f"wrote {out}" + (f" and the results block of {page}" if page else ""))
