"""Confidence-DAgger: the switching rule, the gain choice, e_pqr, and resuming an interrupted run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pilotcore.config import GridConfig, load_params
from pilotcore.data.demos import Limits
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.learn import bc, cdagger, sweep
from pilotcore.learn.policy import PolicyArchitecture, load_model, save_model
from pilotcore.maneuvers.reference import write_references


def test_switching_rule_with_floor() -> None:
    ref = np.array([[0.5, 0.0, 0.2], [0.5, 0.0, 0.2], [0.5, 0.0, 0.2]])
    omega = np.array([[0.55, 0.005, 0.21], [0.70, 0.0, 0.2], [0.5, 0.03, 0.2]])
    lam = cdagger.switching(omega, ref, gain=np.array([0.2, 0.2, 0.2]), floor=0.05)
    # Bands at c_g 0.2: P 0.1, Q 0.2 * floor = 0.01 (the reference is 0), R 0.04. Row 0 tracks; row 1 misses P
    # by 0.2; row 2 misses the zero Q reference by 0.03. A larger gain tolerates both.
    assert lam.tolist() == [1.0, 0.0, 0.0]
    lam = cdagger.switching(omega, ref, gain=np.array([1.0, 1.0, 1.0]), floor=0.05)
    assert lam.tolist() == [1.0, 1.0, 1.0]


def test_gain_choice_maximises_lambda_among_the_stable() -> None:
    gains = (0.1, 0.5, 1.0)
    assert cdagger.choose_gain(gains, np.array([10.0, 50.0, 90.0]), np.array([True, True, False])) == 1
    assert cdagger.choose_gain(gains, np.array([10.0, 50.0, 90.0]), np.array([False, False, False])) == 0


def test_e_pqr_is_the_mean_absolute_rate_error() -> None:
    table = np.zeros((4, N_OBSERVATION_COLUMNS + 4))
    table[:, ObsIndex.P_RPS] = 0.3  # |dP| = 0.3, dQ = dR = 0
    assert cdagger.e_pqr([table]) == pytest.approx(0.1)


def test_stable_set_flags_what_it_should() -> None:
    obs = np.zeros((3, N_OBSERVATION_COLUMNS))
    obs[:, ObsIndex.VT_FPS], obs[:, ObsIndex.H_FT], obs[:, ObsIndex.NZ_G] = 700.0, 15000.0, 1.0
    obs[1, ObsIndex.ALPHA_RAD] = np.radians(35.0)
    obs[2, ObsIndex.NZ_G] = 12.0
    assert cdagger.StableSet().violated(obs).tolist() == [False, True, True]


@pytest.fixture(scope="module")
def setup(repo_root: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    base = load_params(repo_root / "params.yaml")
    out = tmp_path_factory.mktemp("cdagger")
    refs = out / "references"
    write_references(sorted((repo_root / "datasets" / "demos").glob("chandelle*.parquet")), refs, base.references,
                     Limits(sample_dt_s=base.demos.sample_dt_s, min_samples=base.demos.min_samples))
    grid = GridConfig(vt_fps=(700.0, 750.0), h_ft=(15000.0,))
    tiny = PolicyArchitecture(window=20, encoder_hidden=16, encoder_layers=1, decoder_hidden=8, head_hidden=(16,))
    project = dataclasses.replace(
        base, sweep=dataclasses.replace(base.sweep, grid=grid, chunks=1, maneuvers=("chandelle",)),
        bc=dataclasses.replace(base.bc, architecture=tiny, epochs=2, threads=1),
        cdagger=dataclasses.replace(base.cdagger, iterations=2, epochs_per_iteration=1, gain_candidates=(0.2, 1.0),
                                    epsilon_pqr_rps=1e-6))
    chunk = sweep.chunks(project)[0]
    rollouts = sweep.run_chunk(project, chunk, sweep.load_reference(sweep.reference_path(refs, project, "chandelle")))
    sweep.write_lake(project, {"chandelle": rollouts}, out / "lake", out / "m.json", out / "r.md", out / "s.rrd", refs)
    model, card = bc.train_policy(out / "lake", "chandelle", project.bc)
    save_model(model, out / "bc" / "chandelle", card)
    return project, out, refs


def test_interrupted_run_resumes_with_identical_results(setup, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    project, out, refs = setup
    args = (project, "chandelle", out / "bc" / "chandelle", out / "lake", refs)
    straight = cdagger.run_maneuver(*args, tmp_path / "a" / "data", tmp_path / "a" / "models")
    # "Interrupted" after iteration 1, then the full run resumes from what iteration 1 left on disk.
    cdagger.run_maneuver(*args, tmp_path / "b" / "data", tmp_path / "b" / "models", iterations=1)
    first_card = json.loads((tmp_path / "b" / "models" / "chandelle" / "iter_1" / "card.json").read_text())
    resumed = cdagger.run_maneuver(*args, tmp_path / "b" / "data", tmp_path / "b" / "models")
    again = json.loads((tmp_path / "b" / "models" / "chandelle" / "iter_1" / "card.json").read_text())
    assert again["weights_sha256"] == first_card["weights_sha256"]  # iteration 1 was reused, not re-run
    a, _ = load_model(tmp_path / "a" / "models" / "chandelle")
    b, _ = load_model(tmp_path / "b" / "models" / "chandelle")
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), name
    assert [h["pqr_mse"] for h in straight["history"]] == [h["pqr_mse"] for h in resumed["history"]]
    parts = sorted((tmp_path / "a" / "data").rglob("*.parquet"))
    assert parts and [p.relative_to(tmp_path / "a") for p in parts] == [
        p.relative_to(tmp_path / "b") for p in sorted((tmp_path / "b" / "data").rglob("*.parquet"))]
