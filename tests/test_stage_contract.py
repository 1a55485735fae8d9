"""Every stage of ``pilotcore/stages/`` has one shape: ``run(project, inputs) -> <Stage>Result`` (frozen, typed, with
its metrics view), ``write(project, result, outputs)``, per-maneuver stages ``run_maneuver`` alike; and every flow
only sequences them."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import typing
from pathlib import Path

import pytest
import yaml

from pilotcore.stages.project import ProjectParams

pytestmark = pytest.mark.unit

STAGES = {  # module: (inputs, outputs, result, per-maneuver result or None)
    "trim": ("TrimInputs", "TrimOutputs", "TrimGridResult", None),
    "sweep": ("SweepInputs", "SweepOutputs", "SweepResult", None),
    "bc": ("BCInputs", "BCOutputs", "BCResult", "BCManeuver"),
    "cdagger": ("CDaggerInputs", "CDaggerOutputs", "CDaggerResult", "CDaggerManeuver"),
    "tl": ("TLInputs", "TLOutputs", "TLResult", "TLManeuver"),
    "adapt": ("AdaptInputs", "AdaptOutputs", "AdaptResult", "AdaptManeuver"),
    "report": ("ReportInputs", "ReportOutputs", "ReportResult", None),
}
WITHOUT_PARAMS = {"report"}
"""Stages that read no section of params.yaml: their run and write take no project."""
FLOWS = ("sweep", "bc", "cdagger", "tl", "adapt")


def _frozen_dataclass(cls: type) -> bool:
    return dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen  # type: ignore[attr-defined]


@pytest.mark.parametrize("name", sorted(STAGES))
def test_each_stage_has_run_and_write_over_typed_frozen_values(name: str) -> None:
    module = importlib.import_module(f"pilotcore.stages.{name}")
    inputs, outputs, result, per_maneuver = (getattr(module, n) if n else None for n in STAGES[name])
    for cls in (inputs, outputs, result, per_maneuver):
        assert cls is None or _frozen_dataclass(cls), f"{name}: {cls} is not a frozen dataclass"
    assert callable(getattr(result, "metrics", None)), f"{name}: {result.__name__} has no metrics view"
    project = [] if name in WITHOUT_PARAMS else ["project"]
    run = typing.get_type_hints(module.run)
    assert list(inspect.signature(module.run).parameters) == [*project, "inputs"]
    assert run.get("project", ProjectParams) is ProjectParams and run["inputs"] is inputs and run["return"] is result
    write = typing.get_type_hints(module.write)
    assert list(inspect.signature(module.write).parameters) == [*project, "result", "outputs"]
    assert write.get("project", ProjectParams) is ProjectParams
    assert write["result"] is result and write["outputs"] is outputs
    if per_maneuver is not None:
        hints = typing.get_type_hints(module.run_maneuver)
        assert list(inspect.signature(module.run_maneuver).parameters)[:3] == ["project", "maneuver_id", "inputs"]
        assert hints["inputs"] is inputs and hints["return"] is per_maneuver
        assert callable(getattr(per_maneuver, "metrics", None)), f"{name}: {per_maneuver.__name__} has no metrics"


def test_a_stage_without_params_has_none_in_dvc_yaml(repo_root: Path) -> None:
    stages = yaml.safe_load((repo_root / "dvc.yaml").read_text())["stages"]
    assert all(not stages[name].get("params") for name in WITHOUT_PARAMS)


def _calls(tree: ast.AST) -> set[str]:
    return {ast.unparse(node.func) for node in ast.walk(tree) if isinstance(node, ast.Call)}


@pytest.mark.parametrize("name", FLOWS)
def test_each_flow_only_sequences_its_stage(repo_root: Path, name: str) -> None:
    """A flow calls its stage's run (or run_maneuver / run_chunk) and write; it writes no file itself and shapes
    no metrics (no dict built from a result's fields)."""
    tree = ast.parse((repo_root / "flows" / f"{name}.py").read_text())
    calls = _calls(tree)
    assert f"{name}.write" in calls, f"flows/{name}.py never calls {name}.write"
    assert calls & {f"{name}.run", f"{name}.run_maneuver", f"{name}.run_chunk"}, f"flows/{name}.py runs no stage"
    assert not calls & {"write_json", "write_parquet", "write_recording", "atomic_path", "open"}, calls
    writers = {f"{name}.write"} | {f.name for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)
                                   and any(isinstance(r, ast.Return) and r.value is not None
                                           and f"{name}.write(" in ast.unparse(r.value) for r in ast.walk(f))}
    flows = [f for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)
             and any(ast.unparse(d).startswith("flow(") for d in f.decorator_list)]
    assert flows, f"flows/{name}.py defines no flow"
    for function in flows:  # what the flow returns is what the stage's write returned: the metrics, unshaped
        returned = {ast.unparse(r.value) for r in ast.walk(function) if isinstance(r, ast.Return) and r.value}
        assigned = {ast.unparse(t): ast.unparse(a.value.func) for a in ast.walk(function) if isinstance(a, ast.Assign)
                    and isinstance(a.value, ast.Call) for t in a.targets}
        assert returned and all(assigned.get(r) in writers for r in returned), (function.name, returned, assigned)
