"""Confidence-DAgger: the switching rule, the gain choice, e_pqr, and resuming an interrupted run."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
import yaml
from conftest import kill_at_hold

from pilotcore import kernels
from pilotcore.data.demos import Limits
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.errors import ConfigError
from pilotcore.evaluate.coverage import off_grid_points
from pilotcore.evaluate.rollout import RolloutConfig
from pilotcore.learn import bc, cdagger
from pilotcore.learn.policy import load_model, save_model
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference, reference_path, write_references
from pilotcore.record import read_entity_rows
from pilotcore.stages import cdagger as cdagger_stage
from pilotcore.stages import sweep
from pilotcore.stages.project import load_params


@pytest.mark.unit
def test_switching_rule_with_floor() -> None:
    ref = np.array([[0.5, 0.0, 0.2], [0.5, 0.0, 0.2], [0.5, 0.0, 0.2]])
    omega = np.array([[0.55, 0.005, 0.21], [0.70, 0.0, 0.2], [0.5, 0.03, 0.2]])
    lam = cdagger.switching(omega, ref, gain=np.array([0.2, 0.2, 0.2]), floor=0.05)
    # Bands at c_g 0.2: P 0.1, Q 0.2 * floor = 0.01 (the reference is 0), R 0.04. Row 0 tracks; row 1 misses P
    # by 0.2; row 2 misses the zero Q reference by 0.03. A larger gain tolerates both.
    assert lam.tolist() == [1.0, 0.0, 0.0]
    lam = cdagger.switching(omega, ref, gain=np.array([1.0, 1.0, 1.0]), floor=0.05)
    assert lam.tolist() == [1.0, 1.0, 1.0]


@pytest.mark.unit
def test_gain_choice_maximises_lambda_among_the_stable() -> None:
    gains = (0.1, 0.5, 1.0)
    assert cdagger.choose_gain(gains, np.array([10.0, 50.0, 90.0]), np.array([True, True, False])) == 1
    assert cdagger.choose_gain(gains, np.array([10.0, 50.0, 90.0]), np.array([False, False, False])) == 0


@pytest.mark.unit
def test_e_pqr_is_the_mean_absolute_rate_error() -> None:
    table = np.zeros((4, N_OBSERVATION_COLUMNS + 4))
    table[:, ObsIndex.P_RPS] = 0.3  # |dP| = 0.3, dQ = dR = 0
    assert cdagger.e_pqr([table]) == pytest.approx(0.1)


@pytest.mark.unit
def test_stable_set_flags_what_it_should() -> None:
    obs = np.zeros((3, N_OBSERVATION_COLUMNS))
    obs[:, ObsIndex.VT_FPS], obs[:, ObsIndex.H_FT], obs[:, ObsIndex.NZ_G] = 700.0, 15000.0, 1.0
    obs[1, ObsIndex.ALPHA_RAD] = np.radians(35.0)
    obs[2, ObsIndex.NZ_G] = 12.0
    assert cdagger.StableSet().violated(obs).tolist() == [False, True, True]


TINY_OVERRIDES = {
    "sweep": {"grid": {"vt_fps": [700.0, 750.0], "h_ft": [15000.0]}, "chunks": 1, "maneuvers": ["chandelle"]},
    "bc": {"architecture": {"window": 20, "encoder_hidden": 16, "encoder_layers": 1, "decoder_hidden": 8,
                            "head_hidden": [16]}, "epochs": 2, "threads": 1},
    "cdagger": {"iterations": 2, "epochs_per_iteration": 2, "gain_candidates": [0.2, 1.0], "epsilon_pqr_rps": 1e-6},
    "evaluate": {"off_grid_trims": 1, "perturbed_starts": 2},
}


def _merge(base: dict, override: dict) -> dict:  # type: ignore[type-arg]
    out = dict(base)
    for key, value in override.items():
        out[key] = _merge(base.get(key, {}), value) if isinstance(value, dict) else value
    return out


@pytest.fixture(scope="module")
def setup(repo_root: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("cdagger")
    raw = yaml.safe_load((repo_root / "params.yaml").read_text())
    (out / "params.yaml").write_text(yaml.safe_dump(_merge(raw, TINY_OVERRIDES)))
    project = load_params(out / "params.yaml")
    refs = out / "references"
    write_references(sorted((repo_root / "datasets" / "demos").glob("chandelle*.parquet")), refs,
                     project.references, Limits(sample_dt_s=project.demos.sample_dt_s,
                                                min_samples=project.demos.min_samples))
    chunk = sweep.chunks(project)[0]
    reference = load_reference(reference_path(refs, project.sweep.demo_trim, "chandelle"))
    rollouts = sweep.run_chunk(project, chunk, reference)
    sweep.write(project, sweep.SweepResult({"chandelle": rollouts}, sweep.reference_demos(
        project, sweep.SweepInputs(refs), ["chandelle"])),
        sweep.SweepOutputs(out / "lake", out / "m.json", out / "r.md", out / "s.rrd"))
    model, card = bc.train_policy(out / "lake", "chandelle", project.bc)
    save_model(model, out / "bc" / "chandelle", card)
    return project, out, refs


def _inputs(out: Path, refs: Path, root: Path, **options: Any) -> cdagger_stage.CDaggerInputs:
    return cdagger_stage.CDaggerInputs(out / "bc", out / "lake", refs, root / "data", root / "models", **options)


def _files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*.parquet"))}


@pytest.fixture(scope="module")
def straight(setup, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """An uninterrupted run (the reference the interrupted ones must reproduce)."""
    project, out, refs = setup
    root = tmp_path_factory.mktemp("straight")
    result = cdagger_stage.run_maneuver(project, "chandelle", _inputs(out, refs, root))
    return root, result


@pytest.mark.integration
def test_interrupted_run_resumes_with_identical_results(setup, straight, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    project, out, refs = setup
    root, reference = straight
    inputs = _inputs(out, refs, tmp_path / "b")
    # "Interrupted" after iteration 1, then the full run resumes from what iteration 1 left on disk.
    cdagger_stage.run_maneuver(project, "chandelle", inputs, iterations=1)
    first_card = json.loads((tmp_path / "b" / "models" / "chandelle" / "iter_1" / "card.json").read_text())
    resumed = cdagger_stage.run_maneuver(project, "chandelle", inputs)
    again = json.loads((tmp_path / "b" / "models" / "chandelle" / "iter_1" / "card.json").read_text())
    assert again["weights_sha256"] == first_card["weights_sha256"]  # iteration 1 was reused, not re-run
    assert not (tmp_path / "b" / "models" / "chandelle" / "card.json").exists()  # the handed-on copy: write's
    for (name, x), (_, y) in zip(reference.model.state_dict().items(), resumed.model.state_dict().items(),
                                 strict=True):
        assert torch.equal(x, y), name
    assert [h["pqr_mse"] for h in reference.history] == [h["pqr_mse"] for h in resumed.history]
    result = cdagger_stage.CDaggerResult("cdagger", {"chandelle": resumed})
    metrics = cdagger_stage.write(project, result, cdagger_stage.CDaggerOutputs(
        tmp_path / "b" / "models", tmp_path / "cdagger.json", tmp_path / "reports"))
    assert json.loads((tmp_path / "cdagger.json").read_text()) == json.loads(json.dumps(metrics))
    assert set(metrics["chandelle"]) == {"bc", *(f"it{h['iteration']}" for h in resumed.history[1:]), "final"}
    _, card = load_model(tmp_path / "b" / "models" / "chandelle")
    assert card["selected_iteration"] == resumed.final["iteration"]
    assert (tmp_path / "reports" / "cdagger.md").exists()
    assert _files(root / "data") and _files(root / "data") == _files(tmp_path / "b" / "data")


@pytest.mark.integration
def test_stale_partition_files_do_not_leak_into_a_resumed_run(setup, straight, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A file left in an iteration's partition by another run (another gain's rollouts) is ignored on resume
    and removed when the iteration re-runs."""
    project, out, refs = setup
    _, reference = straight
    inputs = _inputs(out, refs, tmp_path)
    cdagger_stage.run_maneuver(project, "chandelle", inputs, iterations=1)
    partition = tmp_path / "data" / "iter=1" / "maneuver=chandelle"
    first = sorted(partition.glob("*.parquet"))[0]
    stale = partition / "chandelle-vt700-h15000-cg9-it1.parquet"
    stale.write_bytes(first.read_bytes())
    resumed = cdagger_stage.run_maneuver(project, "chandelle", inputs)
    assert [h["pqr_mse"] for h in resumed.history] == [h["pqr_mse"] for h in reference.history]
    (tmp_path / "models" / "chandelle" / "iter_1" / "card.json").unlink()  # force iteration 1 to re-run
    cdagger_stage.run_maneuver(project, "chandelle", inputs, iterations=1)
    assert not stale.exists()


@pytest.mark.integration
def test_off_grid_trims_and_perturbed_starts_are_evaluated_but_never_trained_on(straight) -> None:  # type: ignore[no-untyped-def]
    root, result = straight
    final = result.history[-1]
    (vt, h), = off_grid_points(RolloutConfig(off_grid_trims=1, perturbed_starts=2))
    assert 600.0 <= vt <= 900.0 and 10000.0 <= h <= 20000.0
    assert [row[:2] + row[4:] for row in final["envelope"]] == [[*PAPER_TRIM, False], [700.0, 15000.0, False],
                                                                 [vt, h, True]]
    assert set(final["perturbed"]) >= {"completion_rate", "margin_min"} and "off_grid_completion_rate" in final
    assert set(final["margin_min"]) == {"heading_deg", "exit_bank_deg", "altitude_ft", "airspeed_fps", "alpha_deg",
                                        "climb_ft"}
    trained_on = {p.stem for p in (root / "data").rglob("*.parquet")}
    assert trained_on and not any(f"vt{vt:g}" in name or "perturbed" in name or "off" in name for name in trained_on)


@pytest.mark.integration
def test_dagger_baseline_mixes_by_beta_through_the_same_code(setup, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    project, out, refs = setup
    result = cdagger_stage.run_maneuver(project, "chandelle",
                                        _inputs(out, refs, tmp_path, method="dagger", recordings=tmp_path / "rec"))
    first, second = result.history[1], result.history[2]
    assert first["expert_probability"] == 1.0 and first["lambda_sum"] == 0.0  # iteration 1: all expert
    assert second["expert_probability"] == 0.5 and 0.35 < second["lambda_fraction"] < 0.65
    rows = read_entity_rows(tmp_path / "rec" / "chandelle" / "iter_2.rrd")
    assert any(path.endswith("/lambda") and n > 0 for path, n in rows.items())


@pytest.mark.system
@pytest.mark.usefixtures("prefect_harness")
def test_kill_minus_nine_mid_iteration_then_resume_matches_uninterrupted(setup, straight, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The real fault: ``pilot cdagger`` killed with SIGKILL inside iteration 2, then run again."""
    from prefect.settings import PREFECT_API_URL

    _, out, _ = setup
    root, _ = straight
    env = {**os.environ, "PREFECT_API_URL": str(PREFECT_API_URL.value())}
    command = [sys.executable, "-m", "flows.cli", "cdagger", "--params", str(out / "params.yaml"),
               "--bc-models", str(out / "bc"), "--lake", str(out / "lake"), "--references", str(out / "references"),
               "--data", str(tmp_path / "data"), "--models", str(tmp_path / "models"),
               "--metrics", str(tmp_path / "metrics.json"), "--recordings", str(tmp_path / "recordings"),
               "--reports", str(tmp_path / "reports")]
    first_done = tmp_path / "models" / "chandelle" / "iter_1" / "card.json"
    second_done = tmp_path / "models" / "chandelle" / "iter_2" / "card.json"
    held = kill_at_hold(command, "cdagger-iteration", 2, tmp_path / "held.json", 240, env=env)
    # held inside iteration 2: its data partition written, its model not yet
    assert held["n"] == 2 and first_done.exists() and not second_done.exists()
    assert any((tmp_path / "data" / "iter=2").rglob("*.parquet"))
    for path in (tmp_path / "data").rglob("*.parquet"):
        pq.read_table(path)  # no partial Parquet under a final name
    finished = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr[-2000:]
    for k in (1, 2):  # every iteration's model (the flow then hands on its selected one)
        a, _ = load_model(root / "models" / "chandelle" / f"iter_{k}")
        b, _ = load_model(tmp_path / "models" / "chandelle" / f"iter_{k}")
        for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
            assert torch.equal(x, y), f"iteration {k}: {name}"
    assert _files(root / "data") == _files(tmp_path / "data")
    metrics = json.loads((tmp_path / "metrics.json").read_text())["chandelle"]
    _, final_card = load_model(tmp_path / "models" / "chandelle")
    assert final_card["selected_iteration"] == metrics["final"]["iteration"]


@pytest.mark.integration
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: no worker process to compare with")
@pytest.mark.usefixtures("prefect_harness")
def test_worker_process_and_flow_process_train_the_same_weights(setup, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The flow's maneuver task in a worker process (torch on cores / workers threads) and in the flow's own
    process (``bc.threads: 2``) give the same bits: inference always runs on one thread
    (``pilotcore.learn.cores.one_thread``), and training is the same on one and two threads."""
    from flows import maneuver_task_runner
    from flows.cdagger import cdagger_flow

    _, out, refs = setup
    raw = yaml.safe_load((out / "params.yaml").read_text())
    raw["bc"]["threads"] = 2
    # 2 grid + 8 off-grid trims: the learner is evaluated on 10 aircraft at once, a batch whose LSTM output on
    # two threads differs from one thread's in the 8th digit (measured; 1-4 and 36 aircraft do not).
    raw["evaluate"] = {**raw.get("evaluate", {}), "off_grid_trims": 8, "perturbed_starts": 0}
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    monkeypatch.delenv("PILOT_WORKERS", raising=False)
    for name, workers in (("in_turn", 1), ("worker", 2)):
        run = cdagger_flow.with_options(task_runner=maneuver_task_runner(workers))
        run(params, out / "bc", out / "lake", refs, tmp_path / name / "data", tmp_path / name / "models",
            tmp_path / name / "metrics.json")
    for k in (1, 2):
        a, _ = load_model(tmp_path / "in_turn" / "models" / "chandelle" / f"iter_{k}")
        b, _ = load_model(tmp_path / "worker" / "models" / "chandelle" / f"iter_{k}")
        for (key, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
            assert torch.equal(x, y), f"iteration {k}: {key}"
    assert _files(tmp_path / "in_turn" / "data") == _files(tmp_path / "worker" / "data")
    assert (json.loads((tmp_path / "in_turn" / "metrics.json").read_text())
            == json.loads((tmp_path / "worker" / "metrics.json").read_text()))


@pytest.mark.integration
@pytest.mark.usefixtures("prefect_harness")
def test_a_rerun_shows_the_finished_iterations_as_cached_tasks(setup, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Each iteration is a Prefect task keyed by its input hash: the second run of the flow on the same inputs
    finds both iterations Cached (and changes no file); the Prefect API lists them by name."""
    import asyncio

    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId

    from flows.cdagger import cdagger_flow

    _, out, refs = setup
    monkeypatch.setenv("PILOT_WORKERS", "1")
    raw = yaml.safe_load((out / "params.yaml").read_text())
    raw["cdagger"]["seed"] = 7  # inputs of its own: no other test's run has cached these iterations
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    states = []
    for _ in range(2):
        states.append(cdagger_flow(params, out / "bc", out / "lake", refs, tmp_path / "data",
                                   tmp_path / "models", tmp_path / "metrics.json", reports=tmp_path / "reports",
                                   return_state=True))
        if len(states) == 1:
            before = _files(tmp_path / "data")

    async def iteration_states(flow_run_id):  # type: ignore[no-untyped-def]
        async with get_client() as client:
            runs = await client.read_task_runs(flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[flow_run_id])))
        return {r.name: r.state.name for r in runs if "iteration" in r.name}

    async def published():  # type: ignore[no-untyped-def]
        async with get_client() as client:
            return await client.read_latest_artifacts()

    first, second = (asyncio.run(iteration_states(s.state_details.flow_run_id)) for s in states)
    assert first == {"cdagger chandelle iteration 1": "Completed", "cdagger chandelle iteration 2": "Completed"}
    assert second == {"cdagger chandelle iteration 1": "Cached", "cdagger chandelle iteration 2": "Cached"}
    assert _files(tmp_path / "data") == before
    table = {a.key: a.data for a in asyncio.run(published())}["cdagger-results"]
    report, record = table.split("\nRun: ")  # the stage's table, then the run's kernels and machine
    assert report == (tmp_path / "reports" / "cdagger.md").read_text() and "| it2 |" in report
    assert record.startswith("portable kernels (MKL_CBWR=COMPATIBLE") and kernels.cpu_model() in record


@pytest.mark.integration
def test_a_stable_set_the_expert_itself_leaves_is_refused_before_any_iteration(setup, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The chandelle pulls 3-4 g: with nz_max_g 2, no gain could ever be feasible; one error names the bound."""
    project, out, refs = setup
    narrow = dataclasses.replace(project, cdagger=dataclasses.replace(
        project.cdagger, stable=dataclasses.replace(project.cdagger.stable, nz_max_g=2.0)))
    with pytest.raises(ConfigError, match=r"cdagger.stable: the NDI expert itself leaves X_stable on the chandelle "
                                          r"at 750/15000: nz_max_g \(3\.\d+\)"):
        cdagger_stage.run_maneuver(narrow, "chandelle", _inputs(out, refs, tmp_path))
    assert not (tmp_path / "models").exists()


def test_bench_cdagger_times_each_part_of_an_iteration_and_both_budgets(setup) -> None:  # type: ignore[no-untyped-def]
    from pilotcore import maneuvers
    from pilotcore.bench.cdagger import BEFORE
    from pilotcore.bench.cdagger import bench as bench_cdagger

    project, _, refs = setup
    result = bench_cdagger(project, maneuvers.get("chandelle"), refs, flight_s=0.3, train_windows=96)
    grid = len(project.sweep.grid.points())
    assert result["aircraft"]["gain_search"] == grid * len(project.cdagger.gain_candidates)
    assert result["flown_s"] < result["duration_s"]
    assert result["float32"]["gain_search_s"] > 0.0 and result["float32"]["evaluation_s"] > 0.0
    # bfloat16 inference needs the native kernels (oneDNN's bfloat16 LSTM): the portable run leaves it out
    assert result["kernels"]["mode"] == "portable" and result["bfloat16"] is None
    assert result["bfloat16_max_command_difference"] is None and result["bfloat16_rollout_speedup"] is None
    after = project.cdagger
    assert result["after_vs_before_training"] == pytest.approx(
        after.epochs_per_iteration * after.max_train_windows
        / (BEFORE["epochs_per_iteration"] * BEFORE["max_train_windows"]))
    for name in ("before", "after"):
        row = result[name]
        assert row["iteration_s"] == pytest.approx(row["gain_search_s"] + row["evaluation_s"] + row["training_s"])
        assert 0.0 < row["training_share"] < 1.0
