"""Seeds as DVC experiments (a real ``dvc exp run --temp`` on a small pipeline), and the aggregation."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from flows.cli import app
from flows.experiments import experiment_refs, run_seeds, seed_metrics
from pilotcore.errors import PilotcoreError
from pilotcore.stages.seeds import aggregate, claims_table, seeds_markdown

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
