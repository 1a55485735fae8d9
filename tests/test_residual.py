"""Residual TD3: the gymnasium environment, the TD3 variant's update schedule, the zero-start residual, the
evaluator's controller against the environment, safe loading, and the adapt stage end to end on JSBSim."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import kill_at_hold
from gymnasium.utils.env_checker import check_env

from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.ndi import SourceModelNDI
from pilotcore.data.demos import Limits, read_demo
from pilotcore.data.schema import ObsIndex
from pilotcore.errors import PilotcoreError
from pilotcore.evaluate.rollout import evaluate_points
from pilotcore.learn import env, residual, transfer
from pilotcore.learn.bc import TorchPolicy, normaliser
from pilotcore.learn.load import load_policy
from pilotcore.learn.policy import CompositeLSTMPolicy, PolicyArchitecture, save_model
from pilotcore.maneuvers import SPLIT_S
from pilotcore.maneuvers.reference import write_references
from pilotcore.stages import adapt
from pilotcore.stages.project import load_params

TINY = PolicyArchitecture(window=20, encoder_hidden=16, encoder_layers=1, decoder_hidden=8, head_hidden=(16,))


@pytest.fixture(scope="module")
def setup(repo_root: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """A tiny base policy fitted briefly on the target demo, and the split-S references."""
    from pilotcore.maneuvers.reference import load_reference

    out = tmp_path_factory.mktemp("residual")
    project = load_params(repo_root / "params.yaml")
    refs = out / "references"
    write_references(sorted((repo_root / "datasets" / "demos").glob("split_s*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    demo, _ = read_demo(repo_root / "datasets" / "demos" / "split_s_vt750_h15000.parquet",
                        Limits(sample_dt_s=0.05, min_samples=100))
    train, validation = transfer.demo_windows(demo, TINY.window, 0.15)
    torch.manual_seed(0)
    model = CompositeLSTMPolicy(TINY, *normaliser(train))
    transfer.fine_tune(model, train, validation, transfer.TransferConfig(epochs=30, patience=30, learning_rate=3e-3),
                       threads=1)
    save_model(model, out / "tl" / "split_s", {"stage": "tl", "maneuver": "split_s"})
    reference = load_reference(refs / "split_s_vt750_h15000.parquet")
    return project, out, refs, model, reference


def _env(project, model, reference, c_rl: float = 0.1, aircraft: str = "target"):  # type: ignore[no-untyped-def]
    return env.ManeuverTrackingEnv(lambda: make_aircraft(aircraft, project.fleet), reference, [(750.0, 15000.0)],
                                   TorchPolicy(model), env.EnvConfig(c_rl=c_rl))


@pytest.mark.integration
def test_env_passes_check_env_and_is_registered(setup) -> None:  # type: ignore[no-untyped-def]
    project, _, _, model, reference = setup
    check_env(_env(project, model, reference), skip_render_check=True)
    env.register()
    made = gym.make(env.ENV_ID, make_aircraft=lambda: make_aircraft("target", project.fleet), reference=reference,
                    trims=[(750.0, 15000.0)], base_policy=TorchPolicy(model))
    obs, _ = made.reset(seed=0)
    assert obs.shape == (env.N_OBSERVATIONS,) and np.all(np.abs(obs) <= 1.0)


@pytest.mark.integration
def test_same_seed_same_episode_and_reward_is_the_papers(setup) -> None:  # type: ignore[no-untyped-def]
    project, _, _, model, reference = setup
    actions = np.random.default_rng(1).uniform(-1, 1, (40, 4)).astype(np.float32)
    traces = []
    for _ in range(2):
        e = _env(project, model, reference)
        obs, _ = e.reset(seed=3)
        trace = [obs]
        for a in actions:
            obs, reward, terminated, truncated, info = e.step(a)
            assert reward == pytest.approx(e.dt - e.dt * (info["dp"] + info["dq"] + info["dr"]))
            assert np.allclose(info["command"], np.clip(info["base_command"] + 0.1 * a, env.COMMAND_LOW, 1.0))
            trace.append(obs)
            if terminated or truncated:
                break
        traces.append(np.array(trace))
    assert np.array_equal(traces[0], traces[1])


@pytest.mark.integration
def test_env_terminates_on_deviation_with_a_reason(setup) -> None:  # type: ignore[no-untyped-def]
    project, _, _, model, reference = setup
    e = _env(project, model, reference, c_rl=1.0)
    e.reset(seed=0)
    for _ in range(e.n_steps):
        _, _, terminated, truncated, info = e.step(np.array([0.0, -1.0, 1.0, 1.0], np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert "deviation" in info["reason"] or "departed" in info["reason"]


@pytest.mark.integration
def test_residual_starts_at_exactly_zero_and_targets_follow_their_own_schedule(setup) -> None:  # type: ignore[no-untyped-def]
    project, _, _, model, reference = setup
    config = dataclasses.replace(project.adapt, threads=1, batch_size=8, critic_only_updates=0)
    td3 = residual.make_td3(_env(project, model, reference), config)
    obs = torch.rand(16, env.N_OBSERVATIONS) * 2 - 1
    with torch.no_grad():
        assert torch.equal(td3.actor(obs), torch.zeros(16, 4))
    rng = np.random.default_rng(0)
    for _ in range(32):
        td3.replay_buffer.add(rng.uniform(-1, 1, (1, env.N_OBSERVATIONS)), rng.uniform(-1, 1, (1, env.N_OBSERVATIONS)),
                              rng.uniform(-1, 1, (1, 4)), np.array([0.01]), np.array([False]), [{}])
    td3._setup_learn(10)

    def snapshot(module: torch.nn.Module) -> list[torch.Tensor]:
        return [p.detach().clone() for p in module.parameters()]

    def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
        return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))

    actor0, critic_target0 = snapshot(td3.actor), snapshot(td3.critic_target)
    td3.train(gradient_steps=3, batch_size=8)
    assert same(actor0, snapshot(td3.actor)) and same(critic_target0, snapshot(td3.critic_target))
    td3.train(gradient_steps=1, batch_size=8)  # update 4: targets move, the actor does not yet
    assert not same(critic_target0, snapshot(td3.critic_target)) and same(actor0, snapshot(td3.actor))
    td3.train(gradient_steps=4, batch_size=8)  # update 8: the actor's first step
    assert not same(actor0, snapshot(td3.actor))

    held = residual.make_td3(_env(project, model, reference), dataclasses.replace(config, critic_only_updates=8))
    for _ in range(32):
        held.replay_buffer.add(rng.uniform(-1, 1, (1, env.N_OBSERVATIONS)), rng.uniform(-1, 1, (1, env.N_OBSERVATIONS)),
                               rng.uniform(-1, 1, (1, 4)), np.array([0.01]), np.array([False]), [{}])
    held._setup_learn(10)
    start = snapshot(held.actor)
    held.train(gradient_steps=8, batch_size=8)  # critic only: the residual is still exactly zero
    assert same(start, snapshot(held.actor))
    held.train(gradient_steps=8, batch_size=8)  # update 16: the actor's first step
    assert not same(start, snapshot(held.actor))


@pytest.mark.unit
def test_ou_noise_decays_per_step() -> None:
    noise = residual.DecayingOUNoise(4, std=0.1, theta=0.15, dt=0.05, decay=0.5, seed=0)
    for _ in range(60):
        noise()
    before = noise.state.copy()
    assert np.allclose(noise() - before * (1 - 0.15 * 0.05), 0.0, atol=1e-12)  # sigma 0.1 * 0.5**60 ~ 0


@pytest.mark.integration
def test_evaluator_controller_flies_exactly_what_the_env_flies(setup) -> None:  # type: ignore[no-untyped-def]
    project, _, _, model, reference = setup
    torch.manual_seed(5)
    actor = residual.actor_network((32, 32))
    for p in actor.parameters():
        torch.nn.init.normal_(p, std=0.3)
    config = env.EnvConfig(c_rl=0.1)
    e = _env(project, model, reference)
    obs, _ = e.reset(seed=0)
    rates = []
    for _ in range(60):
        with torch.no_grad():
            action = actor(torch.as_tensor(obs[None, :])).numpy()[0]
        obs, _, terminated, truncated, _ = e.step(action)
        rates.append(e.aircraft.observation()[0, ObsIndex.P_RPS : ObsIndex.R_RPS + 1])
        if terminated or truncated:
            break
    controller = residual.ResidualController(TorchPolicy(model), actor, reference, config)
    run = evaluate_points(make_aircraft("target", project.fleet), controller, reference, SPLIT_S, project.evaluate,
                          [(750.0, 15000.0)])[0]
    flown = run.table[1 : len(rates) + 1, ObsIndex.P_RPS : ObsIndex.R_RPS + 1]
    assert np.allclose(flown, np.array(rates)[: len(flown)], atol=1e-9)


@pytest.mark.integration
def test_adapt_stage_end_to_end_and_safe_loading(setup, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    project, out, refs, _, reference = setup
    project = dataclasses.replace(
        project, sweep=dataclasses.replace(project.sweep, maneuvers=("split_s",)),
        adapt=dataclasses.replace(project.adapt, timesteps=200, weight_sweep=(0.0,), threads=1, net_arch=(32, 32),
                                  warmup_steps=50, eval_every=100))
    metrics = adapt.run_stage(project, out / "tl", refs, tmp_path / "models", tmp_path / "adapt.json",
                              tmp_path / "adapt.rrd", tmp_path / "reports", tmp_path / "plots", tmp_path / "ckpt")
    assert not (tmp_path / "ckpt").exists(), "training checkpoints outlived the finished stage"
    rows = metrics["split_s"]
    for name in ("tl_nominal_target", "tl", "tl_td3", "ndi_source_model", "td3_scratch"):
        assert np.isfinite(rows[name]["pqr_mse"]) and rows[name]["duration_s"] > 0, name
    assert set(rows["weight_sweep"]) == {"tl_0pct", "tl_td3_0pct"}
    curve = json.loads((tmp_path / "plots" / "split_s.json").read_text())["curve"]
    assert curve and {"episode", "episode_reward", "q0"} <= set(curve[0])
    evaluations = json.loads((tmp_path / "plots" / "split_s_evaluations.json").read_text())["evaluations"]
    assert [e["timesteps"] for e in evaluations] == [0, 100, 200, 200]  # start, every 100, end
    best = max(evaluations, key=lambda e: e["eval_reward"])
    assert rows["kept_actor_of_step"] == best["timesteps"]
    scratch_card = json.loads((tmp_path / "models" / "adapt_scratch" / "split_s" / "card.json").read_text())
    scratch_best = max(scratch_card["evaluations"], key=lambda e: e["eval_reward"])
    assert rows["scratch_kept_actor_of_step"] == scratch_card["kept_actor_of_step"] == scratch_best["timesteps"]
    assert scratch_card["evaluations"] != evaluations, "the scratch card repeats the TL+TD3 run's evaluations"
    assert (tmp_path / "adapt_training.rrd").exists() and (tmp_path / "reports" / "adapt.md").exists()
    directory = tmp_path / "models" / "adapt" / "split_s"
    controller, card = load_policy(directory, reference, project.evaluate.sample_dt_s)
    assert card["base"]["path"] == str(out / "tl" / "split_s")
    again = evaluate_points(make_aircraft("updated_target", project.fleet), controller, reference, SPLIT_S,
                            project.evaluate, [(750.0, 15000.0)])[0]  # what `pilot eval --policy DIR` flies
    assert again.metrics["pqr_mse"] == pytest.approx(rows["tl_td3"]["pqr_mse"], rel=1e-9)
    td3 = residual.load_td3(directory, models_root=tmp_path / "models")  # the SB3 zip, hash-checked
    obs = np.zeros((1, env.N_OBSERVATIONS), dtype=np.float32)
    actor, _ = residual.load_residual(directory)
    with torch.no_grad():
        assert torch.equal(td3.actor(torch.as_tensor(obs)), actor(torch.as_tensor(obs)))
    with pytest.raises(PilotcoreError, match="opened only from the project's"):
        residual.load_td3(directory, models_root=tmp_path / "elsewhere")
    zip_file = directory / residual.SB3_FILE
    zipped = zip_file.read_bytes()
    zip_file.write_bytes(zipped + b"appended")
    with pytest.raises(PilotcoreError, match="SHA-256 does not match"):
        residual.load_td3(directory, models_root=tmp_path / "models")
    zip_file.write_bytes(zipped)
    actor_file = directory / residual.ACTOR_FILE
    raw = actor_file.read_bytes()
    actor_file.write_bytes(raw[:100] + bytes([raw[100] ^ 0xFF]) + raw[101:])
    with pytest.raises(PilotcoreError, match="SHA-256 does not match"):
        residual.load_residual(directory)


_TD3_TRAINING = """
import dataclasses
import json
import sys
from pathlib import Path

import torch

from pilotcore.aircraft.factory import make_aircraft
from pilotcore.stages.project import load_params
from pilotcore.learn import env, residual
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.policy import load_model
from pilotcore.maneuvers.reference import load_reference

params, base_dir, reference_file, checkpoint, out = sys.argv[1:6]
project = load_params(Path(params))
config = dataclasses.replace(project.adapt, timesteps=1200, warmup_steps=100, eval_every=400, critic_only_updates=200,
                             net_arch=(32, 32), threads=1, buffer_size=5000)
base = TorchPolicy(load_model(Path(base_dir))[0])
reference = load_reference(Path(reference_file))
updated = project.fleet
make_env = lambda: env.ManeuverTrackingEnv(lambda: make_aircraft("updated_target", updated), reference,  # noqa: E731
                                           [(750.0, 15000.0)], base, config.env)
model, curves, _ = residual.train(make_env, config, "kill-test", Path(checkpoint) if checkpoint != "-" else None,
                                  key="test", checkpoint_every_s=0.0)
torch.save(model.policy.state_dict(), out)
Path(out + ".json").write_text(json.dumps(curves))
"""


@pytest.mark.system
def test_kill_minus_nine_mid_td3_training_then_resume_matches_uninterrupted(setup, repo_root: Path,  # type: ignore[no-untyped-def]
                                                                            tmp_path: Path) -> None:
    """TD3 training killed with SIGKILL part-way, run again: it resumes at the last episode boundary and ends
    with the same networks (actor, critic, targets) and the same curves as a run never interrupted."""
    import subprocess
    import sys

    _, out, refs, _, _ = setup
    args = [str(repo_root / "params.yaml"), str(out / "tl" / "split_s"), str(refs / "split_s_vt750_h15000.parquet")]
    base = subprocess.run([sys.executable, "-c", _TD3_TRAINING, *args, "-", str(tmp_path / "plain.pt")],
                          capture_output=True, text=True, timeout=300)
    assert base.returncode == 0, base.stderr[-2000:]
    ckpt = tmp_path / "ckpt" / "td3.pt"
    command = [sys.executable, "-c", _TD3_TRAINING, *args, str(ckpt), str(tmp_path / "resumed.pt")]
    held = kill_at_hold(command, "td3-step", 300, tmp_path / "held.json", 240)
    assert not (tmp_path / "resumed.pt").exists()
    state = torch.load(ckpt, weights_only=True)
    # held at the first episode-boundary checkpoint past step 300: that is the state on disk
    assert not state["finished"] and state["num_timesteps"] == held["n"] and 300 <= held["n"] < 1200
    finished = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr[-2000:]
    assert f"resumed from {ckpt} at step {state['num_timesteps']}" in finished.stderr
    plain, resumed = (torch.load(tmp_path / f"{n}.pt", weights_only=True) for n in ("plain", "resumed"))
    assert plain.keys() == resumed.keys()
    for name in plain:
        assert torch.equal(plain[name], resumed[name]), name
    assert (json.loads((tmp_path / "plain.pt.json").read_text())
            == json.loads((tmp_path / "resumed.pt.json").read_text()))
    assert torch.load(ckpt, weights_only=True)["finished"]


@pytest.mark.physics
def test_the_default_ndi_misses_the_chandelle_on_the_updated_target_and_doubled_gains_complete_it(
        repo_root: Path, tmp_path: Path) -> None:
    """How tight the Chandelle's criterion is (README, "Residual TD3"): the NDI built on the source model tracks
    the updated target to PQR-MSE 5e-4 and misses it (heading 160 deg, bank -22 deg at exit); with its gains
    doubled it tracks to 1.4e-4 and completes. TL flies at 1.9e-2 there."""
    from pilotcore.evaluate.rollout import fly_point
    from pilotcore.maneuvers import CHANDELLE
    from pilotcore.maneuvers.reference import load_reference
    from pilotcore.stages.project import source_params

    project = load_params(repo_root / "params.yaml")
    write_references([repo_root / "datasets" / "demos" / "chandelle_vt750_h15000.parquet"], tmp_path,
                     project.references, Limits(sample_dt_s=project.demos.sample_dt_s,
                                                min_samples=project.demos.min_samples))
    reference = load_reference(tmp_path / "chandelle_vt750_h15000.parquet")
    runs = {}
    for scale in (1.0, 2.0):
        ndi = dataclasses.replace(project.ndi, **{k: scale * getattr(project.ndi, k) for k in (
            "kp_p_rps", "kp_q_rps", "kp_r_rps", "ki_p", "ki_q", "ki_r")})
        runs[scale] = fly_point(make_aircraft("updated_target", project.fleet),
                                SourceModelNDI(ndi, source_params(project)), reference, CHANDELLE,
                                project.evaluate, (750.0, 15000.0))
    assert not runs[1.0].completed and runs[2.0].completed, {s: r.completion_reasons for s, r in runs.items()}
    assert runs[2.0].metrics["pqr_mse"] < 0.5 * runs[1.0].metrics["pqr_mse"] < 5e-4
