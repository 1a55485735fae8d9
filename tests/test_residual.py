"""Residual TD3: the gymnasium environment, the TD3 variant's update schedule, the zero-start residual, the
evaluator's controller against the environment, safe loading, and the adapt stage end to end on JSBSim."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import kill_at_hold
from gymnasium.utils.env_checker import check_env

from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, TargetParams
from pilotcore.bench.adapt import LEVERS, bench, lever_configs
from pilotcore.control.ndi import SourceModelNDI
from pilotcore.data.demos import Limits, read_demo
from pilotcore.data.schema import ObsIndex
from pilotcore.errors import PilotcoreError
from pilotcore.evaluate.rollout import evaluate_points
from pilotcore.learn import env, residual, transfer, vecenv
from pilotcore.learn.bc import TorchPolicy, normaliser
from pilotcore.learn.load import load_policy
from pilotcore.learn.policy import CompositeLSTMPolicy, PolicyArchitecture, save_model
from pilotcore.maneuvers import SPLIT_S
from pilotcore.maneuvers.reference import PAPER_TRIM, write_references
from pilotcore.record import read_entity_rows
from pilotcore.stages import adapt
from pilotcore.stages.project import load_params

HEAVIER = TargetParams(model="f16", empty_weight_lbf=21526.0, ixx_slugft2=11395.2, iyy_slugft2=66976.8,
                       izz_slugft2=75720.0, ixz_slugft2=-1178.4)
"""The f16 heavier by 20 % of its gross weight, inertias scaled alike (the paper's kind of change)."""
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


def _env(project, model, reference, c_rl: float = 0.1, aircraft: str = "target",  # type: ignore[no-untyped-def]
         integral: float = 0.0, mode: str = "paper"):
    return env.ManeuverTrackingEnv(lambda: make_aircraft(aircraft, project.fleet), reference, [PAPER_TRIM],
                                   TorchPolicy(model), env.EnvConfig(c_rl=c_rl, integral_scale_rad=integral,
                                                                     observation=mode, reward=mode),
                                   SPLIT_S.criterion)


@pytest.mark.integration
def test_env_passes_check_env_and_is_registered(setup) -> None:  # type: ignore[no-untyped-def]
    project, _, _, model, reference = setup
    check_env(_env(project, model, reference), skip_render_check=True)
    env.register()
    made = gym.make(env.ENV_ID, make_aircraft=lambda: make_aircraft("target", project.fleet), reference=reference,
                    trims=[PAPER_TRIM], base_policy=TorchPolicy(model))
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


def _vec(project, model, reference, n: int, sync: int = 0, c_rl: float = 0.1):  # type: ignore[no-untyped-def]
    return vecenv.ManeuverTrackingVecEnv(lambda: make_aircraft("target", project.fleet), reference,
                                         [PAPER_TRIM], TorchPolicy(model), env.EnvConfig(c_rl=c_rl), n, 0, sync)


@pytest.mark.integration
def test_vec_env_rows_fly_exactly_what_the_gym_env_flies_and_restart_on_their_own(setup) -> None:  # type: ignore[no-untyped-def]
    """The batched environment against the plain one: a row given the plain environment's actions sees the
    same observations and rewards (to float32 rounding: the base policy runs as a batch of 3 instead of 1),
    while the rows beside it depart and restart alone."""
    project, _, _, model, reference = setup
    actions = np.random.default_rng(2).uniform(-0.05, 0.05, (120, 4)).astype(np.float32)
    plain = _env(project, model, reference, c_rl=1.0)
    obs, _ = plain.reset(seed=0)
    batched = _vec(project, model, reference, 3, c_rl=1.0)
    first = batched.reset()
    # Rows of one batched call agree to rounding, not bit for bit: a matrix kernel may round row 0 and row 1 of a
    # batch differently on one CPU and alike on another.
    assert np.allclose(first[0], obs, atol=1e-6) and np.allclose(first[0], first[1], atol=1e-6)
    hard = np.array([0.0, -1.0, 1.0, 1.0], np.float32)  # rows 1 and 2 pull hard: they depart early
    restarted = False
    for action in actions:
        obs, reward, terminated, truncated, _ = plain.step(action)
        batch_obs, rewards, dones, infos = batched.step(np.stack([action, hard, hard]))
        assert rewards[0] == pytest.approx(reward, abs=1e-6)
        if terminated or truncated:
            assert dones[0] and np.allclose(infos[0]["terminal_observation"], obs, atol=1e-5)
            break
        assert not dones[0] and np.allclose(batch_obs[0], obs, atol=1e-5)
        if dones[1]:
            restarted = True
            assert "terminal_observation" in infos[1] and not infos[1]["TimeLimit.truncated"]
            assert batched.k[1] == 0 and np.array_equal(batch_obs[1], first[1])  # a fresh episode at the trim
    assert restarted, "the hard-pulling rows never ended an episode"


@pytest.mark.integration
def test_vec_env_restarts_every_copy_together_every_sync_steps_as_truncated(setup) -> None:  # type: ignore[no-untyped-def]
    project, _, _, model, reference = setup
    batched = _vec(project, model, reference, 2, sync=5)
    first = batched.reset()
    for step in range(1, 6):
        obs, _, dones, infos = batched.step(np.zeros((2, 4), np.float32))
        assert dones.all() == (step == 5)
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert np.array_equal(obs, first) and (batched.k == 0).all()


@pytest.mark.unit
def test_ou_noise_is_independent_per_environment_and_resets_per_row() -> None:
    noise = residual.DecayingOUNoise(4, std=0.1, theta=0.15, dt=0.05, decay=0.0, seed=0, n_envs=3)
    draws = noise()
    assert draws.shape == (3, 4) and not np.allclose(draws[0], draws[1])
    noise.reset(indices=[1])
    assert np.all(noise.state[1] == 0.0) and np.all(noise.state[0] != 0.0)


@pytest.mark.unit
def test_c_rl_follows_the_papers_rule_from_the_measured_deviation() -> None:
    config = residual.AdaptConfig(c_rl_per_deviation=0.8, c_rl_min=0.05)
    assert residual.c_rl_for(0.0, config) == 0.05
    assert residual.c_rl_for(0.25, config) == pytest.approx(0.2)
    assert residual.c_rl_for(0.5, config) > residual.c_rl_for(0.25, config)  # a larger change, a larger C_RL
    assert residual.c_rl_for(5.0, config) == 1.0
    assert residual.c_rl_for(0.5, residual.AdaptConfig()) == residual.AdaptConfig().env.c_rl  # rule off


@pytest.mark.unit
def test_ou_noise_decays_per_step() -> None:
    noise = residual.DecayingOUNoise(4, std=0.1, theta=0.15, dt=0.05, decay=0.5, seed=0)
    for _ in range(60):
        noise()
    before = noise.state.copy()
    assert np.allclose(noise() - before * (1 - 0.15 * 0.05), 0.0, atol=1e-12)  # sigma 0.1 * 0.5**60 ~ 0


@pytest.mark.integration
@pytest.mark.parametrize(("integral", "mode"), [(0.0, "paper"), (0.5, "paper"), (0.0, "completion")])
def test_evaluator_controller_flies_exactly_what_the_env_flies(setup, integral: float, mode: str) -> None:  # type: ignore[no-untyped-def]
    """Also with the integrated errors in the observation (the evaluator integrates them as the env does), and
    with the completion observation (the ideal attitude integrated alike)."""
    project, _, _, model, reference = setup
    config = env.EnvConfig(c_rl=0.1, integral_scale_rad=integral, observation=mode, reward=mode)
    torch.manual_seed(5)
    actor = residual.actor_network((32, 32), config.n_observations)
    for p in actor.parameters():
        torch.nn.init.normal_(p, std=0.3)
    e = _env(project, model, reference, integral=integral, mode=mode)
    size = env.N_COMPLETION_OBSERVATIONS if mode == "completion" else env.N_OBSERVATIONS
    assert e.observation_space.shape == (size + (3 if integral else 0),)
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
                          [PAPER_TRIM])[0]
    flown = run.table[1 : len(rates) + 1, ObsIndex.P_RPS : ObsIndex.R_RPS + 1]
    assert np.allclose(flown, np.array(rates)[: len(flown)], atol=1e-9)


@pytest.mark.integration
def test_adapt_stage_end_to_end_and_safe_loading(setup, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    project, out, refs, _, reference = setup
    project = dataclasses.replace(
        project, sweep=dataclasses.replace(project.sweep, maneuvers=("split_s",)),
        adapt=dataclasses.replace(project.adapt, timesteps=200, maneuver_timesteps=residual.ManeuverSteps(),
                                  change_sweep=(0.0, 1.0), threads=1, net_arch=(32, 32), warmup_steps=48,
                                  eval_every=96, n_envs=4, critic_only_updates=0))
    result = adapt.run(project, adapt.AdaptInputs(out / "tl", refs, tmp_path / "ckpt"))
    assert not (tmp_path / "models").exists()  # run computes (and checkpoints its training); only write writes
    assert {p.name for p in (tmp_path / "ckpt").iterdir()} == {"split_s-tl_td3.pt", "split_s-td3_scratch.pt"}
    metrics = adapt.write(project, result, adapt.AdaptOutputs(tmp_path / "models", tmp_path / "adapt.json",
                                                              tmp_path / "adapt.rrd", tmp_path / "reports",
                                                              tmp_path / "plots"))
    assert metrics == result.metrics(tmp_path / "adapt.rrd")
    loaded, _ = residual.load_residual(tmp_path / "models" / "adapt" / "split_s")  # what run flew is what was written
    flown = result.maneuvers["split_s"].tl_td3.actor_state
    assert all(torch.equal(v, flown[k]) for k, v in loaded.state_dict().items())
    rows = metrics["split_s"]
    for name in ("tl_nominal_target", "tl", "tl_td3", "ndi_source_model", "td3_scratch"):
        assert np.isfinite(rows[name]["pqr_mse"]) and rows[name]["duration_s"] > 0, name
    assert set(rows["change_sweep"]) == {"x0", "x1", "x1.25"}  # and the extrapolation beyond the training sizes
    assert rows["change_sweep"]["x0"]["deviation"] == 0.0 < rows["change_sweep"]["x1"]["deviation"]
    assert rows["change_sweep"]["x1"]["deviation"] == pytest.approx(rows["deviation"])
    # the sizes fly as one batch: the base policy's batched rows agree to rounding, not bit for bit
    assert rows["change_sweep"]["x1"]["tl_td3"]["pqr_mse"] == pytest.approx(rows["tl_td3"]["pqr_mse"], rel=1e-5)
    assert rows["change_sweep"]["x0"]["tl"]["pqr_mse"] == pytest.approx(rows["tl_nominal_target"]["pqr_mse"],
                                                                        rel=1e-5)
    assert 0.0 < rows["c_rl"] <= 1.0
    curve = json.loads((tmp_path / "plots" / "split_s.json").read_text())["curve"]
    assert curve and {"episode", "episode_reward", "q0"} <= set(curve[0])
    evaluations = json.loads((tmp_path / "plots" / "split_s_evaluations.json").read_text())["evaluations"]
    assert [e["timesteps"] for e in evaluations] == [0, 96, 192, 200]  # start, every 96, end
    assert all({"pqr_mse", "completed"} <= set(e) for e in evaluations)
    best = max(evaluations, key=lambda e: (e["completed"], -e["pqr_mse"]))
    assert rows["kept_actor_of_step"] == best["timesteps"]
    # selected on the validation starts, reported on the test starts beside them
    assert rows["selection"]["starts"] == project.adapt.validation_starts
    assert rows["selection"]["pqr_mse_median"] == best["pqr_mse"]
    assert rows["selection"]["completion_rate"] == best["completed"]
    for policy in ("tl", "tl_td3"):
        test = rows["test"][policy]
        assert test["updated"]["of"] == 1 + project.evaluate.off_grid_trims + project.evaluate.perturbed_starts
        assert test["demo"]["pqr_mse_median"] == pytest.approx(rows[policy]["pqr_mse"], rel=1e-12)
    sizes = [d["size"] for d in rows["designs"]]  # every design trained or flown on, each measured once
    assert sizes == sorted({*project.adapt.train_change, *project.adapt.change_sweep, 1.25})
    assert all(0.0 < d["c_rl"] <= 1.0 for d in rows["designs"])
    scratch_card = json.loads((tmp_path / "models" / "adapt_scratch" / "split_s" / "card.json").read_text())
    learned = [e for e in scratch_card["evaluations"] if e["actor_moved"]]  # its zero actor is never kept
    assert learned and not scratch_card["evaluations"][0]["actor_moved"]
    scratch_best = max(learned, key=lambda e: e["eval_reward"])
    assert rows["scratch_kept_actor_of_step"] == scratch_card["kept_actor_of_step"] == scratch_best["timesteps"] > 0
    assert scratch_card["evaluations"] != evaluations, "the scratch card repeats the TL+TD3 run's evaluations"
    first_return = scratch_card["evaluations"][0]["eval_reward"]
    assert rows["td3_scratch_learned"] == (scratch_best["eval_reward"] > first_return)
    assert ("did not learn" in rows["td3_scratch_summary"]) != rows["td3_scratch_learned"]
    assert f"best actor (step {scratch_best['timesteps']}) flies" in rows["td3_scratch_summary"]
    rows_of = read_entity_rows(tmp_path / "adapt_training.rrd")  # the curves (+ 1 row: the series style)
    assert rows_of["/training/split_s/tl_td3/evaluation_pqr_mse"] == len(evaluations) + 1
    assert rows_of["/training/split_s/tl_td3/evaluation_completed"] == len(evaluations) + 1
    assert rows_of["/training/split_s/tl_td3/episode_reward"] == len(curve) + 1
    assert rows_of["/training/split_s/td3_scratch/episode_reward"] == scratch_card["episodes"] + 1 > 1
    report = (tmp_path / "reports" / "adapt.md").read_text()
    assert "Measured deviation" in report and "| x1 |" in report and "Learning curve" in report
    assert "| test: off-grid |" in report and f"| selection ({project.adapt.validation_starts}) |" in report
    assert (tmp_path / "adapt_training.rrd").exists() and (tmp_path / "reports" / "adapt.md").exists()
    directory = tmp_path / "models" / "adapt" / "split_s"
    controller, card = load_policy(directory, reference, project.evaluate.sample_dt_s)
    assert card["base"]["path"] == str(out / "tl" / "split_s")
    again = evaluate_points(make_aircraft("updated_target", project.fleet), controller, reference, SPLIT_S,
                            project.evaluate, [PAPER_TRIM])[0]  # what `pilot eval --policy DIR` flies
    assert again.metrics["pqr_mse"] == pytest.approx(rows["tl_td3"]["pqr_mse"], rel=1e-9)
    td3 = residual.load_td3(directory, models_root=tmp_path / "models")  # the SB3 zip, hash-checked
    obs = np.zeros((1, project.adapt.env.n_observations), dtype=np.float32)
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
from pilotcore.learn import residual, vecenv
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.policy import load_model
from pilotcore.maneuvers import SPLIT_S
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference

params, base_dir, reference_file, checkpoint, out = sys.argv[1:6]
project = load_params(Path(params))
config = dataclasses.replace(project.adapt, timesteps=2400, warmup_steps=100, eval_every=200, critic_only_updates=200,
                             net_arch=(32, 32), threads=1, buffer_size=5000, n_envs=2)
base = TorchPolicy(load_model(Path(base_dir))[0])
reference = load_reference(Path(reference_file))
updated = project.fleet
make_env = lambda n, seed, sync: vecenv.ManeuverTrackingVecEnv(  # noqa: E731
    lambda: make_aircraft("updated_target", updated), reference, [PAPER_TRIM], base, config.env, n, seed, sync,
    criterion=SPLIT_S.criterion)
model, curves, _ = residual.train(make_env, config, "kill-test", Path(checkpoint) if checkpoint != "-" else None,
                                  key="test", checkpoint_every_s=0.0)
torch.save(model.policy.state_dict(), out)
Path(out + ".json").write_text(json.dumps(curves))
"""


@pytest.mark.system
def test_kill_minus_nine_mid_td3_training_then_resume_matches_uninterrupted(setup, repo_root: Path,  # type: ignore[no-untyped-def]
                                                                            tmp_path: Path) -> None:
    """TD3 training killed with SIGKILL part-way, run again: it resumes at the last step where its environments
    restarted together and ends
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
    # held at the first common-restart checkpoint past step 300: that is the state on disk
    assert not state["finished"] and state["num_timesteps"] == held["n"] and 300 <= held["n"] < 2400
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
def test_the_default_ndi_misses_the_chandelle_on_the_heavier_target_and_doubled_gains_complete_it(
        repo_root: Path, tmp_path: Path) -> None:
    """How tight the Chandelle's criterion is (docs/results.md): the NDI built on the source model tracks the
    20 % heavier target to PQR-MSE 5e-4 and misses it (heading 160 deg, bank -22 deg at exit); with its gains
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
        runs[scale] = fly_point(JSBSimAircraft(HEAVIER),
                                SourceModelNDI(ndi, source_params(project)), reference, CHANDELLE,
                                project.evaluate, PAPER_TRIM)
    assert not runs[1.0].completed and runs[2.0].completed, {s: r.completion_reasons for s, r in runs.items()}
    assert runs[2.0].metrics["pqr_mse"] < 0.5 * runs[1.0].metrics["pqr_mse"] < 5e-4


@pytest.mark.integration
def test_bench_adapt_runs_the_single_environment_path_beside_a_lever_at_the_same_budget(setup) -> None:  # type: ignore[no-untyped-def]
    project, out, refs, _, _ = setup
    project = dataclasses.replace(project, adapt=dataclasses.replace(
        project.adapt, net_arch=(32, 32), warmup_steps=16, eval_every=48, critic_only_updates=0, threads=1))
    configs = lever_configs(project.adapt, 96)
    assert len(configs) == len(LEVERS) + 1 and configs[0][1].n_envs == 1 and configs[0][1].env.c_rl == 0.1
    assert configs[-1][1] == dataclasses.replace(project.adapt, timesteps=96)  # the last row is params.yaml's
    result = bench(project, "split_s", out / "tl", refs, 96, only=len(configs) - 1)
    first, configured = result["rows"]
    assert first["n_envs"] == 1 and configured["n_envs"] == project.adapt.n_envs
    assert first["speedup_vs_single_env"] == 1.0
    assert configured["speedup_vs_single_env"] == pytest.approx(configured["steps_per_s"] / first["steps_per_s"])
    assert all(np.isfinite(row["pqr_mse"]) and row["timesteps"] == 96 for row in result["rows"])


_SAVE_TD3 = """
import sys
from pathlib import Path
import pilotcore
import gymnasium as gym
from stable_baselines3 import TD3
from pilotcore.learn.residual import td3_zip_bytes
model = TD3("MlpPolicy", gym.make("Pendulum-v1"), seed=0, learning_starts=10, policy_kwargs={"net_arch": [8]})
model.learn(40)
Path(sys.argv[1]).write_bytes(td3_zip_bytes(model))
"""


@pytest.mark.unit
def test_an_sb3_zip_has_the_same_bytes_from_two_processes_and_loads(tmp_path: Path) -> None:
    """SB3's own save holds wall-clock times, this machine's kernel version and memory addresses; the written zip
    holds none of them, so the adapt stage's models hash alike on any machine, and SB3 still loads it."""
    from stable_baselines3 import TD3

    for name in ("a.zip", "b.zip"):
        subprocess.run([sys.executable, "-c", _SAVE_TD3, str(tmp_path / name)], check=True, capture_output=True)
    assert (tmp_path / "a.zip").read_bytes() == (tmp_path / "b.zip").read_bytes()
    with zipfile.ZipFile(tmp_path / "a.zip") as saved:
        assert b" at 0x" not in saved.read("data") and b"Linux" not in saved.read("system_info.txt")
    assert TD3.load(str(tmp_path / "a.zip")).num_timesteps == 40


@pytest.mark.unit
def test_a_maneuver_budget_replaces_timesteps_for_that_maneuver_only() -> None:
    config = residual.AdaptConfig(timesteps=4000, maneuver_timesteps=residual.ManeuverSteps(chandelle=8000))
    assert config.for_maneuver("chandelle").timesteps == 8000
    assert config.for_maneuver("chandelle").maneuver_timesteps == config.maneuver_timesteps
    assert config.for_maneuver("split_s") is config
