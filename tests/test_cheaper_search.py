"""The cheaper C-DAgger gain search and the stop rule: rows run through the policy only while their commands are
used, infeasible gains given up, every kept rollout bit for bit what the whole search flies; when iterations end."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from flows.cli import app
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.bench.cdagger import WholeBatch
from pilotcore.data.demos import Limits
from pilotcore.errors import ConfigError
from pilotcore.evaluate.coverage import fly_sets
from pilotcore.evaluate.rollout import WindowPolicyController
from pilotcore.learn import cdagger, cores
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.policy import N_FEATURES, CompositeLSTMPolicy, PolicyArchitecture, save_model
from pilotcore.maneuvers import get
from pilotcore.maneuvers.reference import load_reference, reference_path, write_references
from pilotcore.stages.project import load_params

ARCHITECTURES = {
    "quick": PolicyArchitecture(window=50, encoder_hidden=64, encoder_layers=1, decoder_hidden=32, head_hidden=(64,)),
    "two layers, 256": PolicyArchitecture(window=20, encoder_hidden=256, encoder_layers=2, decoder_hidden=128,
                                          head_hidden=(256, 128)),
}


@pytest.mark.unit
@pytest.mark.parametrize("name", list(ARCHITECTURES))
def test_a_subset_of_rows_gets_the_bits_of_the_whole_batch(name: str) -> None:
    torch.manual_seed(0)
    arch = ARCHITECTURES[name]
    policy = TorchPolicy(CompositeLSTMPolicy(arch, np.zeros(N_FEATURES), np.ones(N_FEATURES)))
    rng = np.random.default_rng(0)
    for n in (9, 17, 22, 54, 55):
        windows = rng.normal(size=(n, arch.window + 1, 18))
        whole = policy(windows)
        for share in (0.1, 0.5, 0.9):
            rows = np.flatnonzero(rng.random(n) < share)
            if len(rows) == 0:
                continue
            assert np.array_equal(policy.rows(windows, rows), whole[rows]), (n, rows.tolist())
    # The layout saves rows only where it can: never for a batch under 8, never more rows than the batch.
    assert cores.row_subset_layout(7, np.arange(3)) is None
    assert cores.row_subset_layout(54, np.arange(53)) is None
    stack, size = cores.row_subset_layout(54, np.array([0, 5, 53]))  # type: ignore[misc]
    assert size == 8 and stack[:2].tolist() == [0, 5] and stack[8:].tolist() == [52, 53]


@pytest.fixture(scope="module")
def flight(repo_root: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """The project, the Split-S reference, and an untrained learner that holds about neutral commands: it departs
    between 10 and 15 s from every trim, and the largest gain, which lets it fly most, is infeasible."""
    project = load_params(repo_root / "params.yaml")
    refs = tmp_path_factory.mktemp("references")
    write_references(sorted((repo_root / "datasets" / "demos").glob("split_s*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    reference = load_reference(reference_path(refs, project.sweep.demo_trim, "split_s"))
    torch.manual_seed(3)
    arch = PolicyArchitecture(window=20, encoder_hidden=16, encoder_layers=1, decoder_hidden=8, head_hidden=(16,))
    model = CompositeLSTMPolicy(arch, np.zeros(N_FEATURES), np.ones(N_FEATURES))
    with torch.no_grad():
        model.head[-1].weight.mul_(0.05)
        model.head[-1].bias.copy_(torch.tensor([0.5, 0.0, 0.0, 0.0]))
    settings = cdagger.Settings(project.cdagger, project.bc, project.ndi, project.evaluate, project.fleet)
    return settings, reference, model, refs


@pytest.mark.integration
def test_the_cheaper_search_keeps_the_choice_and_the_data(flight) -> None:  # type: ignore[no-untyped-def]
    settings, reference, model, _ = flight
    points = [(750.0, 15000.0), (600.0, 10000.0), (700.0, 12000.0)]
    gains = (0.1, 0.35, 1.0)
    whole = cdagger.fly_candidates(settings, WholeBatch(TorchPolicy(model)), reference, get("split_s"), points, gains,
                                   give_up=False)["candidates"]
    cheap = cdagger.fly_candidates(settings, TorchPolicy(model), reference, get("split_s"), points, gains)["candidates"]
    assert [c["feasible"] for c in whole] == [c["feasible"] for c in cheap]
    given_up = [c["gain"] for c in cheap if c["given_up"]]
    assert given_up, "the untrained learner was meant to make a gain infeasible"
    assert 0.1 not in given_up  # the most cautious gain's rollouts are the data when none is feasible
    for before, after in zip(whole, cheap, strict=True):
        if after["given_up"]:  # flown as before up to where it was given up (or ended as before)
            assert not after["feasible"] and after["lambda_sum"] <= before["lambda_sum"]
            for b, a in zip(before["rollouts"], after["rollouts"], strict=True):
                assert a.terminated_reason.startswith("given up") or a.terminated_reason == b.terminated_reason
                assert len(a.table) <= len(b.table) and np.array_equal(a.table, b.table[: len(a.table)])
            assert sum(len(r.table) for r in after["rollouts"]) < sum(len(r.table) for r in before["rollouts"])
            continue
        assert before["lambda_sum"] == after["lambda_sum"]
        for x, y in zip(before["tables"], after["tables"], strict=True):
            assert np.array_equal(x, y)
    chosen = [cdagger.choose_gain(gains, np.array([c["lambda_sum"] for c in run]),
                                  np.array([c["feasible"] for c in run])) for run in (whole, cheap)]
    assert chosen[0] == chosen[1]


@pytest.mark.integration
def test_the_evaluation_skips_ended_rows_bit_for_bit(flight) -> None:  # type: ignore[no-untyped-def]
    settings, reference, model, _ = flight
    grid = [(750.0, 15000.0), (600.0, 10000.0), (700.0, 12000.0), (900.0, 20000.0)]
    sets = [fly_sets(make_aircraft("source", settings.fleet), WindowPolicyController(policy, 0.05), reference,
                     get("split_s"), settings.evaluate, grid, grid[0])
            for policy in (WholeBatch(TorchPolicy(model)), TorchPolicy(model))]
    ended = [len(r.table) for runs in sets[1].values() for r in runs if r.terminated_reason]
    assert len(set(ended)) > 2  # rows end at different times: the later ones fly on beside the skipped ones
    for name, runs in sets[0].items():
        for before, after in zip(runs, sets[1][name], strict=True):
            assert np.array_equal(before.table, after.table) and before.terminated_reason == after.terminated_reason


def _record(k: int, completion: float, pqr: float) -> dict[str, Any]:
    return {"iteration": k, "completion_rate": completion, "pqr_mse": pqr}


@pytest.mark.unit
def test_the_stop_rule() -> None:
    rule = cdagger.CDaggerConfig(iterations=8, stop_completion=0.9)
    bc = _record(0, 0.0, 0.2)
    # The quick profile's Chandelle: the grid complete at iteration 5; iteration 6 gains nothing on it.
    history = [bc, _record(1, 0.11, 0.0016), _record(2, 0.56, 0.00078), _record(3, 0.89, 0.00074),
               _record(4, 0.89, 0.00063), _record(5, 1.0, 0.00052)]
    assert cdagger.stop_reason(history, rule) == ""  # at the goal, but a gain on iteration 4
    history.append(_record(6, 1.0, 0.00054))
    assert cdagger.stop_reason(history, rule) == ("stop rule: grid completion 100% >= 90% and no gain on "
                                                  "iteration 5")
    assert cdagger.stop_reason(history, cdagger.CDaggerConfig(iterations=8)) == ""  # off by default
    # Below the goal the iterations carry on, gain or not, up to the cap.
    short = [bc, _record(1, 0.5, 0.01), _record(2, 0.4, 0.02)]
    assert cdagger.stop_reason(short, rule) == ""
    assert cdagger.stop_reason(short, cdagger.CDaggerConfig(iterations=2, stop_completion=0.9)) == "cap: 2 iterations"
    converged = [bc, {**_record(1, 0.0, 0.1), "converged": True, "e_pqr_rps": 0.0005}]
    assert cdagger.stop_reason(converged, rule).startswith("e_pqr 0.0005 rad/s below")


@pytest.mark.unit
def test_a_stop_completion_outside_0_1_is_refused(repo_root: Path, tmp_path: Path) -> None:
    text = (repo_root / "params.yaml").read_text()
    assert "  stop_completion: 0.0\n" in text
    text = text.replace("  stop_completion: 0.0\n", "  stop_completion: 90\n")
    (tmp_path / "params.yaml").write_text(text)
    with pytest.raises(ConfigError, match=r"cdagger.stop_completion: must be in \[0, 1\]"):
        load_params(tmp_path / "params.yaml")


@pytest.mark.integration
def test_bench_flies_a_finished_runs_iterations_before_and_after(flight, repo_root: Path,  # type: ignore[no-untyped-def]
                                                                 tmp_path: Path) -> None:
    _, _, model, refs = flight
    raw = yaml.safe_load((repo_root / "params.yaml").read_text())
    raw["sweep"]["grid"] = {"vt_fps": [700.0, 750.0], "h_ft": [15000.0]}
    raw["cdagger"].update(gain_candidates=[0.1, 1.0], max_train_windows=200)
    raw["evaluate"].update(off_grid_trims=1, perturbed_starts=2)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    save_model(model, tmp_path / "bc" / "split_s", {})
    save_model(model, tmp_path / "models" / "split_s" / "iter_1",
               {"iteration": {"training": {"epochs_run": 2}, "train_windows_used": 200}})
    args = ["bench", "cdagger", "--maneuver", "split_s", "--references", str(refs), "--params",
            str(tmp_path / "params.yaml"), "--bc-models", str(tmp_path / "bc")]
    result = CliRunner().invoke(app, [*args, "--iterations-of", str(tmp_path / "models"), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    row = out["iterations"][0]
    assert out["identical"] and row["iteration"] == 1 and row["given_up"] == 1 and row["feasible"] == 1
    assert row["training_s"] > 0  # what the search saves is the benchmark's to measure, not a test's
    empty = CliRunner().invoke(app, [*args, "--iterations-of", str(tmp_path / "nothing")])
    assert empty.exit_code == 2  # bad input
    assert "--iterations-of" in empty.stderr and "no finished iterations" in empty.stderr
