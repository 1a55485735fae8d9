"""Judging a policy over the envelope: off-grid trims, perturbed starts, and the criterion's margins."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.data.demos import Limits
from pilotcore.data.schema import ObsIndex
from pilotcore.evaluate.coverage import coverage_record, fly_sets, off_grid_points
from pilotcore.evaluate.rollout import NDIPolicy, RolloutConfig
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference, reference_path, write_references
from pilotcore.stages.project import load_params


@pytest.mark.unit
def test_off_grid_trims_are_seeded_and_inside_the_envelope() -> None:
    config = RolloutConfig(off_grid_trims=20, seed=5)
    points = off_grid_points(config)
    assert points == off_grid_points(config) and points != off_grid_points(dataclasses.replace(config, seed=6))
    assert len(points) == 20 and all(600.0 <= v <= 900.0 and 10000.0 <= h <= 20000.0 for v, h in points)


@pytest.mark.unit
def test_margins_are_positive_exactly_when_the_criterion_holds() -> None:
    crit = maneuvers.SPLIT_S.criterion
    inside = maneuvers.Assessment(True, (), 175.0, 3.0, -4000.0, 9000.0, 400.0, -5.0, 20.0)
    outside = dataclasses.replace(inside, completed=False, heading_change_deg=200.0, exit_bank_deg=-20.0)
    good, bad = maneuvers.margins(crit, inside), maneuvers.margins(crit, outside)
    assert set(good) == set(maneuvers.MARGINS) and min(good.values()) > 0.0
    assert good == pytest.approx({"heading_deg": 10.0, "exit_bank_deg": 12.0, "altitude_ft": 8000.0,
                                  "airspeed_fps": 200.0, "alpha_deg": 10.0, "climb_ft": 4000.0})
    assert bad["heading_deg"] == pytest.approx(-5.0) and bad["exit_bank_deg"] == pytest.approx(-5.0)


@pytest.mark.integration
def test_the_expert_flies_off_grid_and_perturbed_starts_with_margins(repo_root: Path, tmp_path: Path) -> None:
    project = load_params(repo_root / "params.yaml")
    config = dataclasses.replace(project.evaluate, off_grid_trims=3, perturbed_starts=3)
    maneuver = maneuvers.get("chandelle")
    write_references([repo_root / "datasets" / "demos" / "chandelle_vt750_h15000.parquet"], tmp_path,
                     project.references, Limits(sample_dt_s=project.demos.sample_dt_s,
                                                min_samples=project.demos.min_samples))
    reference = load_reference(reference_path(tmp_path, project.sweep.demo_trim, "chandelle"))
    sets = fly_sets(make_aircraft("source", project.fleet), NDIPolicy(project.ndi), reference, maneuver, config,
                    [PAPER_TRIM], PAPER_TRIM)
    assert [len(sets[name]) for name in ("grid", "off_grid", "perturbed")] == [1, 3, 3]
    starts = np.array([r.table[0, :] for r in sets["perturbed"]])
    assert np.ptp(starts[:, ObsIndex.ALPHA_RAD]) > 0.0  # alpha differs between the perturbed starts
    for run in (r for runs in sets.values() for r in runs):
        assert run.completed == (min(run.margins.values()) > 0.0 and not run.terminated_reason)
    record = coverage_record(sets)
    assert record["perturbed_completion_rate"] == np.mean([r.completed for r in sets["perturbed"]])
    assert set(record["off_grid"]["margin_min"]) == set(maneuvers.MARGINS)
