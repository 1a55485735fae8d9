"""The pipeline's stages in one place: each DVC stage of dvc.yaml, the modules whose code it runs, and the code
dependencies dvc.yaml must list for it (the files of those modules' import closures, :mod:`pilotcore.closure`).

``pilot dvc-deps`` compares dvc.yaml with this and, with ``--write``, rewrites each stage's code entries in place
(data dependencies, comments and everything else are kept), so a new import can never be missing from dvc.yaml.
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
class Stage:
    """One DVC stage and the modules its command runs."""

    name: str
    """The stage's name in dvc.yaml."""
    modules: tuple[str, ...]
    """What the stage's ``pilot`` command calls: its flow module, or the library modules for the stages that run
    without a flow. The command-line parsing in ``flows.cli`` is not part of any stage's code."""

    def code(self) -> tuple[str, ...]:
        """The repository-relative files of the import closures of :attr:`modules`, sorted."""
        return tuple(sorted({f for module in self.modules for f in closure_files(module)}))


STAGES = (
    Stage("trim", ("pilotcore.stages.trim",)),
    Stage("references", ("pilotcore.maneuvers.reference",)),
    Stage("demo_figures", ("pilotcore.evaluate.figures", "pilotcore.data.demos")),
    Stage("sweep", ("flows.sweep",)),
    Stage("bc", ("flows.bc",)),
    Stage("cdagger", ("flows.cdagger",)),
    Stage("dagger", ("flows.cdagger",)),
    Stage("tl", ("flows.tl",)),
    Stage("adapt", ("flows.adapt",)),
    Stage("report", ("pilotcore.stages.report",)),
)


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
