"""Fast code against plain code: the compiled batched F-16 equals the scalar book reference to 1e-12."""

from __future__ import annotations

import numpy as np
import pytest

from pilotcore.aircraft import f16, reference
from pilotcore.aircraft.params import AircraftParams, ParamIndex
from pilotcore.aircraft.source import normalise_controls
from pilotcore.aircraft.state import StateIndex

pytestmark = pytest.mark.physics

N = 400


def random_states(rng: np.random.Generator, n: int, wide: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """In-envelope states (``wide``: alpha/beta beyond the tables, to exercise the extrapolation)."""
    alpha_deg = (-15.0, 55.0) if wide else (-8.0, 40.0)
    beta_deg = (-35.0, 35.0) if wide else (-20.0, 20.0)
    x = np.column_stack([
        rng.uniform(250.0, 950.0, n),
        np.radians(rng.uniform(*alpha_deg, n)),
        np.radians(rng.uniform(*beta_deg, n)),
        rng.uniform(-np.pi, np.pi, n),
        rng.uniform(-1.3, 1.3, n),
        rng.uniform(-np.pi, np.pi, n),
        rng.uniform(-2.0, 2.0, (n, 3)),
        rng.uniform(-1e4, 1e4, (n, 2)),
        rng.uniform(0.0, 45_000.0, n),
        rng.uniform(0.0, 100.0, n),
        rng.uniform(-25.0, 25.0, n),
        rng.uniform(-21.5, 21.5, n),
        rng.uniform(-30.0, 30.0, n),
    ])
    u = np.column_stack([
        rng.uniform(-0.1, 1.1, n),  # clipped to [0, 1]
        rng.uniform(-30.0, 30.0, n),  # beyond the travel: clipped by the actuator
        rng.uniform(-25.0, 25.0, n),
        rng.uniform(-35.0, 35.0, n),
    ])
    return x, u


def random_params(rng: np.random.Generator, n: int) -> tuple[list[AircraftParams], np.ndarray]:
    params = [AircraftParams(xcg_cbar=float(c), weight_lbf=float(w))
              for c, w in zip(rng.uniform(0.25, 0.45, n), rng.uniform(18_000.0, 26_000.0, n), strict=True)]
    return params, np.array([p.as_vector() for p in params])


def _close(fast: np.ndarray, plain: np.ndarray) -> float:
    return float(np.max(np.abs(fast - plain) / np.maximum(1.0, np.abs(plain))))


@pytest.mark.parametrize("wide", [False, True])
def test_batched_derivatives_equal_scalar_reference(wide: bool) -> None:
    rng = np.random.default_rng(7 if wide else 3)
    x, u = random_states(rng, N, wide)
    params, p = random_params(rng, N)
    xd, nz = np.zeros_like(x), np.zeros(N)
    f16.derivatives_batch(x, u, p, xd, nz)
    plain = [reference.derivatives(x[i].tolist(), u[i].tolist(), params[i]) for i in range(N)]
    assert _close(xd, np.array([row[0] for row in plain])) < 1e-12
    assert _close(nz, np.array([row[1] for row in plain])) < 1e-12
    load = np.array([f16.load_factor_row(x[i], p[i]) for i in range(N)])
    assert _close(load, nz) < 1e-12


@pytest.mark.parametrize("stepper", ["serial", "parallel"])
def test_batched_rk4_equals_scalar_reference(stepper: str) -> None:
    rng = np.random.default_rng(11)
    x, u_phys = random_states(rng, 96)
    params, p = random_params(rng, 96)
    commands = normalise_controls(np.clip(u_phys, [0.0, -25.0, -21.5, -30.0], [1.0, 25.0, 21.5, 30.0]), p)
    fast = x.copy()
    step = f16.step_serial if stepper == "serial" else f16.step_parallel
    step(fast, commands, p, 0.01, 3, f16.new_work(96), np.zeros(96))
    for i in range(96):
        phys = [commands[i, 0], *(commands[i, 1:] * p[i, [ParamIndex.ELEVATOR_LIMIT_DEG,
                                                          ParamIndex.AILERON_LIMIT_DEG,
                                                          ParamIndex.RUDDER_LIMIT_DEG]])]
        plain = x[i].tolist()
        for _ in range(3):
            plain = reference.rk4_step(plain, phys, params[i], 0.01)
        assert _close(fast[i], np.array(plain)) < 1e-12, i


def test_actuators_respect_position_and_rate_limits() -> None:
    params = AircraftParams()
    x = np.zeros((1, 16))
    x[0, StateIndex.VT_FPS], x[0, StateIndex.H_FT] = 600.0, 10_000.0
    full = np.array([[0.5, 1.0, -1.0, 1.0]])
    p = f16.params_matrix(params.as_vector(), 1)
    work, nz = f16.new_work(1), np.zeros(1)
    f16.step_serial(x, full, p, 0.01, 1, work, nz)
    # One 10 ms step from rest: a full-travel command is rate limited (60, 80, 120 deg/s).
    assert x[0, StateIndex.ELEVATOR_DEG] == pytest.approx(0.6, rel=1e-12)
    assert x[0, StateIndex.AILERON_DEG] == pytest.approx(-0.8, rel=1e-12)
    assert x[0, StateIndex.RUDDER_DEG] == pytest.approx(1.2, rel=1e-12)
    f16.step_serial(x, full * 3.0, p, 0.01, 200, work, nz)  # 2 s later, commands beyond the travel
    assert x[0, StateIndex.ELEVATOR_DEG] == pytest.approx(25.0, abs=1e-9)
    assert x[0, StateIndex.AILERON_DEG] == pytest.approx(-21.5, abs=1e-9)
    assert x[0, StateIndex.RUDDER_DEG] == pytest.approx(30.0, abs=1e-9)
