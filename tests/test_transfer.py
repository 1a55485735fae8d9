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
@pytest.mark.parametrize("mode", ["output", "tied"])
def test_an_adapter_at_the_identity_flies_as_the_source_policy(demo: np.ndarray, mode: str) -> None:
    train, _ = transfer.demo_windows(demo, TINY.window, 0.15)
    source = _model(train)
    adapted = transfer.with_adapter(source, mode)
    x = source.normalise(torch.as_tensor(train.inputs[:32], dtype=torch.float32))
    with torch.no_grad():
        assert torch.equal(adapted.commands(x), source.commands(x))
        adapted.adapter.log_scale.copy_(torch.tensor([0.1, 1.4, -0.5, 0.3]))
        adapted.adapter.offset.copy_(torch.tensor([0.02, -0.1, 0.05, 0.0]))
        commands = torch.rand(8, 4)
        assert torch.allclose(adapted.adapter.to_source(adapted.adapter.to_target(commands)), commands, atol=1e-6)
        moved = adapted.commands(x)
    assert not torch.equal(moved, source.commands(x))
    if mode == "tied":  # the window's past commands come in mapped back: the encoder sees other inputs
        assert not torch.equal(adapted.source_window(x), x)
    else:
        assert torch.equal(adapted.source_window(x), x)


@pytest.mark.integration
def test_the_output_adapter_keeps_the_cached_fast_path_equal_to_the_plain_one(demo: np.ndarray) -> None:
    train, validation = transfer.demo_windows(demo, TINY.window, 0.15)
    config = transfer.TransferConfig(epochs=3, patience=3, learning_rate=1e-3, adapter="output")
    fast = transfer.transfer_model(_model(train), config)
    plain = transfer.transfer_model(_model(train), config)
    a = transfer.fine_tune(fast, train, validation, config, cached=True, threads=1)
    transfer.fine_tune(plain, train, validation, config, cached=False, threads=1)
    for (name, x), (_, y) in zip(fast.state_dict().items(), plain.state_dict().items(), strict=True):
        assert torch.allclose(x, y, atol=1e-5), name
    assert a["adapter"]["scale"] != [1.0] * 4  # it trained, at its own step size


@pytest.mark.integration
def test_unfreezing_trains_the_top_encoder_layer_held_near_the_source(demo: np.ndarray) -> None:
    train, validation = transfer.demo_windows(demo, TINY.window, 0.15)
    moved = {}
    for penalty in (0.0, 1e4):
        model = _model(train)
        before = {k: v.clone() for k, v in model.state_dict().items()}
        config = transfer.TransferConfig(epochs=4, patience=4, learning_rate=1e-2, unfreeze="top",
                                         unfreeze_penalty=penalty)
        found = transfer.fine_tune(model, train, validation, config, threads=1)
        after = model.state_dict()
        for name, value in before.items():
            if name.startswith("decoder."):
                assert torch.equal(value, after[name]), f"{name} changed but is frozen"
            if name.startswith("encoder.") and name.endswith("_l0"):
                assert not torch.equal(value, after[name]), f"{name} did not change"
        moved[penalty] = found["unfrozen_distance"]
    assert moved[1e4] < moved[0.0]


@pytest.mark.integration
def test_stopping_on_flights_keeps_the_best_flown_epoch_and_fits_the_whole_demo(demo: np.ndarray) -> None:
    train, _ = transfer.demo_windows(demo, TINY.window, 0.15)
    config = transfer.TransferConfig(epochs=100, learning_rate=1e-2, stop_on="flight", flight_every=2,
                                     flight_patience=3)
    whole, held = transfer.fit_windows(demo, TINY.window, config)
    assert held is None and np.array_equal(whole.inputs, transfer.make_windows({"demo": demo}, ["demo"],
                                                                                TINY.window).inputs)
    tail = transfer.fit_windows(demo, TINY.window, dataclasses.replace(config, stop_on="tail"))
    assert tail[1] is not None and np.array_equal(tail[0].inputs, train.inputs)
    model = _model(train)
    scores = iter([(0.0, 0.05), (0.5, 0.02), (0.5, 0.01), (0.25, 0.001), (0.5, 0.03), (0.0, 0.2), (0.5, 0.01)])
    kept: dict[str, torch.Tensor] = {}

    def score(flown: CompositeLSTMPolicy) -> dict[str, float]:
        completed, pqr = next(scores)
        if (completed, pqr) == (0.5, 0.01) and not kept:
            kept.update({k: v.clone() for k, v in flown.state_dict().items()})
        return {"completed": completed, "pqr_mse": pqr}

    found = transfer.fine_tune(model, whole, None, config, threads=1, score=score)
    assert [f["epoch"] for f in found["flights"]] == [0, 2, 4, 6, 8, 10]  # three without a better one: stopped
    assert found["kept_epoch"] == 4 and found["epochs_run"] == 10
    assert found["windows"] == {"train": len(demo) - TINY.window + 1, "validation": 0}
    for name, value in model.state_dict().items():
        assert torch.equal(value, kept[name]), name
    with pytest.raises(ValueError, match="needs a score"):
        transfer.fine_tune(_model(train), whole, None, config, threads=1)


@pytest.mark.unit
def test_a_transferred_model_with_an_adapter_loads_back_checked(demo: np.ndarray, tmp_path: Path) -> None:
    train, _ = transfer.demo_windows(demo, TINY.window, 0.15)
    model = transfer.with_adapter(_model(train), "tied")
    with torch.no_grad():
        model.adapter.log_scale.copy_(torch.tensor([0.0, 1.2, -0.3, 0.2]))
    save_model(model, tmp_path / "m", {"stage": "tl", "command_adapter": "tied"})
    loaded, card = transfer.load_transferred(tmp_path / "m")
    x = model.normalise(torch.as_tensor(train.inputs[:8], dtype=torch.float32))
    with torch.no_grad():
        assert torch.equal(loaded.commands(x), model.commands(x))
    assert isinstance(loaded, transfer.AdaptedPolicy) and card["command_adapter"] == "tied"
    card_path = tmp_path / "m" / "card.json"
    card["command_adapter"] = "both"
    card_path.write_text(json.dumps(card))
    with pytest.raises(transfer.PilotcoreError, match="command_adapter must be output or tied"):
        transfer.load_transferred(tmp_path / "m")
    card["command_adapter"] = "output"  # the weights hold the tied adapter's numbers: loads, other kind of map
    card_path.write_text(json.dumps(card))
    (tmp_path / "m" / "weights.pt").write_bytes(b"tampered")
    with pytest.raises(transfer.PilotcoreError, match="SHA-256 does not match"):
        transfer.load_transferred(tmp_path / "m")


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
    raw["tl"]["source_stage"] = "cdagger"
    for name, value in (("adapter", "both"), ("unfreeze", "all"), ("stop_on", "loss"), ("flight_every", 0)):
        bad = {**raw, "tl": {**raw["tl"], name: value}}
        (tmp_path / "params.yaml").write_text(yaml.safe_dump(bad))
        with pytest.raises(ConfigError, match=rf"tl\.{name}"):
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
