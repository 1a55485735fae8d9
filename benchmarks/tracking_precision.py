"""How precisely must P, Q, R be tracked for a maneuver to count as completed? An experiment, not a speed benchmark:
the NDI built on the source model (the adapt stage's baseline) flown on the target and on the updated target with
its gains scaled 1, 2 and 4 times, and each 750/15,000 demonstration scored against its own smoothed reference.

    python benchmarks/tracking_precision.py chandelle split_s      # after dvc repro (reads data/references)
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pilotcore  # noqa: F401  (first: the portable math settings before numpy loads)

# isort: split
import numpy as np

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.ndi import SourceModelNDI
from pilotcore.data.demos import Limits, read_demo
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.evaluate.rollout import fly_point
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference, reference_path
from pilotcore.stages.project import ProjectParams, load_params

GAINS = ("kp_p_rps", "kp_q_rps", "kp_r_rps", "ki_p", "ki_q", "ki_r")
POINT = PAPER_TRIM


def ndi_rows(project: ProjectParams, maneuver_id: str) -> None:
    maneuver = maneuvers.get(maneuver_id)
    reference = load_reference(reference_path(Path("data/references"), project.sweep.demo_trim, maneuver_id))
    for aircraft in ("target", "updated_target"):
        for scale in (1.0, 2.0, 4.0):
            ndi = dataclasses.replace(project.ndi, **{k: scale * getattr(project.ndi, k) for k in GAINS})
            expert = SourceModelNDI(ndi, project.fleet.source)
            run = fly_point(make_aircraft(aircraft, project.fleet), expert, reference,
                            maneuver, project.evaluate, POINT)
            verdict = maneuvers.assess(maneuver, run.table[:, :N_OBSERVATION_COLUMNS])
            m = run.metrics
            print(f"| {maneuver_id} | {aircraft} | NDI gains x{scale:g} | {m['p_mse']:.2e} | {m['q_mse']:.2e} | "
                  f"{m['r_mse']:.2e} | {m['pqr_mse']:.2e} | {'yes' if run.completed else 'no'} | "
                  f"{verdict.heading_change_deg:.0f} | {verdict.exit_bank_deg:.0f} |", flush=True)


def demo_row(project: ProjectParams, maneuver_id: str) -> None:
    maneuver = maneuvers.get(maneuver_id)
    demo, _ = read_demo(Path(f"datasets/demos/{maneuver_id}_vt750_h15000.parquet"),
                        Limits(sample_dt_s=project.demos.sample_dt_s, min_samples=project.demos.min_samples))
    reference = load_reference(reference_path(Path("data/references"), project.sweep.demo_trim, maneuver_id))
    t = demo[:, ObsIndex.T_S]
    mse = [float(np.mean((demo[:, column] - np.interp(t, reference[:, 0], reference[:, j])) ** 2))
           for j, column in ((1, ObsIndex.P_RPS), (2, ObsIndex.Q_RPS), (3, ObsIndex.R_RPS))]
    verdict = maneuvers.assess(maneuver, demo)
    print(f"| {maneuver_id} | target | the pilot's demo | {mse[0]:.2e} | {mse[1]:.2e} | {mse[2]:.2e} | "
          f"{np.mean(mse):.2e} | {'yes' if verdict.completed else 'no'} | {verdict.heading_change_deg:.0f} | "
          f"{verdict.exit_bank_deg:.0f} |")


def main(maneuver_ids: list[str]) -> None:
    project = load_params("params.yaml")
    print("| maneuver | aircraft | flown by | P | Q | R | PQR | completed | heading change deg | exit bank deg |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for maneuver_id in maneuver_ids:
        demo_row(project, maneuver_id)
        ndi_rows(project, maneuver_id)


if __name__ == "__main__":
    main(sys.argv[1:] or ["chandelle", "split_s"])
