"""Adaptation that generalises: the ideal attitude, whole training episodes, the completion reward, the replay
batch's discounts, the C_RL shortfall rule, and validation and test starts that never meet."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from pilotcore.aircraft.change import Probe
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft
from pilotcore.data.demos import Limits
from pilotcore.data.schema import ObsIndex
from pilotcore.errors import ConfigError
from pilotcore.evaluate.rollout import WindowPolicyController, fly_point
from pilotcore.learn import attitude, env, residual, starts, vecenv
from pilotcore.maneuvers import SPLIT_S
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference, write_references
from pilotcore.stages.project import load_params


@pytest.mark.unit
def test_the_ideal_attitude_integrates_rates_exactly_and_through_the_vertical() -> None:
    ideal = attitude.IdealAttitude(2)
    ideal.start(np.zeros(2), np.zeros(2), np.zeros(2))
    for _ in range(1000):  # 0.2 rad/s yaw for 10 s: 2 rad of heading; 0.314 rad/s pitch for 10 s: a half loop
        ideal.advance(np.array([[0.0, 0.0, 0.2], [0.0, np.pi / 10.0, 0.0]]), 0.01)
    assert ideal.psi[0] == pytest.approx(2.0, abs=1e-9)
    # the half loop passes the vertical and ends inverted, heading reversed: no singularity on the way
    assert np.allclose(ideal.matrix[1], np.diag([-1.0, 1.0, -1.0]), atol=1e-9)
    assert abs(abs(ideal.psi[1]) - np.pi) < 1e-6
    rotation, heading = ideal.errors(np.zeros(2), np.zeros(2), np.array([2.0, 0.0]))
    assert np.allclose(rotation[0], 0.0, atol=1e-9) and heading[0] == pytest.approx(0.0, abs=1e-9)
    assert np.linalg.norm(rotation[1]) == pytest.approx(np.pi, abs=1e-6)  # half a turn away from level


@pytest.mark.unit
def test_rotation_vector_inverts_rodrigues() -> None:
    rng = np.random.default_rng(0)
    omega = rng.uniform(-2.0, 2.0, (50, 3))
    matrices = attitude.rotation(omega, 0.5)
    assert np.allclose(matrices @ np.swapaxes(matrices, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(attitude.rotation_vector(matrices), omega * 0.5, atol=1e-9)


@pytest.mark.unit
def test_terminal_reward_is_the_criterions_margins_in_tolerances() -> None:
    obs = np.zeros((3, 18))
    obs[:, ObsIndex.PSI_RAD] = np.radians([180.0, 170.0, 120.0])
    obs[:, ObsIndex.PHI_RAD] = np.radians([0.0, 7.5, -180.0])
    reward = env.terminal_reward(SPLIT_S.criterion, np.zeros(3), obs, 2.0)
    # margins (15 - |dpsi|) / 15 and (15 - |bank|) / 15, each clipped to [-3, 1]
    assert reward == pytest.approx([2.0 * (1.0 + 1.0), 2.0 * (5 / 15 + 0.5), 2.0 * (-3.0 - 3.0)])


@pytest.mark.unit
def test_the_critic_target_uses_the_replay_batchs_discounts(monkeypatch: pytest.MonkeyPatch) -> None:
    """n-step returns carry their own discount per sample: a discount of 0 leaves the reward alone."""
    space_env = _tiny_env()
    model = residual.make_td3(space_env, residual.AdaptConfig(threads=1, batch_size=4, net_arch=(8,)))
    model._setup_learn(10)
    n = space_env.observation_space.shape[0]
    batch = ReplayBufferSamples(torch.rand(4, n), torch.rand(4, 4), torch.rand(4, n), torch.zeros(4, 1),
                                torch.full((4, 1), 0.5), discounts=torch.zeros(4, 1))
    targets: list[torch.Tensor] = []
    original = residual.functional.mse_loss

    def spy(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        targets.append(target.detach().clone())
        return original(q, target)

    monkeypatch.setattr(residual.functional, "mse_loss", spy)
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *a, **k: batch)
    model.train(gradient_steps=1, batch_size=4)
    assert torch.equal(targets[0], batch.rewards)
    targets.clear()
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *a, **k: batch._replace(discounts=None))
    model.train(gradient_steps=1, batch_size=4)
    assert not torch.equal(targets[0], batch.rewards)  # without discounts: gamma times the next value


def _tiny_env():  # type: ignore[no-untyped-def]
    import gymnasium as gym

    class Tiny(gym.Env):  # type: ignore[type-arg]
        observation_space = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

        def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
            return np.zeros(5, np.float32), {}

        def step(self, action):  # type: ignore[no-untyped-def]
            return np.zeros(5, np.float32), 0.0, False, False, {}

    return Tiny()


@pytest.mark.unit
def test_the_shortfall_rule_scales_with_the_response_lost() -> None:
    config = residual.AdaptConfig(c_rl_rule="shortfall", c_rl_min=0.02)
    assert residual.c_rl_for(0.0, config, 0.3) == 0.02
    assert residual.c_rl_for(0.5, config, 0.3) == pytest.approx(0.3)  # half the response: TL's excursion again
    assert residual.c_rl_for(0.25, config, 0.3) == pytest.approx(0.1)
    assert residual.c_rl_for(0.95, config, 0.3) == 1.0


@pytest.mark.unit
def test_validation_and_test_starts_never_meet_and_cover_the_sets(repo_root: Path) -> None:
    project = load_params(repo_root / "params.yaml")
    validation = starts.validation_starts(project.adapt, PAPER_TRIM)
    test = starts.test_starts(project.adapt, project.evaluate, PAPER_TRIM)
    assert len(validation) == project.adapt.validation_starts
    assert sum(s.perturb_seed is not None for s in validation) == len(validation) // 2
    assert len(test["off_grid"]) >= 8 and len(test["perturbed"]) >= 8 and len(test["demo"]) == 1
    assert [s.size for s in test["change"]] == sorted({*project.adapt.change_sweep, starts.EXTRAPOLATION})
    tested = {(s.vt_fps, s.h_ft, s.size, s.perturb_seed) for kind in test.values() for s in kind}
    assert not tested & {(s.vt_fps, s.h_ft, s.size, s.perturb_seed) for s in validation}
    assert all((s.vt_fps, s.h_ft) != PAPER_TRIM for s in validation)
    (vt_lo, vt_hi), (h_lo, h_hi) = starts.training_box(project.adapt, PAPER_TRIM)
    assert all(vt_lo <= s.vt_fps <= vt_hi and h_lo <= s.h_ft <= h_hi for s in validation + test["off_grid"])


@pytest.fixture(scope="module")
def split_s(repo_root: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]

    project = load_params(repo_root / "params.yaml")
    refs = tmp_path_factory.mktemp("refs")
    write_references(sorted((repo_root / "datasets" / "demos").glob("split_s*.parquet")), refs, project.references,
                     Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    return project, load_reference(refs / "split_s_vt750_h15000.parquet")


class _HoldTrim:
    """A window policy that returns the trim command of its first window (what a base policy looks like)."""

    window_rows = 4

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        command = observations[:, 0, ObsIndex.THROTTLE :].copy()
        command[:, 1:] /= np.array([25.0, 21.5, 30.0])
        return command


@pytest.mark.integration
def test_whole_episodes_restart_together_at_the_reference_length_and_count_only_completed_ones(split_s) -> None:  # type: ignore[no-untyped-def]
    project, reference = split_s
    config = env.EnvConfig(observation="completion", reward="completion")
    batched = vecenv.ManeuverTrackingVecEnv(lambda: make_aircraft("target", project.fleet), reference, [PAPER_TRIM],
                                            _HoldTrim(), config, 2, 0, -1, criterion=SPLIT_S.criterion)
    assert batched.sync_every == batched.n_steps == 479  # 23.9 s at 0.05 s
    batched.reset()
    hard = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, -1.0, 1.0, 1.0]], np.float32)
    ended: list[tuple[int, int, dict]] = []
    for step in range(1, batched.n_steps + 1):
        _, rewards, dones, infos = batched.step(hard)
        ended += [(step, i, infos[i] | {"reward": float(rewards[i])}) for i in np.flatnonzero(dones)]
        if dones.all():
            break
    first_row = [e for e in ended if e[1] == 0]
    # row 0 holds the trim: never completes the maneuver but is never cut before the reference's end either
    assert [step for step, _, _ in first_row] == [batched.n_steps] or first_row[0][2]["reason"]
    early = [info for step, i, info in ended if i == 1 and step < batched.n_steps]
    assert early and not early[0]["completed_reference"] and early[0]["reason"]
    # ended early: every completion margin counts at its floor
    assert early[0]["reward"] <= batched.dt - 2.0 * env.TERMINAL_CLIP * config.terminal_weight
    last = [info for step, _, info in ended if step == batched.n_steps]
    for info in last:  # cut at the sync: truncated, bootstrapped, not counted as a reference completed
        if not info["reason"] and not info["completed_reference"]:
            assert info["TimeLimit.truncated"]


@pytest.mark.integration
def test_fly_starts_flies_each_start_on_its_own_design_as_a_lone_aircraft_would(split_s) -> None:  # type: ignore[no-untyped-def]
    project, reference = split_s
    policy = _HoldTrim()
    designs = starts.Designs(project.fleet.targets["target"], project.fleet.targets["updated_target"],
                             project.adapt, Probe(), 0.3)
    chosen = [starts.Start("a", 750.0, 15000.0, 1.0), starts.Start("b", 700.0, 14000.0, 0.5)]
    runs = starts.fly_starts(chosen, designs, lambda c_rl: WindowPolicyController(policy, 0.05), reference[:400],
                             SPLIT_S, project.evaluate)
    alone = fly_point(make_aircraft("updated_target", project.fleet), WindowPolicyController(policy, 0.05),
                      reference[:400], SPLIT_S, project.evaluate, (750.0, 15000.0))
    assert np.array_equal(runs[0].table, alone.table)
    half = fly_point(JSBSimAircraft(designs(0.5).params), WindowPolicyController(policy, 0.05), reference[:400],
                     SPLIT_S, project.evaluate, (700.0, 14000.0))
    assert np.array_equal(runs[1].table, half.table)
    assert designs(0.0).c_rl == project.adapt.c_rl_min < designs(0.5).c_rl < designs(1.0).c_rl
    assert designs.table()[0]["size"] == 0.0


@pytest.mark.unit
def test_adapt_config_refuses_unknown_modes_in_one_line() -> None:

    for changes in ({"restart": "never"}, {"learner": "ppo"}, {"c_rl_rule": "guess"}, {"train_change": (3.0,)}):
        with pytest.raises(ConfigError, match=r"^adapt"):
            dataclasses.replace(residual.AdaptConfig(), **changes).validate("adapt")
    with pytest.raises(ConfigError, match=r"env\.observation"):
        residual.replace_env(residual.AdaptConfig(), observation="pixels").validate("adapt")


@pytest.mark.unit
@pytest.mark.parametrize("overlay", [None, "params-paper.yaml"])
def test_both_profiles_train_whole_episodes_selected_on_validation_starts(repo_root: Path,
                                                                         overlay: str | None) -> None:
    """The quick and the paper profile: the copies restart together only at the reference's length (so an
    episode is never cut before the reference's end by a common restart), the completion objective, the
    selection on validation starts, the test sets the issue's judgement needs."""
    project = load_params(repo_root / "params.yaml", repo_root / overlay if overlay else None)
    config = project.adapt
    assert config.n_envs > 1 and config.sync_every == -1 and config.restart == "whole"
    assert config.env.observation == config.env.reward == "completion"
    assert config.validation_starts >= 8 and config.train_change and max(config.train_change) == 1.0
    assert project.evaluate.off_grid_trims >= 8 and project.evaluate.perturbed_starts >= 8
    assert set(config.change_sweep) >= {0.0, 0.25, 0.5, 0.75, 1.0}
