"""The fast paths of flying a learned policy against their plain versions: the same numbers, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pilotcore.aircraft.envelope import departed, departure_reason
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.learn import cores
from pilotcore.learn.bc import SOURCE_LIMITS_DEG, TorchPolicy
from pilotcore.learn.policy import (
    N_FEATURES,
    CompositeLSTMPolicy,
    PolicyArchitecture,
    features_from_table,
    features_from_windows,
)

pytestmark = pytest.mark.unit


def test_commands_alone_are_the_forward_commands_bit_for_bit() -> None:
    torch.manual_seed(3)
    arch = PolicyArchitecture(window=12, encoder_hidden=16, encoder_layers=2, decoder_hidden=8, head_hidden=(16, 8))
    model = CompositeLSTMPolicy(arch, np.zeros(N_FEATURES), np.ones(N_FEATURES)).eval()
    window = torch.rand(9, 12, N_FEATURES)
    with torch.no_grad():
        commands, reconstruction = model(window)
        alone = model.commands(window)
    assert reconstruction.shape == window.shape
    assert torch.equal(commands, alone)


def test_batched_features_equal_the_plain_row_by_row_features() -> None:
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(5, 11, N_OBSERVATION_COLUMNS)) * 20.0
    scale = np.array([1.0, *SOURCE_LIMITS_DEG])
    plain = np.array([[[*w[j, 1:14], *(w[max(j - 1, 0), 14:18] / scale)] for j in range(len(w))] for w in windows])
    assert np.array_equal(features_from_windows(windows, SOURCE_LIMITS_DEG), plain)
    assert np.array_equal(features_from_table(windows[2], SOURCE_LIMITS_DEG), plain[2])


def test_the_departure_mask_agrees_with_the_reasons() -> None:
    obs = np.zeros((6, N_OBSERVATION_COLUMNS))
    obs[:, ObsIndex.VT_FPS], obs[:, ObsIndex.H_FT] = 700.0, 15000.0
    obs[1, ObsIndex.VT_FPS] = 120.0
    obs[2, ObsIndex.ALPHA_RAD] = np.radians(-50.0)
    obs[3, ObsIndex.H_FT] = -1.0
    obs[4, ObsIndex.Q_RPS] = np.nan
    obs[5, ObsIndex.ALPHA_RAD] = np.radians(44.0)  # inside the tables
    assert departed(obs).tolist() == [bool(departure_reason(row)) for row in obs]
    assert departed(obs).tolist() == [False, True, True, True, True, False]


def test_one_thread_is_one_thread_inside_and_restores_the_count() -> None:
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with cores.one_thread():
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_policy_commands_do_not_depend_on_the_torch_thread_count() -> None:
    """What lets a maneuver's worker process (one thread) reproduce the flow's process (two): for a batch of
    10 windows the quick-profile LSTM on two threads differs from one thread in the 8th digit (measured)."""
    torch.manual_seed(0)
    arch = PolicyArchitecture(window=50, encoder_hidden=64, encoder_layers=1, decoder_hidden=32, head_hidden=(64,))
    policy = TorchPolicy(CompositeLSTMPolicy(arch, np.zeros(N_FEATURES), np.ones(N_FEATURES)))
    observations = np.random.default_rng(1).uniform(0.0, 1.0, size=(10, 51, N_OBSERVATION_COLUMNS))
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = policy(observations)
        torch.set_num_threads(2)
        two = policy(observations)
    finally:
        torch.set_num_threads(before)
    assert np.array_equal(one, two)
