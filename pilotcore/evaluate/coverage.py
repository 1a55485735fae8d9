"""A policy judged over the envelope, not only where it trained: the grid, seeded random off-grid trims, and
perturbed starts.

Every evaluation of a learned policy flies, beside the training grid, ``evaluate.off_grid_trims`` trims drawn
uniformly inside the envelope (``evaluate.envelope_vt_fps`` x ``envelope_h_ft``) and, where the aircraft's
state can be set (the source model), ``evaluate.perturbed_starts`` starts at the demo trim with alpha, bank and
the body rates perturbed (:mod:`pilotcore.evaluate.perturb`). Both draws come from ``evaluate.seed`` alone, so
every stage and every training seed is judged from the same starts.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft.interface import Aircraft
from pilotcore.evaluate.perturb import perturb_start, settable
from pilotcore.evaluate.rollout import (
    Controller,
    Rollout,
    RolloutConfig,
    envelope_summary,
    evaluate_points,
    fly_reference,
)
from pilotcore.maneuvers import Maneuver

FloatArray = npt.NDArray[np.float64]
SETS = ("grid", "off_grid", "perturbed")


def off_grid_points(config: RolloutConfig) -> list[tuple[float, float]]:
    """``config.off_grid_trims`` (vt, h) trims uniform inside the envelope, rounded to 1 ft/s and 10 ft."""
    rng = np.random.default_rng(config.seed)
    vt = rng.uniform(*config.envelope_vt_fps, config.off_grid_trims)
    h = rng.uniform(*config.envelope_h_ft, config.off_grid_trims)
    return [(float(round(v)), float(round(a, -1))) for v, a in zip(vt, h, strict=True)]


def fly_sets(aircraft: Aircraft, controller: Controller, reference: FloatArray, maneuver: Maneuver,
             config: RolloutConfig, grid: list[tuple[float, float]], demo_trim: tuple[float, float],
             perturbed: bool = True) -> dict[str, list[Rollout]]:
    """The grid and the off-grid trims in one batch, then the perturbed starts (where :func:`settable`, and
    ``perturbed``) in a second; rollouts per set of :data:`SETS`."""
    runs = evaluate_points(aircraft, controller, reference, maneuver, config, [*grid, *off_grid_points(config)])
    out = {"grid": runs[: len(grid)], "off_grid": runs[len(grid) :], "perturbed": []}
    if perturbed and config.perturbed_starts and settable(aircraft):
        n = config.perturbed_starts
        aircraft.reset_to([demo_trim[0]] * n, [demo_trim[1]] * n)
        perturb_start(aircraft, config.seed)
        out["perturbed"] = fly_reference(aircraft, controller, reference, maneuver, config,
                                         [f"{maneuver.id}-perturbed-{i}" for i in range(n)])
    return out


def coverage_record(sets: dict[str, list[Rollout]]) -> dict[str, Any]:
    """Per set its :func:`envelope_summary` under the set's name (the grid's also unprefixed, as every stage
    has always reported it), and each set's completion rate at the top level for tables."""
    record: dict[str, Any] = {}
    for name in SETS:
        runs = sets.get(name) or []
        if not runs:
            continue
        summary = envelope_summary(runs)
        record[name] = summary
        if name == "grid":
            record |= summary
        else:
            record[f"{name}_completion_rate"] = summary["completion_rate"]
            record[f"{name}_pqr_mse_median"] = summary["pqr_mse_median"]
    return record
