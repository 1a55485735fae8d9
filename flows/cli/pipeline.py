"""The pipeline as a whole from the command line: its runs over seeds and on profiles as DVC experiments, its
Prefect deployments, and the code dependencies dvc.yaml lists for its stages."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any

import typer

from flows import quiet_input_error_tracebacks, registry
from flows.cli.common import ParamsOption
from flows.deploy import main as serve_deployments
from flows.experiments import run_profile, run_seeds, seed_metrics, seeds_payload
from pilotcore.data.io import atomic_path, write_json
from pilotcore.errors import PilotcoreError
from pilotcore.stages import profile
from pilotcore.stages.project import load_params, read_yaml
from pilotcore.stages.seeds import write_report

app = typer.Typer()

OverlayArgument = Annotated[Path, typer.Argument(help="A profile: a params overlay such as params-paper.yaml.")]


@app.command("seeds")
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
    try:
        wanted = [int(s) for s in seeds.split(",") if s.strip()]
    except ValueError:
        raise PilotcoreError(f"--seeds: expected comma-separated integers, got '{seeds}'") from None
    if not wanted:
        raise PilotcoreError("--seeds: no seed given")
    ran = [] if report_only else run_seeds(wanted, extra=tuple(settings or ()), kernels=kernel_set)
    commit, runs = seed_metrics(seeds=wanted)
    markdown = write_report(seeds_payload(wanted, commit, runs, ran, kernel_set), out, page)
    typer.echo(markdown)
    typer.echo(f"wrote {out} and {out.with_suffix('.json')}" + (f" and the seeds block of {page}" if page else ""))


def _leaves(mapping: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted key, value) of every value a nested mapping sets; lists are values."""
    if not isinstance(mapping, dict):
        return [(prefix, mapping)]
    return [leaf for key, value in mapping.items() for leaf in _leaves(value, f"{prefix}.{key}" if prefix else key)]


def _settings(overlay: Path, params: Path) -> list[str]:
    """The profile checked on top of params.yaml, as ``dvc exp run -S`` values: ``params.yaml:key=value`` each."""
    if not overlay.is_file():
        raise PilotcoreError(f"{overlay}: no such profile file")
    load_params(params, overlay)
    base = read_yaml(params)
    return [f"{params}:{'' if _present(base, key) else '+'}{key}={json.dumps(value, separators=(',', ':'))}"
            for key, value in _leaves(dict(read_yaml(overlay)))]


def _present(base: Any, dotted: str) -> bool:
    """Whether params.yaml has the key ``dotted``: a key it lacks is added (``-S +key=value``), not overridden."""
    for part in dotted.split("."):
        if not isinstance(base, dict) or part not in base:
            return False
        base = base[part]
    return True


@app.command("profile")
def profile_command(overlay: OverlayArgument, params: ParamsOption = Path("params.yaml")) -> None:
    """Check a profile on top of params.yaml and print it as ``dvc exp run`` options, one ``-S key=value`` per
    value it sets (``dvc exp run --temp $(pilot profile params-paper.yaml)`` runs the pipeline on it)."""
    for setting in _settings(overlay, params):
        typer.echo(f"-S {setting}")


@app.command("profile-run")
def profile_run_command(
    overlay: OverlayArgument,
    seed: Annotated[int, typer.Option("--seed", help="The learning seed (bc, cdagger, tl and adapt alike).")] = 0,
    out: Annotated[Path | None, typer.Option("--out", help="Where its tables, metrics and run record go "
                                             "(default reports/<profile>-profile/seed-<seed>).")] = None,
    params: ParamsOption = Path("params.yaml"),
) -> None:
    """Run the pipeline on a profile with one learning seed as a temporary DVC experiment
    (``<profile>-seed-<seed>``), timing each stage and the peak memory; its tables and metrics, the command, the
    machine and the times go to ``--out`` (``make pipeline-paper SEED=1``)."""
    if not overlay.is_file():
        raise PilotcoreError(f"{overlay}: no such profile file")
    if seed < 0:
        raise PilotcoreError(f"--seed: must be 0 or more, got {seed}")
    settings = [arg for setting in _settings(overlay, params) for arg in ("-S", setting)]
    name = overlay.stem.removeprefix("params-")
    target = out or Path("reports") / f"{name}-profile" / f"seed-{seed}"
    command = f"pilot profile-run {overlay} --seed {seed}" + (f" --out {out}" if out else "")
    run_profile(overlay, seed, target, settings, command=command)
    _write_profile_report(target.parent, name)


def _write_profile_report(folder: Path, name: str) -> Path:
    runs = profile.read_runs(folder)
    page = folder / "summary.md"
    with atomic_path(page) as tmp:
        tmp.write_text(profile.markdown(runs, f"The {name} profile over seeds"))
    write_json(profile.summary(runs), folder / "summary.json")
    typer.echo(f"wrote {page}")
    return page


@app.command("profile-report")
def profile_report_command(
    folder: Annotated[Path, typer.Argument(help="A profile's runs (reports/paper-profile): its seed-<n>/ folders.")],
) -> None:
    """The seeds of a profile against the paper's tables (C-DAgger's selected iteration: PQR-MSE and 90 % of the
    grid; TL: PQR-MSE and completion), with each run's times and memory: ``<folder>/summary.md`` and ``.json``."""
    if not folder.is_dir():
        raise PilotcoreError(f"{folder}: no such folder")
    _write_profile_report(folder, folder.name.removesuffix("-profile"))


@app.command("serve")
def serve_command(
    repo: Annotated[Path, typer.Option("--repo", help="The project to retrain and re-adapt.")] = Path("."),
) -> None:
    """Serve the deployments retrain-scheduled, watch and readapt-on-change (needs PREFECT_API_URL)."""
    if not os.environ.get("PREFECT_API_URL"):
        raise PilotcoreError("PREFECT_API_URL: not set; start a server (prefect server start --host 127.0.0.1) "
                             "and point PREFECT_API_URL at it, or use infra/with-prefect-server pilot serve")
    quiet_input_error_tracebacks()  # after Prefect's import set up logging
    serve_deployments(str(repo.resolve()))


@app.command("dvc-deps")
def dvc_deps_command(
    dvc_yaml: Annotated[Path, typer.Option("--dvc-yaml", help="The pipeline file.")] = Path("dvc.yaml"),
    write: Annotated[bool, typer.Option("--write", help="Rewrite the code entries of dvc.yaml.")] = False,
) -> None:
    """Check (or ``--write``) each stage's code dependencies in dvc.yaml against its import closure."""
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
