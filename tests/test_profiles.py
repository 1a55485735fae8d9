"""Profiles are overlays selected through DVC's own params mechanism: ``pilot profile`` turns an overlay into
``dvc exp run -S`` options that reproduce it exactly, and a paper-profile experiment leaves params.yaml alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from conftest import BIN, project_copy, run_cmd
from typer.testing import CliRunner

from flows.cli import app
from pilotcore.stages.project import load_params, overlaid, read_yaml


def _apply_set_options(raw: dict, lines: list[str]) -> dict:  # type: ignore[type-arg]
    """What ``dvc exp run -S params.yaml:a.b=value`` does to params.yaml, for the values pilot profile prints."""
    out = json.loads(json.dumps(raw))
    for line in lines:
        flag, assignment = line.split(" ", 1)
        assert flag == "-S" and assignment.startswith("params.yaml:")
        key, value = assignment[len("params.yaml:"):].split("=", 1)
        *parents, leaf = key.split(".")
        node = out
        for name in parents:
            node = node[name]
        node[leaf] = json.loads(value)
    return out


@pytest.mark.unit
def test_the_printed_options_reproduce_the_overlay(repo_root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(repo_root)
    result = CliRunner().invoke(app, ["profile", "params-paper.yaml"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert all(" " not in line.split(" ", 1)[1] for line in lines)  # one shell word each
    base = dict(read_yaml(repo_root / "params.yaml"))
    assert _apply_set_options(base, lines) == overlaid(base, read_yaml(repo_root / "params-paper.yaml"))


@pytest.mark.unit
def test_a_profile_that_adds_keys_is_reproduced_by_dvcs_own_overrides(repo_root: Path, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """params-fmu.yaml adds keys params.yaml lacks (the FMU's parameters): they are printed as ``+key=value``, and
    DVC's override of params.yaml with the printed options gives the overlay exactly."""
    from dvc.utils.hydra import apply_overrides

    monkeypatch.chdir(repo_root)
    result = CliRunner().invoke(app, ["profile", "params-fmu.yaml"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert any(line.startswith("-S params.yaml:+aircraft.updated_target.parameters.") for line in lines)
    copy = tmp_path / "params.yaml"
    copy.write_text((repo_root / "params.yaml").read_text())
    apply_overrides(str(copy), [line.split(" ", 1)[1].removeprefix("params.yaml:") for line in lines])
    base = dict(read_yaml(repo_root / "params.yaml"))
    assert read_yaml(copy) == overlaid(base, read_yaml(repo_root / "params-fmu.yaml"))


@pytest.mark.unit
def test_a_bad_profile_is_refused_in_one_line(tmp_path: Path, repo_root: Path) -> None:
    (tmp_path / "typo.yaml").write_text(yaml.safe_dump({"bc": {"epochz": 3}}))
    result = CliRunner().invoke(app, ["profile", str(tmp_path / "typo.yaml"), "--params",
                                      str(repo_root / "params.yaml")])
    assert result.exit_code == 2
    assert "bc.epochz: unknown key (did you mean 'epochs'?)" in result.output and "Traceback" not in result.output


@pytest.mark.unit
def test_an_overlay_merges_mappings_and_replaces_lists() -> None:
    base = {"sweep": {"grid": {"vt_fps": [700.0, 750.0], "h_ft": [15000.0]}, "chunks": 2}}
    over = {"sweep": {"grid": {"vt_fps": [600.0]}}}
    assert overlaid(base, over) == {"sweep": {"grid": {"vt_fps": [600.0], "h_ft": [15000.0]}, "chunks": 2}}
    assert base["sweep"]["grid"]["vt_fps"] == [700.0, 750.0]  # the base is not changed


@pytest.mark.system
def test_a_profile_experiment_runs_in_a_temporary_workspace(repo_root: Path, tmp_path: Path) -> None:
    """``dvc exp run --temp $(pilot profile params-paper.yaml) trim``: the trim stage on the paper's 7 x 8 grid,
    recorded as an experiment; the workspace's params.yaml and dvc.lock are untouched."""
    work = project_copy(repo_root, tmp_path)
    run_cmd([str(BIN / "dvc"), "pull", "-q", "datasets.dvc"], work)
    before = {name: (work / name).read_bytes() for name in ("params.yaml", "dvc.lock")}
    options = run_cmd([str(BIN / "pilot"), "profile", "params-paper.yaml"], work).split()
    run_cmd([str(BIN / "dvc"), "exp", "run", "--temp", "--name", "paper-trim", *options, "trim"], work)
    assert {name: (work / name).read_bytes() for name in before} == before
    shown = json.loads(run_cmd([str(BIN / "dvc"), "exp", "show", "--json"], work))
    exps = [r for commit in shown for e in (commit.get("experiments") or []) for r in e["revs"]]
    (paper,) = [r for r in exps if r.get("name") == "paper-trim"]
    params = paper["data"]["params"]["params.yaml"]["data"]
    paper_grid = load_params(work / "params.yaml", work / "params-paper.yaml").sweep.grid
    assert tuple(params["sweep"]["grid"]["vt_fps"]) == paper_grid.vt_fps and len(paper_grid.points()) == 56
    assert tuple(params["sweep"]["grid"]["h_ft"]) == paper_grid.h_ft
    assert paper["data"]["metrics"]["metrics/trim.json"]["data"]["trimmed"] == 56
