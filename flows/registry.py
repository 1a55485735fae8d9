"""The pipeline's stages in one place: each DVC stage of dvc.yaml, its ``pilot`` command and that command's path
options, the modules whose code it runs, and the code dependencies dvc.yaml must list for it (the files of those
modules' import closures, :mod:`pilotcore.closure`).

The stage commands of ``pilot`` take their path options (flag, default, help) from here, so the command run bare
reads and writes what dvc.yaml's ``cmd`` names. ``pilot dvc-deps`` compares dvc.yaml with this and, with
``--write``, rewrites each stage's code entries in place (data dependencies, comments and everything else are
kept), so a new import can never be missing from dvc.yaml.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from pilotcore.closure import closure_files
from pilotcore.errors import ConfigError

CODE_ROOTS = ("pilotcore", "flows")
"""A dependency under one of these folders is code; any other (data, models, datasets) is left as written."""


@dataclass(frozen=True)
class PathOption:
    """One path option of a stage's ``pilot`` command."""

    flag: str
    """The option, such as ``--lake``."""
    default: str
    """The path dvc.yaml's ``cmd`` passes (where the ``cmd`` says ``${demos.folder}``, the value params.yaml gives
    it)."""
    help: str
    """The option's help text."""
    keyword: str = ""
    """The keyword the command's flow or stage function takes the path as; empty: the flag's name
    (``--bc-models``: ``bc_models``)."""

    @property
    def parameter(self) -> str:
        """The keyword the path is passed as."""
        return self.keyword or self.flag.removeprefix("--").replace("-", "_")


@dataclass(frozen=True)
class Stage:
    """One DVC stage, the ``pilot`` command its ``cmd`` runs, that command's path options and the modules it runs.

    A stage that runs another stage's command with paths of its own (``dagger``: ``pilot cdagger --method
    dagger``) declares no path options: the command has those of the stage that declares them."""

    name: str
    """The stage's name in dvc.yaml."""
    modules: tuple[str, ...]
    """What the stage's ``pilot`` command calls: its flow module, or the library modules for the stages that run
    without a flow. The command-line parsing in ``flows.cli`` is not part of any stage's code."""
    command: str = ""
    """The ``pilot`` command (its words after ``pilot``) of the stage's ``cmd``; empty: the stage's name."""
    inputs: tuple[PathOption, ...] = ()
    """The path options of what the stage reads (dvc.yaml lists each, or files under it, as deps)."""
    outputs: tuple[PathOption, ...] = ()
    """The path options of what the stage writes (dvc.yaml lists each, or files under it, as outs or metrics)."""

    @property
    def words(self) -> tuple[str, ...]:
        """The command's words after ``pilot``."""
        return tuple((self.command or self.name).split())

    @property
    def paths(self) -> tuple[PathOption, ...]:
        """Every path option of the command, inputs first, in the order the command lists them."""
        return self.inputs + self.outputs

    def code(self) -> tuple[str, ...]:
        """The repository-relative files of the import closures of :attr:`modules`, sorted."""
        return tuple(sorted({f for module in self.modules for f in closure_files(module)}))


_REFERENCES = PathOption("--references", "data/references", "Folder of references.")
_LAKE = PathOption("--lake", "data/sweep", "The sweep's Parquet lake.")

STAGES = (
    Stage("trim", ("pilotcore.stages.trim",), command="trim-grid", outputs=(
        PathOption("--out", "data/trim/source.parquet", "Output Parquet."),
        PathOption("--metrics", "metrics/trim.json", "Metrics JSON."),
    )),
    Stage("references", ("pilotcore.maneuvers.reference",), inputs=(
        PathOption("--demos", "datasets/demos", "Folder of demonstrations."),
    ), outputs=(
        PathOption("--out", "data/references", "Output folder."),
    )),
    Stage("demo_figures", ("pilotcore.evaluate.figures", "pilotcore.data.demos"), command="demos plot", outputs=(
        PathOption("--out", "reports/demos", "Folder of the PNG figures."),
    )),
    Stage("fmu", ("pilotcore.stages.fmu",), command="fmu build", inputs=(
        PathOption("--source", "infra/fmu/f16", "The source FMU: model description, C sources, mapping."),
    ), outputs=(
        PathOption("--out", "build/fmu/f16.fmu", "The FMU to write (its mapping goes beside it)."),
        PathOption("--metrics", "metrics/fmu.json", "Metrics JSON: the equivalence with the source F-16."),
        PathOption("--report", "reports/fmu.md", "Markdown table of the equivalence."),
    )),
    Stage("sweep", ("flows.sweep",), inputs=(
        PathOption("--references", "data/references", "Folder of references.", keyword="references_dir"),
    ), outputs=(
        PathOption("--out", "data/sweep", "Parquet lake.", keyword="out_dir"),
        PathOption("--metrics", "metrics/sweep.json", "Metrics JSON."),
        PathOption("--report", "reports/sweep.md", "Markdown table."),
        PathOption("--recording", "recordings/sweep.rrd", "Rerun recording."),
    )),
    Stage("bc", ("flows.bc",), inputs=(_LAKE, _REFERENCES), outputs=(
        PathOption("--models", "models/bc", "Model directories go here."),
        PathOption("--metrics", "metrics/bc.json", "Metrics JSON."),
        PathOption("--recording", "recordings/bc.rrd", "Rerun recording."),
        PathOption("--reports", "reports/bc", "Folder of the figures."),
    )),
    Stage("cdagger", ("flows.cdagger",), inputs=(
        PathOption("--bc-models", "models/bc", "The bc stage's models."), _LAKE, _REFERENCES,
    ), outputs=(
        PathOption("--data", "data/cdagger", "Aggregated data per iteration."),
        PathOption("--models", "models/cdagger", "Models per iteration."),
        PathOption("--metrics", "metrics/cdagger.json", "Metrics JSON."),
        PathOption("--recordings", "recordings/cdagger", "Folder for one Rerun file per iteration and maneuver."),
        PathOption("--reports", "reports/cdagger", "Folder for the table and envelope maps."),
    )),
    Stage("dagger", ("flows.cdagger",), command="cdagger"),
    Stage("tl", ("flows.tl",), inputs=(
        PathOption("--demos", "datasets/demos", "Target demonstrations."), _REFERENCES,
    ), outputs=(
        PathOption("--models", "models", "Writes <models>/tl and <models>/tl_scratch."),
        PathOption("--metrics", "metrics/tl.json", "Metrics JSON."),
        PathOption("--recording", "recordings/tl.rrd", "Rerun file of every flight."),
        PathOption("--reports", "reports/tl", "Folder for the table and figures."),
    )),
    Stage("adapt", ("flows.adapt",), inputs=(
        PathOption("--tl-models", "models/tl", "The tl stage's policies."), _REFERENCES,
    ), outputs=(
        PathOption("--models", "models", "Writes <models>/adapt and <models>/adapt_scratch."),
        PathOption("--metrics", "metrics/adapt.json", "Metrics JSON."),
        PathOption("--recording", "recordings/adapt.rrd",
                   "Rerun file of every flight (and <name>_training.rrd of the curves)."),
        PathOption("--reports", "reports/adapt", "Folder for the table and figures."),
        PathOption("--plots", "plots/adapt", "Folder of DVC plot files."),
    )),
    Stage("report", ("pilotcore.stages.report",), inputs=(
        PathOption("--metrics", "metrics", "Folder of the stages' metrics JSON."),
    ), outputs=(
        PathOption("--out", "reports/results.md", "Markdown file to write."),
    )),
)


def stage(name: str) -> Stage:
    """The stage called ``name`` in dvc.yaml."""
    return {s.name: s for s in STAGES}[name]


def _is_code(dep: str) -> bool:
    return dep.split("/")[0] in CODE_ROOTS


def _stages(document: Any, path: Path) -> Any:
    stages = document.get("stages") if isinstance(document, dict) else None
    if not stages:
        raise ConfigError(f"{path}: no stages")
    return stages


def differences(dvc_yaml: Path, stages: Iterable[Stage] = STAGES) -> dict[str, dict[str, list[str]]]:
    """Per stage whose code entries differ from its import closure: ``missing`` and ``extra`` files."""
    document = yaml.safe_load(dvc_yaml.read_text())
    written = _stages(document, dvc_yaml)
    found: dict[str, dict[str, list[str]]] = {}
    for stage in stages:
        if stage.name not in written:
            found[stage.name] = {"missing": list(stage.code()), "extra": [], "stage": ["not in dvc.yaml"]}
            continue
        listed = {str(d) for d in written[stage.name].get("deps", []) if _is_code(str(d))}
        expected = set(stage.code())
        if listed != expected:
            found[stage.name] = {"missing": sorted(expected - listed), "extra": sorted(listed - expected)}
    return found


def write(dvc_yaml: Path, stages: Iterable[Stage] = STAGES) -> list[str]:
    """Rewrite each stage's code entries of ``dvc_yaml`` to its import closure (after its other deps, which keep
    their order and comments); every other line stays as written. The names of the stages changed."""
    lines = dvc_yaml.read_text().splitlines(keepends=True)
    by_name = {stage.name: stage for stage in stages}
    out: list[str] = []
    changed: list[str] = []
    current, i = "", 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("  ") and not line.startswith("   ") and line.rstrip().endswith(":"):
            current = line.strip()[:-1]
        if line.rstrip() == "    deps:" and current in by_name:
            out.append(line)
            i += 1
            block = []
            while i < len(lines) and (lines[i].startswith("      - ") or lines[i].startswith("      #")):
                block.append(lines[i])
                i += 1
            kept = [b for b in block if b.startswith("      #") or not _is_code(b[len("      - "):].strip())]
            new = kept + [f"      - {f}\n" for f in by_name[current].code()]
            if new != block:
                changed.append(current)
            out += new
            continue
        out.append(line)
        i += 1
    if changed:
        tmp = dvc_yaml.with_name(f".tmp-{dvc_yaml.name}")
        tmp.write_text("".join(out))
        tmp.replace(dvc_yaml)
    return changed
