"""The pilot policy and behaviour cloning: sizes, normalisation, safe loading, determinism, the metric."""

from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import kill_at_hold
from typer.testing import CliRunner

from flows.cli import app
from pilotcore import maneuvers
from pilotcore.bench.bc import bench
from pilotcore.data.demos import Limits
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.errors import PilotcoreError
from pilotcore.evaluate.rollout import tracking_metrics
from pilotcore.learn import bc
from pilotcore.learn.policy import (
    N_FEATURES,
    CompositeLSTMPolicy,
    PolicyArchitecture,
    load_model,
    parameter_counts,
    save_model,
)
from pilotcore.maneuvers.reference import load_reference, reference_path, write_references
from pilotcore.stages import sweep
from pilotcore.stages.project import GridConfig, load_params

runner = CliRunner()
TINY = PolicyArchitecture(window=20, encoder_hidden=16, encoder_layers=1, decoder_hidden=8, head_hidden=(16,))


@pytest.mark.unit
def test_paper_sized_model_matches_the_paper_parameter_counts() -> None:
    model = CompositeLSTMPolicy(PolicyArchitecture(), np.zeros(N_FEATURES), np.ones(N_FEATURES))
    counts = parameter_counts(model)
    assert counts["total"] == 1_111_317 and abs(counts["total"] / 1_080_214 - 1) < 0.10
    model.freeze_lstms()
    counts = parameter_counts(model)
    assert counts["trainable"] == 105_749 and abs(counts["trainable"] / 103_812 - 1) < 0.10
    assert counts["frozen"] == 1_005_568


@pytest.mark.unit
def test_normalisation_round_trips() -> None:
    rng = np.random.default_rng(0)
    lo, span = rng.normal(size=N_FEATURES), rng.uniform(0.5, 3.0, N_FEATURES)
    model = CompositeLSTMPolicy(TINY, lo, span)
    x = torch.as_tensor(rng.normal(size=(5, 20, N_FEATURES)), dtype=torch.float32)
    back = model.normalise(x) * model.feature_span + model.feature_min
    torch.testing.assert_close(back, x, atol=1e-5, rtol=1e-5)


@pytest.mark.unit
def test_tracking_metric_equals_the_hand_computed_value() -> None:
    table = np.zeros((4, N_OBSERVATION_COLUMNS + 4))
    table[:, ObsIndex.P_RPS] = [0.1, 0.2, 0.3, 0.4]
    table[:, N_OBSERVATION_COLUMNS] = [0.0, 0.0, 0.0, 0.0]  # p_ref
    table[:, ObsIndex.Q_RPS] = [1.0, 1.0, 1.0, 1.0]
    table[:, N_OBSERVATION_COLUMNS + 1] = [0.5, 0.5, 1.5, 1.5]  # q error +-0.5
    m = tracking_metrics(table)
    assert m["p_mse"] == pytest.approx((0.01 + 0.04 + 0.09 + 0.16) / 4)
    assert m["q_mse"] == pytest.approx(0.25)
    assert m["r_mse"] == 0.0
    assert m["pqr_mse"] == pytest.approx((0.075 + 0.25 + 0.0) / 3)


@pytest.fixture(scope="module")
def lake(repo_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    project = load_params(repo_root / "params.yaml")
    out = tmp_path_factory.mktemp("bc")
    refs = out / "references"
    write_references(sorted((repo_root / "datasets" / "demos").glob("split_s*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    grid = GridConfig(vt_fps=(700.0, 750.0, 800.0), h_ft=(15000.0,))
    project = dataclasses.replace(project, sweep=dataclasses.replace(project.sweep, grid=grid, chunks=1,
                                                                    maneuvers=("split_s",)))
    chunk = sweep.chunks(project)[0]
    rollouts = sweep.run_chunk(project, chunk, load_reference(reference_path(refs, project.sweep.demo_trim, "split_s")))
    sweep.write(project, sweep.SweepResult({"split_s": rollouts}, sweep.reference_demos(
        project, sweep.SweepInputs(refs), ["split_s"])),
        sweep.SweepOutputs(out / "lake", out / "m.json", out / "r.md", out / "s.rrd"))
    return out / "lake", refs


def _config(seed: int = 0) -> bc.BCConfig:
    return bc.BCConfig(architecture=TINY, epochs=2, batch_size=128, learning_rate=3e-3, seed=seed, threads=1)


@pytest.mark.integration
def test_split_is_by_rollout(lake: tuple[Path, Path]) -> None:
    tables = bc.load_rollouts(lake[0], "split_s")
    split = bc.split_rollouts(list(tables), 0)
    assert sorted(i for ids in split.values() for i in ids) == sorted(tables)
    windows = {k: bc.make_windows(tables, v, 20) for k, v in split.items()}
    assert not set(windows["train"].rollouts) & set(windows["validation"].rollouts)
    assert len(windows["train"].inputs) == sum(len(tables[i]) - 19 for i in split["train"])


@pytest.mark.integration
def test_same_seed_same_model_and_safe_reload(lake: tuple[Path, Path], tmp_path: Path) -> None:
    a, card = bc.train_policy(lake[0], "split_s", _config())
    b, _ = bc.train_policy(lake[0], "split_s", _config())
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), name
    save_model(a, tmp_path / "model", card)
    loaded, saved_card = load_model(tmp_path / "model")
    windows = torch.rand(7, 20, N_FEATURES)
    with torch.no_grad():
        assert torch.equal(a.eval()(windows)[0], loaded(windows)[0])
    assert saved_card["parameters"]["total"] == parameter_counts(a)["total"]
    assert saved_card["data_hash"] == bc.data_hash(lake[0], "split_s")


@pytest.mark.integration
def test_tampered_or_pickled_model_is_refused(lake: tuple[Path, Path], tmp_path: Path) -> None:
    model, card = bc.train_policy(lake[0], "split_s", dataclasses.replace(_config(), epochs=1))
    directory = save_model(model, tmp_path / "model", card)
    weights = directory / "weights.pt"
    data = bytearray(weights.read_bytes())
    data[-20] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(PilotcoreError, match="SHA-256 does not match"):
        load_model(directory)

    class Payload:
        def __reduce__(self):  # type: ignore[no-untyped-def]
            return (print, ("this would run on load",))

    weights.write_bytes(pickle.dumps({"encoder.weight": Payload()}))
    card_path = directory / "card.json"
    meta = json.loads(card_path.read_text())
    import hashlib

    meta["weights_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()
    card_path.write_text(json.dumps(meta))
    with pytest.raises(PilotcoreError, match="refused, not a plain state dict"):
        load_model(directory)


@pytest.mark.integration
def test_learned_policy_flies_any_aircraft_through_eval(lake: tuple[Path, Path], tmp_path: Path,
                                                        repo_root: Path) -> None:
    model, card = bc.train_policy(lake[0], "split_s", dataclasses.replace(_config(), epochs=1))
    directory = save_model(model, tmp_path / "split_s", card)
    for aircraft in ("source", "target"):
        result = runner.invoke(app, ["eval", "--policy", str(directory), "--aircraft", aircraft,
                                     "--maneuver", "split_s", "--vt-fps", "750", "--h-ft", "15000",
                                     "--references", str(lake[1]), "--recordings", str(tmp_path),
                                     "--params", str(repo_root / "params.yaml"), "--json"])
        assert result.exit_code == 0, result.output
        out = json.loads(result.stdout)
        assert out["policy"] == str(directory) and out["aircraft"] == aircraft
        assert np.isfinite(out["pqr_mse"]) and out["duration_s"] > 0
    wrong = runner.invoke(app, ["eval", "--policy", str(directory), "--maneuver", "chandelle", "--vt-fps", "750",
                                "--h-ft", "15000", "--references", str(lake[1])])
    assert wrong.exit_code == 2 and "trained for split_s" in wrong.stderr
    assert maneuvers.get("split_s").id == card["maneuver"]


_RESUMABLE_TRAINING = """
import sys
from pathlib import Path

import torch

from pilotcore.learn import bc
from pilotcore.learn.policy import PolicyArchitecture

arch = PolicyArchitecture(window=20, encoder_hidden=16, encoder_layers=1, decoder_hidden=8, head_hidden=(16,))
config = bc.BCConfig(architecture=arch, epochs=int(sys.argv[4]), batch_size=128, learning_rate=3e-3, patience=1000,
                     threads=1)
model, _ = bc.train_policy(Path(sys.argv[1]), "split_s", config, checkpoint=Path(sys.argv[2]))
torch.save(model.state_dict(), sys.argv[3])
"""


@pytest.mark.system
def test_kill_minus_nine_mid_training_then_resume_matches_uninterrupted(lake: tuple[Path, Path],
                                                                        tmp_path: Path) -> None:
    """SIGKILL during BC training (after epoch 2, before the end), run again: the same weights as no kill."""
    import subprocess
    import sys

    from pilotcore.learn import checkpoint as checkpoint_store

    epochs = 30
    config = bc.BCConfig(architecture=TINY, epochs=epochs, batch_size=128, learning_rate=3e-3, patience=1000,
                         threads=1)
    reference, _ = bc.train_policy(lake[0], "split_s", config)
    ckpt, out = tmp_path / "ckpt" / "split_s.pt", tmp_path / "weights.pt"
    command = [sys.executable, "-c", _RESUMABLE_TRAINING, str(lake[0]), str(ckpt), str(out), str(epochs)]
    held = kill_at_hold(command, "bc-epoch", 2, tmp_path / "held.json", 120)
    assert not out.exists()
    killed_at = len(torch.load(ckpt, weights_only=True)["history"])
    assert killed_at == held["n"] == 2  # held right after epoch 2's checkpoint
    # a kill inside a checkpoint write leaves at most a ``.tmp-*`` file, never a partial file under the final name
    assert all(p == ckpt or p.name.startswith(".tmp-") for p in ckpt.parent.iterdir())
    finished = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr[-2000:]
    assert f"resumed from {ckpt} after epoch {killed_at}" in finished.stderr
    resumed = torch.load(out, weights_only=True)
    for name, x in reference.state_dict().items():
        assert torch.equal(x, resumed[name]), name
    # the same checkpoint under another config is not resumed from
    other = dataclasses.replace(config, learning_rate=1e-3, epochs=1)
    key = checkpoint_store.run_key([dataclasses.asdict(other), "bc split_s", TINY.__dict__])
    assert checkpoint_store.load(ckpt, key, "bc split_s") is None


@pytest.mark.unit
def test_training_device_follows_pilot_device(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PILOT_DEVICE", raising=False)
    assert bc.training_device().type == ("cuda" if torch.cuda.is_available() else "cpu")
    monkeypatch.setenv("PILOT_DEVICE", "cpu")
    assert bc.training_device() == torch.device("cpu")
    monkeypatch.setenv("PILOT_DEVICE", "tpu-please")
    with pytest.raises(PilotcoreError, match="PILOT_DEVICE: 'tpu-please' is not a torch device"):
        bc.training_device()
    if not torch.cuda.is_available():
        monkeypatch.setenv("PILOT_DEVICE", "cuda")
        with pytest.raises(PilotcoreError, match="torch sees no GPU"):
            bc.training_device()


@pytest.mark.integration
def test_the_trained_model_comes_back_on_the_cpu(lake: tuple[Path, Path]) -> None:
    model, card = bc.train_policy(lake[0], "split_s", dataclasses.replace(_config(), epochs=1))
    assert {p.device.type for p in model.parameters()} == {"cpu"}
    assert card["training"]["device"] == str(bc.training_device())


@pytest.mark.integration
def test_bench_bc_measures_the_training_loop_per_batch_size() -> None:
    result = bench(TINY, 0.05, threads=1, batch_sizes=(16, 32), fit_windows=64)
    # bfloat16 autocast is measured with the native kernels only (PILOT_KERNELS=native); these tests run portable
    assert set(result["fit"]) == {"float32_batch16", "float32_batch32"}
    assert result["bfloat16_autocast"] is None and result["speedup_bf16_vs_float32"] is None
    assert result["fit"]["float32_batch16"]["vs_float32_batch64"] == 1.0  # no batch 64 row: the first is the base
    assert all(row["windows_per_s"] > 0.0 for row in result["fit"].values())
    assert result["float32"]["train_windows_per_s"] > 0.0 and result["peak_rss_mb"] > 0.0
