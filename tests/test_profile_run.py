"""``pilot profile-run``: a profile with one seed as a real temporary DVC experiment on a small pipeline; its
tables, metrics and run record (command, machine, stage times, peak memory) copied out of the experiment."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from flows.experiments import STAGE_LINE, run_profile, stage_times, write_run

STAGE = """import json, os, sys, time, yaml
p = yaml.safe_load(open("params.yaml"))
s = p["cdagger"]["seed"]
assert all(p[k]["seed"] == s for k in ("bc", "tl", "adapt"))
blob = bytearray(p["work"]["megabytes"] * 2**20)  # held while it sleeps: the peak memory sees it
time.sleep(1.5)
os.makedirs("metrics", exist_ok=True)
os.makedirs("reports", exist_ok=True)
json.dump({"split_s": {"final": {"pqr_mse": 0.001 * (1 + s), "megabytes": len(blob) // 2**20}}},
          open("metrics/cdagger.json", "w"))
open("reports/results.md", "w").write(f"# Results\\n\\nseed {s}, {p['work']['megabytes']} MB\\n")
"""


def _git(cwd: Path, *args: str) -> None:
    subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True)


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    root.mkdir()
    (root / "stage.py").write_text(STAGE)
    params = {k: {"seed": 0} for k in ("bc", "cdagger", "tl", "adapt")} | {"work": {"megabytes": 1}}
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    (root / "params-big.yaml").write_text(yaml.safe_dump({"work": {"megabytes": 300}}))
    (root / "dvc.yaml").write_text(yaml.safe_dump({"stages": {
        "prepare": {"cmd": f"{sys.executable} -c \"open('prepared.txt', 'w').write('x')\"",
                    "outs": [{"prepared.txt": {"cache": False}}]},
        "learn": {"cmd": f"{sys.executable} stage.py", "deps": ["stage.py", "prepared.txt"],
                  "params": ["bc.seed", "cdagger.seed", "tl.seed", "adapt.seed", "work.megabytes"],
                  "metrics": [{"metrics/cdagger.json": {"cache": False}}],
                  "outs": [{"reports/results.md": {"cache": False}}]}}}))
    _git(root, "init", "-q")
    _git(root, "config", "user.email", "test@example.com")
    _git(root, "config", "user.name", "test")
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=root, check=True)
    subprocess.run([sys.executable, "-m", "dvc", "repro", "-q"], cwd=root, check=True, capture_output=True)
    _git(root, "add", "-A")
    _git(root, "commit", "-qm", "pipeline")
    return root


def test_dvc_stage_announcements_are_read() -> None:
    assert STAGE_LINE.search("Running stage 'sweep':").group(2) == "sweep"  # type: ignore[union-attr]
    assert STAGE_LINE.search("Stage 'trim' didn't change, skipping").group(1) == "Stage"  # type: ignore[union-attr]
    assert STAGE_LINE.search("Reproducing experiment 'paper-seed-0'") is None
    rows = stage_times([(0.0, "sweep", True), (5.0, "trim", False), (5.5, "bc", True)], end=9.0)
    assert [(r["stage"], r["ran"], r["wall_s"]) for r in rows] == [("sweep", True, 5.0), ("trim", False, 0.5),
                                                                   ("bc", True, 3.5)]


@pytest.mark.integration
def test_profile_run_records_tables_metrics_and_times(repo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(repo)
    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    out = repo / "reports" / "big-profile" / "seed-1"
    settings = ["-S", "params.yaml:work.megabytes=300"]
    record = run_profile(Path("params-big.yaml"), 1, out, settings, repo, command="pilot profile-run x --seed 1")
    assert record["experiment"] == "big-seed-1"
    assert json.loads((out / "metrics" / "cdagger.json").read_text())["split_s"]["final"] == {
        "pqr_mse": 0.002, "megabytes": 300}
    assert "seed 1, 300 MB" in (out / "results.md").read_text()
    run = json.loads((out / "run.json").read_text())
    stages = {row["stage"]: row for row in run["stages"]}
    assert stages["prepare"]["ran"] is False and stages["learn"]["ran"] is True
    assert stages["learn"]["wall_s"] >= 1.5
    assert 0.3 <= run["peak_memory_gib"] < 4.0  # the stage held 300 MB
    assert run["machine"]["cores"] >= 1 and run["machine"]["cpu"]
    page = (out / "run.md").read_text()
    assert "pilot profile-run x --seed 1" in page and "| learn | yes |" in page
    # the workspace's params and results are untouched: the run was a temporary experiment
    assert yaml.safe_load((repo / "params.yaml").read_text())["cdagger"]["seed"] == 0
    assert "seed 0, 1 MB" in (repo / "reports" / "results.md").read_text()
    # commits made while a run goes on do not lose it: its experiment is found on the commit it ran on
    (repo / "notes.md").write_text("a later commit\n")
    _git(repo, "add", "notes.md")
    _git(repo, "commit", "-qm", "later")
    write_run(dict(record), repo / "again", repo)
    assert json.loads((repo / "again" / "metrics" / "cdagger.json").read_text())["split_s"]["final"]["pqr_mse"] == 0.002


def _seed(folder: Path, seed: int, split_s_grid: float, tl_completed: bool) -> None:
    run = {"wall_s": 3000.0 + seed, "peak_memory_gib": 2.5, "machine": {"cpu": "Some CPU", "cores": 2},
           "stages": [{"stage": "sweep", "ran": seed == 0, "wall_s": 60.0 if seed == 0 else 0.0},
                      {"stage": "cdagger", "ran": True, "wall_s": 1200.0}]}
    final = {m: {"final": {"iteration": 2, "pqr_mse": 0.001, "completion_rate": grid}}
             for m, grid in (("split_s", split_s_grid), ("chandelle", 1.0))}
    tl = {m: {"tl": {"pqr_mse": 0.004, "completed": tl_completed}} for m in ("split_s", "chandelle")}
    (folder / f"seed-{seed}" / "metrics").mkdir(parents=True)
    (folder / f"seed-{seed}" / "run.json").write_text(json.dumps(run))
    (folder / f"seed-{seed}" / "metrics" / "cdagger.json").write_text(json.dumps(final))
    (folder / f"seed-{seed}" / "metrics" / "tl.json").write_text(json.dumps(tl))


def test_profile_report_counts_the_seeds_that_meet_the_papers_numbers(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from flows.cli import app

    folder = tmp_path / "paper-profile"
    _seed(folder, 0, split_s_grid=0.95, tl_completed=True)
    _seed(folder, 1, split_s_grid=0.5, tl_completed=False)
    result = CliRunner().invoke(app, ["profile-report", str(folder)])
    assert result.exit_code == 0, result.output
    page = (folder / "summary.md").read_text()
    # Split-S: 95 % of the grid meets the 90 % goal in seed 0, 50 % misses it in seed 1
    assert "| split_s | 1 of 2 seeds | 1 of 2 seeds |" in page
    assert "| chandelle | 2 of 2 seeds | 1 of 2 seeds |" in page  # TL's 0.004 is under the paper's 0.0226
    assert "| 1 | Some CPU, 2 cores | 50.0 min | 2.50 GiB | 0.0 (cached) | 20.0 |" in page
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["held"]["split_s"] == {"cdagger_meets": 1, "tl_meets": 1}
    # the Split-S TL at 0.004 is within the paper's 0.0052 only when it also completes
    assert summary["rows"]["split_s"]["1"]["tl_meets"] is False


def test_profile_report_without_runs_is_one_line(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from flows.cli import app

    result = CliRunner().invoke(app, ["profile-report", str(tmp_path)])
    assert result.exit_code == 2
    assert "no seed-<n>/run.json" in result.output and "Traceback" not in result.output


@pytest.mark.integration
def test_a_failing_profile_run_is_one_error_and_writes_nothing(repo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pilotcore.errors import PilotcoreError

    monkeypatch.chdir(repo)
    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    out = repo / "reports" / "big-profile" / "seed-2"
    with pytest.raises(PilotcoreError, match="dvc exp run failed"):  # the stage cannot hold -1 MB
        run_profile(Path("params-big.yaml"), 2, out, ["-S", "params.yaml:work.megabytes=-1"], repo)
    assert not out.exists()


@pytest.mark.parametrize(("args", "message"), [
    (["profile-run", "no-such-profile.yaml"], "no-such-profile.yaml: no such profile file"),
    (["profile-run", "params-paper.yaml", "--seed", "-1"], "--seed: must be 0 or more"),
    (["bench", "cdagger", "--flight-seconds", "0"], "--flight-seconds: must be more than 0.1"),
    (["bench", "cdagger", "--profile", "nope.yaml"], "--profile: nope.yaml: no such profile file"),
])
def test_bad_profile_run_and_bench_input_is_one_line(repo_root: Path, monkeypatch: pytest.MonkeyPatch,
                                                     args: list[str], message: str) -> None:
    from typer.testing import CliRunner

    from flows.cli import app

    monkeypatch.chdir(repo_root)
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output
