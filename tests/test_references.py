"""Reference extraction: zero-phase smoothing, resampling to the control rate, rate derivatives."""

from __future__ import annotations

import numpy as np
import pytest

from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.maneuvers.reference import ReferenceConfig, extract, gaussian_smooth

pytestmark = pytest.mark.data


def _demo(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    obs = np.zeros((t.size, N_OBSERVATION_COLUMNS))
    obs[:, ObsIndex.T_S] = t
    obs[:, ObsIndex.Q_RPS] = q
    obs[:, ObsIndex.P_RPS] = -q
    obs[:, ObsIndex.THROTTLE] = 0.5
    return obs


def test_slow_signal_passes_without_lag_and_tremor_is_removed() -> None:
    t = np.arange(0.0, 20.0, 0.05)
    slow = 0.3 * np.sin(2 * np.pi * 0.1 * t)
    tremor = 0.02 * np.sin(2 * np.pi * 8.0 * t)
    ref = extract(_demo(t, slow + tremor), ReferenceConfig(smoothing_s=0.1, dt_s=0.01))
    grid = ref[:, 0]
    assert np.allclose(np.diff(grid), 0.01)
    assert grid[0] == 0.0 and abs(grid[-1] - t[-1]) < 0.01
    truth = 0.3 * np.sin(2 * np.pi * 0.1 * grid)
    inner = (grid > 1.0) & (grid < 19.0)
    assert np.max(np.abs(ref[inner, 2] - truth[inner])) < 7.5e-4  # no lag: zero-phase; measured 6.27e-4
    np.testing.assert_allclose(ref[:, 1], -ref[:, 2])
    np.testing.assert_allclose(ref[:, 4], 0.5)
    dq = 0.3 * 2 * np.pi * 0.1 * np.cos(2 * np.pi * 0.1 * grid)
    assert np.max(np.abs(ref[inner, 6] - dq[inner])) < 2.2e-3  # measured 1.83e-3; regression check


def test_smoothing_zero_is_identity_and_preserves_constants() -> None:
    x = np.random.default_rng(0).normal(size=200)
    np.testing.assert_array_equal(gaussian_smooth(x, 0.05, 0.0), x)
    np.testing.assert_allclose(gaussian_smooth(np.full(50, 2.5), 0.05, 0.2), 2.5)
