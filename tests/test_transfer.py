"""Transfer learning: frozen layers stay bit-identical, the cached fast path equals the plain one, the demo's
held-out tail is never trained on, the heavier target matches params.yaml, and the stage end to end."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from pilotcore.aircraft.jsbsim_backend import TargetParams, heavier, model_mass_balance
from pilotcore.data.demos import Limits, read_demo
from pilotcore.errors import ConfigError
from pilotcore.learn import transfer
from pilotcore.learn.bc import normaliser
from pilotcore.learn.policy import CompositeLSTMPolicy, PolicyArchitecture, load_model, save_model
from pilotcore.record import read_entity_rows
from pilotcore.stages import tl as tl_stage
from pilotcore.stages.project import load_params

TINY = PolicyArchitecture(window=20, encoder_hidden=16, encoder_layers=1, decoder_hidden=8, head_hidden=(16,))


@pytest.fixture(scope="module")
def demo(repo_root: Path) -> np.ndarray:
    observations, _ = read_demo(repo_root / "datasets" / "demos" / "split_s_vt750_h15000.parquet",
                                Limits(sample_dt_s=0.05, min_samples=100))
    return observations


def _model(train: transfer.Windows, seed: int = 0) -> CompositeLSTMPolicy:
    torch.manual_seed(seed)
    lo, span = normaliser(train)
    return CompositeLSTMPolicy(TINY, lo, span)


@pytest.mark.unit
def test_held_out_tail_is_disjoint_from_training(demo: np.ndarray) -> None:
    train, validation = transfer.demo_windows(demo, TINY.window, 0.15)
    split = round(len(demo) * 0.85)
    assert len(train.inputs) == split - TINY.window + 1
    assert len(validation.inputs) == len(demo) - split
    # The last training target is sample split-1's command, the first validation target sample split's.
    assert np.allclose(validation.inputs[0, -1, :13], demo[split, 1:14])
    assert np.allclose(train.inputs[-1, -1, :13], demo[split - 1, 1:14])


@pytest.mark.integration
def test_fine_tuning_changes_exactly_the_unfrozen_layers(demo: np.ndarray) -> None:
    train, validation = transfer.demo_windows(demo, TINY.window, 0.15)
    model = _model(train)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    config = transfer.TransferConfig(epochs=5, patience=5, learning_rate=1e-2)
    transfer.fine_tune(model, train, validation, config, threads=1)
    after = model.state_dict()
    for name, value in before.items():
        if name.startswith(("encoder.", "decoder.")) or name.startswith("feature_"):
            assert torch.equal(value, after[name]), f"{name} changed but is frozen"
        else:
            assert not torch.equal(value, after[name]), f"{name} did not change"
    assert sorted({n.split(".")[0] for n in transfer.trainable_names(model)}) == ["head", "reconstruct"]


@pytest.mark.integration
def test_cached_fast_path_equals_the_plain_forward_pass(demo: np.ndarray) -> None:
    train, validation = transfer.demo_windows(demo, TINY.window, 0.15)
    fast, plain = _model(train), _model(train)
    config = transfer.TransferConfig(epochs=3, patience=3, learning_rate=1e-3)
    a = transfer.fine_tune(fast, train, validation, config, cached=True, threads=1)
    b = transfer.fine_tune(plain, train, validation, config, cached=False, threads=1)
    for (name, x), (_, y) in zip(fast.state_dict().items(), plain.state_dict().items(), strict=True):
        assert torch.allclose(x, y, atol=1e-5), name
    assert [h["validation_loss"] for h in a["history"]] == pytest.approx(
        [h["validation_loss"] for h in b["history"]], rel=1e-4)


@pytest.mark.unit
def test_heavier_target_at_twenty_percent_is_params_yaml_updated_target(repo_root: Path) -> None:
    project = load_params(repo_root / "params.yaml")
    heavy = heavier(TargetParams(), 0.2, 20630.0, model_mass_balance("f16"))
    updated = project.fleet.targets["updated_target"]
    for name in ("empty_weight_lbf", "ixx_slugft2", "iyy_slugft2", "izz_slugft2", "ixz_slugft2"):
        assert getattr(heavy, name) == pytest.approx(getattr(updated, name)), name
    assert heavier(TargetParams(), 0.0, 20630.0, model_mass_balance("f16")) == TargetParams()


@pytest.mark.unit
def test_tl_params_are_checked(tmp_path: Path, repo_root: Path) -> None:
    raw = yaml.safe_load((repo_root / "params.yaml").read_text())
    raw["tl"]["source_stage"] = "dagger"
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=r"tl\.source_stage"):
        load_params(tmp_path / "params.yaml")
    raw["tl"] = {"learning_rat": 1e-4}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match="did you mean 'learning_rate'"):
        load_params(tmp_path / "params.yaml")


@pytest.mark.integration
def test_stage_end_to_end_on_jsbsim(repo_root: Path, demo: np.ndarray, tmp_path: Path) -> None:
    from pilotcore.maneuvers.reference import write_references

    base = load_params(repo_root / "params.yaml")
    project = dataclasses.replace(
        base, sweep=dataclasses.replace(base.sweep, maneuvers=("split_s",)),
        bc=dataclasses.replace(base.bc, threads=1),
        tl=dataclasses.replace(base.tl, epochs=20, patience=20, scratch_epochs=2, weight_sweep=(0.0, 0.3)))
    refs = tmp_path / "references"
    write_references(sorted((repo_root / "datasets" / "demos").glob("split_s*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    train, _ = transfer.demo_windows(demo, TINY.window, 0.15)
    save_model(_model(train, seed=1), tmp_path / "source" / "split_s", {"stage": "cdagger", "maneuver": "split_s"})
    result = tl_stage.run(project, tl_stage.TLInputs(tmp_path / "source", repo_root / "datasets" / "demos", refs))
    assert not (tmp_path / "models").exists()  # run computes; only write writes
    metrics = tl_stage.write(project, result, tl_stage.TLOutputs(tmp_path / "models", tmp_path / "tl.json",
                                                                 tmp_path / "tl.rrd", tmp_path / "reports"))
    assert metrics == result.metrics(tmp_path / "tl.rrd")
    rows = metrics["split_s"]
    for name in ("zero_shot", "scratch", "tl"):
        assert np.isfinite(rows[name]["pqr_mse"]), name
    assert set(rows["weight_sweep"]) == {"0pct", "30pct"}
    assert len(rows["other_trims"]) == 4  # zero-shot and TL at 650/14000 and 700/16000
    _, card = load_model(tmp_path / "models" / "tl" / "split_s")
    assert card["demo"]["sha256"] == transfer.file_sha256(repo_root / "datasets" / "demos" /
                                                          "split_s_vt750_h15000.parquet")
    assert card["counts"]["trainable"] + card["counts"]["frozen"] == card["counts"]["total"]
    assert card["counts"]["frozen"] == card["counts"]["lstm"]
    assert json.loads((tmp_path / "tl.json").read_text()) == json.loads(json.dumps(metrics))
    entities = read_entity_rows(tmp_path / "tl.rrd")
    assert any("split_s/tl/" in path and path.endswith("pqr/p") and n > 0 for path, n in entities.items())
    assert (tmp_path / "reports" / "tl.md").exists() and (tmp_path / "reports" / "split_s_target.png").exists()
