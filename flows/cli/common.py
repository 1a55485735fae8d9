"""What the commands of ``pilot`` share: the options several take, JSON output, the checks that refuse a run
before it starts, and the path options of the stage commands (from :data:`flows.registry.STAGES`)."""

from __future__ import annotations

import functools
import inspect
import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from flows import registry
from pilotcore.errors import PilotcoreError

if TYPE_CHECKING:
    pass

ParamsOption = Annotated[Path, typer.Option("--params", help="params.yaml to read.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
TlModelsOption = Annotated[Path, typer.Option("--tl-models", help="The tl stage's policies.")]
ReferencesOption = Annotated[Path, typer.Option("--references", help="Folder of references.")]
VtOption = Annotated[float, typer.Option("--vt-fps", help="True airspeed of the trim, ft/s.")]
HOption = Annotated[float, typer.Option("--h-ft", help="Altitude of the trim, ft.")]

SOURCE_NAMES = ("source", "f16")
"""The names ``--aircraft`` accepts for the source model."""

StagePaths = dict[str, Path]
"""A stage command's path options, by the keyword its flow or stage function takes each as."""


def print_json(payload: Any) -> None:
    """``payload`` as one indented JSON object on stdout (numpy scalars as numbers)."""
    typer.echo(json.dumps(payload, indent=2, sort_keys=True, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def require_policies(option: str, folder: Path, maneuvers: tuple[str, ...], stage: str) -> None:
    """Refuse a stage whose input policies are missing before any flow starts."""
    for maneuver in maneuvers:
        if not (folder / maneuver / "card.json").exists():
            raise PilotcoreError(f"{option}: no {maneuver} policy in {folder} (run the {stage} stage first)")


def expand(paths: list[Path]) -> list[Path]:
    """Files as given; a folder as the Parquet and CSV files under it, sorted."""
    out: list[Path] = []
    for path in paths:
        out += sorted([*path.glob("**/*.parquet"), *path.glob("**/*.csv")]) if path.is_dir() else [path]
    return out


def stage_paths(stage: str) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """A stage command whose one parameter annotated :data:`StagePaths` stands for the path options the registry
    declares for ``stage``: the command takes each as an option (flag, default and help from the registry), and
    the body gets them in that parameter. The body's other parameters (keyword-only) are options as typer reads
    them."""
    declared = registry.stage(stage).paths

    def decorate(body: Callable[..., None]) -> Callable[..., None]:
        signature = inspect.signature(body, eval_str=True)
        [held] = [p.name for p in signature.parameters.values() if p.annotation == StagePaths]
        options = [inspect.Parameter(path.parameter, inspect.Parameter.KEYWORD_ONLY, default=Path(path.default),
                                     annotation=Annotated[Path, typer.Option(path.flag, help=path.help)])
                   for path in declared]
        parameters = [option for parameter in signature.parameters.values()
                      for option in (options if parameter.name == held else [parameter])]

        @functools.wraps(body)
        def command(**values: Any) -> None:
            body(**{held: {path.parameter: values.pop(path.parameter) for path in declared}}, **values)

        command.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
        command.__annotations__ = {p.name: p.annotation for p in parameters}
        return command

    return decorate
