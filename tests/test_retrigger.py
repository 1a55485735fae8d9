"""What a parameter change re-runs, read from real DVC on a copy of the project (dvc.lock as committed)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from conftest import BIN, project_copy, run_cmd

pytestmark = pytest.mark.system


def _param_changed(work: Path) -> set[str]:
    """Stages whose params.yaml keys differ from dvc.lock (outputs absent in the copy are ignored)."""
    status = json.loads(run_cmd([str(BIN / "dvc"), "status", "--json"], work) or "{}")
    changed = set()
    for stage, entries in status.items():
        for entry in entries:
            if isinstance(entry, dict) and "params.yaml" in entry.get("changed deps", {}):
                changed.add(stage.split(":")[-1])
    return changed


def _descendants(work: Path, stages: set[str]) -> set[str]:
    dvc = yaml.safe_load((work / "dvc.yaml").read_text())["stages"]
    outs = {name: {next(iter(o)) if isinstance(o, dict) else o for o in s.get("outs", []) + s.get("metrics", [])}
            for name, s in dvc.items()}
    found = set(stages)
    grew = True
    while grew:
        grew = False
        for name, s in dvc.items():
            if name not in found and any(str(d) in outs[f] for f in found for d in s.get("deps", [])):
                found.add(name)
                grew = True
    return found


def test_updated_target_change_reruns_only_adapt_and_what_follows(repo_root: Path, tmp_path: Path) -> None:
    work = project_copy(repo_root, tmp_path)
    assert _param_changed(work) == set()
    params = yaml.safe_load((work / "params.yaml").read_text())
    params["aircraft"]["updated_target"]["empty_weight_lbf"] = 23000.0
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    assert _param_changed(work) == {"adapt"}
    assert _descendants(work, {"adapt"}) == {"adapt", "report"}


def test_grid_change_reruns_the_sweep_and_everything_downstream(repo_root: Path, tmp_path: Path) -> None:
    work = project_copy(repo_root, tmp_path)
    params = yaml.safe_load((work / "params.yaml").read_text())
    params["sweep"]["grid"]["vt_fps"] = [*params["sweep"]["grid"]["vt_fps"], 850.0]
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    direct = _param_changed(work)
    assert {"trim", "sweep", "bc", "cdagger", "dagger"} == direct
    assert _descendants(work, direct) == {"trim", "sweep", "bc", "cdagger", "dagger", "tl", "adapt", "report"}
