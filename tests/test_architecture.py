"""The house rules: no import cycle, no pilotcore import hidden in a function, dvc.yaml's code deps equal to each
stage's import closure (and a removed dep is caught). The layers themselves are import-linter's contract in
pyproject.toml, run by ``make test``."""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import grimp
import pytest
import yaml

from flows import registry
from pilotcore.closure import closure_files

pytestmark = pytest.mark.unit


def test_pilotcore_has_no_import_cycle() -> None:
    graph = grimp.build_graph("pilotcore", "flows", cache_dir=None)
    modules = sorted(graph.modules)
    for module in modules:
        for imported in graph.find_modules_directly_imported_by(module):
            # a cycle through this edge is a path back from the imported module
            assert not graph.chain_exists(imported, module), (module, imported,
                                                               graph.find_shortest_chain(imported, module))


def test_no_pilotcore_import_inside_a_function(repo_root: Path) -> None:
    found = []
    for path in sorted((repo_root / "pilotcore").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                for inner in ast.walk(node):
                    if isinstance(inner, ast.ImportFrom) and (inner.module or "").startswith("pilotcore"):
                        found.append(f"{path.relative_to(repo_root)}:{inner.lineno} {inner.module}")
    assert found == []


def test_dvc_yaml_stages_are_the_registry(repo_root: Path) -> None:
    stages = yaml.safe_load((repo_root / "dvc.yaml").read_text())["stages"]
    assert sorted(stages) == sorted(s.name for s in registry.STAGES)


def test_dvc_yaml_code_deps_equal_the_import_closures(repo_root: Path) -> None:
    assert registry.differences(repo_root / "dvc.yaml") == {}


def test_a_removed_code_dep_is_caught_and_written_back(repo_root: Path, tmp_path: Path) -> None:
    copy = tmp_path / "dvc.yaml"
    shutil.copy(repo_root / "dvc.yaml", copy)
    text = copy.read_text()
    line = "      - pilotcore/learn/cores.py\n"
    assert line in text
    copy.write_text(text.replace(line, "", 1))
    found = registry.differences(copy)
    assert list(found) == ["bc"] and found["bc"] == {"missing": ["pilotcore/learn/cores.py"], "extra": []}
    assert registry.write(copy) == ["bc"]
    assert copy.read_text() == text


def test_an_unimported_code_dep_is_caught(repo_root: Path, tmp_path: Path) -> None:
    copy = tmp_path / "dvc.yaml"
    text = (repo_root / "dvc.yaml").read_text()
    copy.write_text(text.replace("      - pilotcore/stages/report.py\n",
                                 "      - pilotcore/stages/report.py\n      - pilotcore/learn/residual.py\n", 1))
    assert registry.differences(copy) == {"report": {"missing": [], "extra": ["pilotcore/learn/residual.py"]}}


def test_the_completion_criteria_are_code_of_every_stage_that_flies() -> None:
    """The criteria decide what enters the lake and what counts as completed: a change re-runs those stages."""
    for stage in registry.STAGES:
        if stage.name in ("sweep", "bc", "cdagger", "dagger", "tl", "adapt"):
            assert "pilotcore/maneuvers/__init__.py" in stage.code(), stage.name


def test_a_stage_closure_stops_at_the_params_parser() -> None:
    """The sweep runs no learning code: the config classes params.yaml's parser imports are not its code."""
    files = closure_files("flows.sweep")
    assert "pilotcore/stages/project.py" in files
    assert not any(f.startswith("pilotcore/learn/") and f not in ("pilotcore/learn/__init__.py",
                                                                  "pilotcore/learn/checkpoint.py") for f in files)
