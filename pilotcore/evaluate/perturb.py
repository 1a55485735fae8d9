"""A seeded perturbed start (``pilot eval --perturb``): how far from the trim a policy still flies the maneuver."""

from __future__ import annotations

from typing import Any

import numpy as np

from pilotcore.aircraft.state import StateIndex
from pilotcore.errors import PilotcoreError

ALPHA_DEG, PHI_DEG, RATES_RPS = 2.0, 10.0, 0.1
"""Uniform perturbation half-widths: angle of attack, bank, each body rate."""


def settable(plane: Any) -> bool:
    """Whether a start can be perturbed: the aircraft's state must be settable (the source model)."""
    return hasattr(plane, "reset_states")


def perturb_start(plane: Any, seed: int) -> None:
    """Perturb a reset source aircraft in place: alpha +-2 deg, phi +-10 deg, P, Q, R +-0.1 rad/s, drawn from
    ``seed``; the commands stay the trim's. A black-box target's state cannot be set, so it is refused."""
    if not settable(plane):
        raise PilotcoreError("--perturb: only the source model's initial state can be set directly")
    rng = np.random.default_rng(seed)
    x = plane.state
    n = x.shape[0]
    x[:, StateIndex.ALPHA_RAD] += np.radians(rng.uniform(-ALPHA_DEG, ALPHA_DEG, n))
    x[:, StateIndex.PHI_RAD] += np.radians(rng.uniform(-PHI_DEG, PHI_DEG, n))
    x[:, [StateIndex.P_RPS, StateIndex.Q_RPS, StateIndex.R_RPS]] += rng.uniform(-RATES_RPS, RATES_RPS, (n, 3))
    plane.reset_states(x, plane.trim_commands, plane.param_matrix)
