"""Where residual TD3 is trained, selected and tested: the designs along the change, and the starts of each set.

Training episodes draw a trim in the training box, a design of ``adapt.train_change`` and sometimes a perturbed
start (:class:`pilotcore.learn.vecenv.Starts`). Checkpoints are chosen on the **validation** starts (their own
seed: trims in the box, designs of the training sizes, half perturbed). Results are reported on the **test**
starts, which neither saw: the demo trim, ``evaluate.off_grid_trims`` trims in the box and
``evaluate.perturbed_starts`` perturbed starts at the demo trim, all on the updated target (size 1), and the
demo trim at every size of ``adapt.change_sweep`` and beyond (``EXTRAPOLATION``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pilotcore.aircraft.change import Probe, dynamics_deviation, scaled_change
from pilotcore.aircraft.factory import Target, target_aircraft
from pilotcore.aircraft.jsbsim_backend import SURFACE_LIMITS_DEG, perturbation
from pilotcore.data.schema import ObsIndex
from pilotcore.evaluate.rollout import Controller, Rollout, RolloutConfig, envelope_summary, fly_reference
from pilotcore.learn.residual import AdaptConfig, c_rl_for
from pilotcore.learn.vecenv import Design
from pilotcore.maneuvers import Maneuver

EXTRAPOLATION = 1.25
"""The change size beyond the training range that the test also flies (reported as extrapolation)."""
TEST_SETS = ("demo", "off_grid", "perturbed")
"""The test sets on the updated target; ``change`` (the demo trim at every size) is reported apart."""


@dataclass(frozen=True)
class Start:
    """One start of an evaluation: a trim, a design-change size and, when perturbed, the perturbation's seed."""

    name: str
    """Names the start in reports (``off_grid-3``, ``change-x0.5``)."""
    vt_fps: float
    """Trim airspeed, ft/s."""
    h_ft: float
    """Trim altitude, ft."""
    size: float
    """Size of the design change (0: the target, 1: the updated target)."""
    perturb_seed: int | None = None
    """Seed of the alpha, bank and body-rate perturbation (:func:`~pilotcore.aircraft.jsbsim_backend.perturbation`);
    None: the trim itself."""


def training_box(config: AdaptConfig, demo: tuple[float, float]) -> tuple[tuple[float, float], tuple[float, float]]:
    """The (low, high) airspeed and altitude ranges of the training trims (the demo trim when unset)."""
    vt = config.train_vt_fps if config.train_vt_fps != (0.0, 0.0) else (demo[0], demo[0])
    h = config.train_h_ft if config.train_h_ft != (0.0, 0.0) else (demo[1], demo[1])
    return vt, h


def validation_starts(config: AdaptConfig, demo: tuple[float, float]) -> list[Start]:
    """``config.validation_starts`` seeded starts: trims in the training box (rounded to 1 ft/s and 10 ft), every
    other one perturbed; sizes of ``train_change``, or with ``config.validation_on_updated`` two of every three
    on the updated target (size 1, the design the model is for) and the third on a size of ``train_change``;
    none at the demo trim."""
    rng = np.random.default_rng(config.validation_seed)
    (vt_lo, vt_hi), (h_lo, h_hi) = training_box(config, demo)
    sizes = config.train_change or (1.0,)
    out = []
    for i in range(config.validation_starts):
        vt, h = round(float(rng.uniform(vt_lo, vt_hi))), round(float(rng.uniform(h_lo, h_hi)), -1)
        drawn = float(sizes[int(rng.integers(len(sizes)))])
        seed = int(rng.integers(2**31))
        size = 1.0 if config.validation_on_updated and i % 3 != 2 else drawn
        out.append(Start(f"validation-{i}", vt, h, size, seed if i % 2 else None))
    return out


def test_starts(config: AdaptConfig, evaluate: RolloutConfig, demo: tuple[float, float]) -> dict[str, list[Start]]:
    """The test sets by name: ``demo``, ``off_grid``, ``perturbed`` (on the updated target) and ``change``."""
    rng = np.random.default_rng(evaluate.seed + 1)
    (vt_lo, vt_hi), (h_lo, h_hi) = config.train_vt_fps, config.train_h_ft
    if (vt_lo, vt_hi) == (0.0, 0.0) or (h_lo, h_hi) == (0.0, 0.0):
        (vt_lo, vt_hi), (h_lo, h_hi) = evaluate.envelope_vt_fps, evaluate.envelope_h_ft
    off_grid = [Start(f"off_grid-{i}", round(float(rng.uniform(vt_lo, vt_hi))), round(float(rng.uniform(h_lo, h_hi)),
                                                                                      -1), 1.0)
                for i in range(evaluate.off_grid_trims)]
    perturbed = [Start(f"perturbed-{i}", demo[0], demo[1], 1.0, evaluate.seed + i)
                 for i in range(evaluate.perturbed_starts)]
    sizes = sorted({*config.change_sweep, EXTRAPOLATION})
    return {"demo": [Start("demo", demo[0], demo[1], 1.0)], "off_grid": off_grid, "perturbed": perturbed,
            "change": [Start(f"change-x{size:g}", demo[0], demo[1], size) for size in sizes]}


def command_excursion(run: Rollout) -> float:
    """The largest surface command excursion from trim (normalised) in a flight: the shortfall rule's u."""
    surfaces = run.table[:, ObsIndex.ELEVATOR_DEG : ObsIndex.ELEVATOR_DEG + 3] / np.asarray(SURFACE_LIMITS_DEG)
    return float(np.max(np.abs(surfaces - surfaces[0]))) if len(surfaces) else 1.0


class Designs:
    """The aircraft at each size of the change from ``nominal`` to ``updated``, its measured deviation at the
    probe trim and the C_RL the configured rule gives it, each measured once."""

    def __init__(self, nominal: Target, updated: Target, config: AdaptConfig, probe: Probe,
                 excursion: float) -> None:
        self.nominal, self.updated, self.config, self.probe, self.excursion = nominal, updated, config, probe, excursion
        self._designs: dict[float, Design] = {}
        self.deviations: dict[float, float] = {}

    def __call__(self, size: float) -> Design:
        size = float(size)
        if size not in self._designs:
            params = scaled_change(self.nominal, self.updated, size)
            deviation = dynamics_deviation(self.nominal, params, self.probe)["deviation"]
            self.deviations[size] = deviation
            if not self.config.c_rl_per_size and size != 1.0:
                c_rl = self(1.0).c_rl
            else:
                c_rl = c_rl_for(deviation, self.config, self.excursion)
            self._designs[size] = Design(size, params, c_rl)
        return self._designs[size]

    def table(self) -> list[dict[str, float]]:
        """Every design measured so far: size, deviation, C_RL."""
        return [{"size": size, "deviation": self.deviations[size], "c_rl": design.c_rl}
                for size, design in sorted(self._designs.items())]


def fly_starts(starts: Sequence[Start], designs: Designs, controller: Callable[[list[float]], Controller],
               reference: Any, maneuver: Maneuver, config: RolloutConfig) -> list[Rollout]:
    """Fly ``controller(c_rl per start)`` from every start at once, each on its own design (one batched
    black-box aircraft), perturbed starts set through the target's initial conditions."""
    chosen = [designs(start.size) for start in starts]
    aircraft = target_aircraft(designs.nominal)
    aircraft.reset_to([s.vt_fps for s in starts], [s.h_ft for s in starts], params=[d.params for d in chosen])
    for row, start in enumerate(starts):
        if start.perturb_seed is not None:
            alpha, phi, pqr = perturbation(start.perturb_seed, 1)
            aircraft.perturb_instances([row], alpha, phi, pqr)
    return fly_reference(aircraft, controller([d.c_rl for d in chosen]), reference, maneuver, config,
                         [f"{maneuver.id}-{s.name}" for s in starts])


def summary(runs: Sequence[Rollout]) -> dict[str, Any]:
    """Completion rate, PQR-MSE median and max, and how many of how many completed."""
    found = envelope_summary(list(runs))
    return {"completion_rate": found["completion_rate"], "pqr_mse_median": found["pqr_mse_median"],
            "pqr_mse_max": found["pqr_mse_max"], "completed": sum(r.completed for r in runs), "of": len(runs)}
