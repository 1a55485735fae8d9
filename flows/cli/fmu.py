"""FMU targets: build the Stevens & Lewis F-16 FMU from the repository's C source, check an FMU against it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flows.cli.common import JsonOption, ParamsOption, StagePaths, print_json, stage_paths
from pilotcore.aircraft.fmu_backend import FmuParams
from pilotcore.data.io import atomic_path, write_json
from pilotcore.evaluate import equivalence
from pilotcore.stages import fmu as fmu_stage
from pilotcore.stages.project import load_params, source_params

app = typer.Typer(name="fmu", help=__doc__)


@app.command("build")
@stage_paths("fmu")
def fmu_build_command(*, paths: StagePaths, params: ParamsOption = Path("params.yaml")) -> None:
    """Stage ``fmu``: compile the F-16 as an FMI 2.0 co-simulation FMU with this machine's C compiler and check it
    against the source model."""
    project = load_params(params)
    outputs = fmu_stage.FmuOutputs(fmu=paths["out"], metrics=paths["metrics"], report=paths["report"])
    summary = fmu_stage.write(project, fmu_stage.run(project, fmu_stage.FmuInputs(paths["source"])), outputs)
    typer.echo(f"{paths['out']}: largest trim difference {summary['max_trim_difference']:.2g}, largest rate "
               f"difference {summary['max_rate_difference_rps']:.2g} rad/s against the source F-16")


@app.command("check")
def fmu_check_command(
    fmu: Annotated[Path, typer.Option("--fmu", help="An FMU of the Stevens & Lewis F-16 (pilot fmu build).")]
    = Path("build/fmu/f16.fmu"),
    out: Annotated[Path | None, typer.Option("--out", help="Folder for equivalence.md and .json.")] = None,
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """An FMU against the source F-16: trims at three points and each surface's doublet response."""
    found = equivalence.compare(FmuParams.from_mapping({"model": f"fmu:{fmu}"}, "--fmu"),
                                source_params(load_params(params)), fmu_stage.CHECK_POINTS)
    command = f"pilot fmu check --fmu {fmu}" + (f" --out {out}" if out else "")
    if out is not None:
        write_json(found, out / "equivalence.json")
        with atomic_path(out / "equivalence.md") as tmp:
            tmp.write_text(equivalence.markdown(found, command))
    if as_json:
        print_json(found)
    else:
        typer.echo(equivalence.markdown(found, command))
