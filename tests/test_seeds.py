"""Seeds as DVC experiments (a real ``dvc exp run --temp`` on a small pipeline), and the aggregation."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from flows.cli import app
from flows.experiments import experiment_refs, run_seeds, seed_metrics
from pilotcore.errors import PilotcoreError
from pilotcore.stages.seeds import (
    aggregate,
    claims_table,
    payload,
    report_markdown,
    rounding_table,
    runs_from_json,
    seeds_markdown,
    seeds_markdown_from_json,
    write_report,
)

STAGE = """import json, sys, yaml
p = yaml.safe_load(open("params.yaml"))
s = p["cdagger"]["seed"]
assert all(p[k]["seed"] == s for k in ("bc", "tl", "adapt"))
row = {"pqr_mse": 0.001 * (1 + s), "completed": s != 1, "completion_rate": 1.0 - 0.25 * s,
       "off_grid_completion_rate": 0.5, "grid": {"margin_min": {"heading_deg": 3.0 - s}}}
import os
os.makedirs("metrics", exist_ok=True)
json.dump({"split_s": {"final": row}}, open("metrics/cdagger.json", "w"))
"""


def _git(cwd: Path, *args: str) -> None:
    subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True)


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    (root / "metrics").mkdir(parents=True)
    (root / "stage.py").write_text(STAGE)
    (root / "params.yaml").write_text(yaml.safe_dump({k: {"seed": 0} for k in ("bc", "cdagger", "tl", "adapt")}))
    (root / "dvc.yaml").write_text(yaml.safe_dump({"stages": {"learn": {
        "cmd": f"{sys.executable} stage.py", "deps": ["stage.py"],
        "params": ["bc.seed", "cdagger.seed", "tl.seed", "adapt.seed"],
        "metrics": [{"metrics/cdagger.json": {"cache": False}}]}}}))
    _git(root, "init", "-q")
    _git(root, "config", "user.email", "test@example.com")
    _git(root, "config", "user.name", "test")
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=root, check=True)
    _git(root, "add", "-A")
    _git(root, "commit", "-qm", "pipeline")
    return root


@pytest.mark.integration
def test_seeds_run_as_dvc_experiments_resume_and_aggregate(repo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(repo)
    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    first = run_seeds([0, 1], repo)
    assert [r["ran"] for r in first] == [True, True]
    assert set(experiment_refs(repo)) == {"seed-0", "seed-1"}
    shown = json.loads(subprocess.run([sys.executable, "-m", "dvc", "exp", "show", "--json"], cwd=repo, check=True,
                                      capture_output=True, text=True).stdout)
    names = {e.get("name") for row in shown for e in (row.get("experiments") or []) for e in e.get("revs", [])}
    assert {"seed-0", "seed-1"} <= names  # what `dvc exp show` lists
    again = run_seeds([0, 1, 2], repo)  # an interrupted sweep resumes: done seeds are kept
    assert [r["ran"] for r in again] == [False, False, True]
    (repo / "notes.md").write_text("a later commit: the seeds of its parent are still found\n")
    _git(repo, "add", "notes.md")
    _git(repo, "commit", "-qm", "notes")
    commit, runs = seed_metrics(repo, [0, 1, 2])
    assert experiment_refs(repo, commit) and not experiment_refs(repo)
    assert [runs[s]["cdagger"]["split_s"]["final"]["pqr_mse"] for s in (0, 1, 2)] == pytest.approx([0.001, 0.002,
                                                                                                     0.003])
    table = aggregate(runs)
    assert table["cdagger/split_s/final/pqr_mse"] == pytest.approx({"mean": 0.002, "min": 0.001, "max": 0.003, "n": 3})
    assert table["cdagger/split_s/final/completed"] == {"holds": 2, "n": 3}
    assert table["cdagger/split_s/final/grid_margin_min.heading_deg"]["min"] == 1.0
    claims = "\n".join(claims_table(runs))
    assert "| split_s | C-DAgger completes it at the demo trim | 2 of 3 |" in claims
    assert "| split_s | C-DAgger completes >= 95 % of the grid | 1 of 3 | 50-100 % | heading +2 (+1 to +3) |" in claims
    assert "seed" in seeds_markdown(runs).lower()
    with pytest.raises(PilotcoreError, match="no experiment for seed"):
        seed_metrics(repo, [7])


@pytest.mark.unit
def test_pilot_seeds_refuses_bad_options_in_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    for args, expected in ((["--seeds", "0,one"], "--seeds: expected comma-separated integers"),
                           (["--seeds", "0", "--kernels", "avx512"],
                            "--kernels: unknown 'avx512'; known: native, avx2")):
        result = CliRunner().invoke(app, ["seeds", *args])
        assert result.exit_code == 2 and expected in result.stderr and "Traceback" not in result.output
    assert not any(tmp_path.iterdir())  # nothing run, nothing written


def _record(seed: int, scale: float) -> dict[str, Any]:
    """An evaluation record as the stages write it, with keys the seeds' tables do not read."""
    margins = {"heading_deg": 4.0 - seed, "exit_bank_deg": 2.0 * seed - 1.0, "alpha_deg": 9.0}
    return {"pqr_mse": scale * (1 + seed), "completed": seed != 1, "completion_rate": 1.0 - 0.25 * seed,
            "off_grid_completion_rate": 0.5 + 0.1 * seed, "perturbed_completion_rate": 0.75, "margins": margins,
            "grid": {"margin_min": margins, "pqr_mse_median": 0.1}, "off_grid": {"margin_min": {}},
            "recording": f"recordings/seed-{seed}.rrd", "iteration": 3}


def _runs(seeds: list[int]) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    for seed in seeds:
        maneuvers = ("split_s", "chandelle")
        out[seed] = {
            "bc": {m: {"bc": _record(seed, 0.1)} for m in maneuvers},
            "cdagger": {m: {"it1": _record(seed, 0.01), "final": _record(seed, 0.001)} for m in maneuvers},
            "dagger": {m: {"final": _record(seed, 0.002)} for m in maneuvers},
            "tl": {m: {n: _record(seed, 0.003) for n in ("zero_shot", "scratch", "tl")} for m in maneuvers},
            "adapt": {m: {**{n: _record(seed, 0.004) for n in ("tl_nominal_target", "tl", "tl_td3", "td3_scratch")},
                          "tl_td3_vs_tl_nominal": 0.8 + 0.2 * seed, "change_sweep": {"x0.5": {}}} for m in maneuvers},
        }
    return out


@pytest.mark.unit
def test_seeds_json_alone_regenerates_the_page_and_the_readme_block(tmp_path: Path) -> None:
    runs, other = _runs([2, 0, 1]), _runs([2])
    machine = {"cpu": "AMD EPYC", "cores": 2, "mode": "portable", "env": {}}
    ran = [{"seed": 2, "experiment": "seed-2", "ran": True, "wall_s": 600.0}]
    data = json.loads(json.dumps(payload([2, 0, 1], "ab" * 20, runs, ran, date="2026-12-22", machine=machine,
                                         kernels="native", other=other)))
    assert data["per_seed"]["0"]["cdagger/split_s/final/margins.heading_deg"] == 4.0
    assert "cdagger/split_s/it1/pqr_mse" not in data["per_seed"]["0"]  # only what the tables read
    assert data["machine"] == {"cpu": "AMD EPYC", "cores": 2, "mode": "portable"}
    assert seeds_markdown_from_json(data) == seeds_markdown(runs)
    assert seeds_markdown_from_json(data, claims_only=True) == seeds_markdown(runs, claims_only=True)
    assert aggregate(runs_from_json(data)) == aggregate(runs) == data["aggregate"]
    table = rounding_table(runs, other, "native")
    page = report_markdown(data)
    assert page.startswith("# Results over seeds (2026-12-22)\n\n`pilot seeds --seeds 2,0,1 --kernels native` "
                           "(`make seeds`): the experiments `seed-<n>` of commit ababababab, on AMD EPYC, 2 cores, "
                           "portable kernels; runs this time: seed-2 10.0 min. The portable kernels")
    assert page.endswith("\n".join(["", "Seed 2 again on native kernels (every stage re-run; what a change of CPU "
                                    "moves, beside what a change of seed moves):", "", *table, ""]))
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n<!-- seeds:start -->\nold\n<!-- seeds:end -->\nafter\n")
    write_report(data, tmp_path / "seeds.md", readme)
    assert (tmp_path / "seeds.md").read_text() == page
    assert json.loads((tmp_path / "seeds.json").read_text()) == data
    assert readme.read_text() == ("# x\n\n<!-- seeds:start -->\n" + seeds_markdown(runs, True)
                                  + "\n<!-- seeds:end -->\nafter\n")
    bare = tmp_path / "bare.md"
    bare.write_text("no block\n")
    with pytest.raises(PilotcoreError, match="no '<!-- seeds:start -->'"):
        write_report(data, tmp_path / "other" / "seeds.md", bare)
    assert not (tmp_path / "other").exists()  # refused before anything was written
    with pytest.raises(PilotcoreError, match="no 'per_seed'"):
        runs_from_json({"seeds": [0], "aggregate": {}})
