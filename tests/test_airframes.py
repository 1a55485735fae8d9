"""Other airframes: the transfer stage's project with another jet as target, and the table of results."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from pilotcore.errors import DataError
from pilotcore.maneuvers.reference import PAPER_TRIM
from pilotcore.stages import airframes
from pilotcore.stages.project import load_params

pytestmark = pytest.mark.unit


def test_another_jet_becomes_the_target_at_the_demo_trim_only(repo_root: Path) -> None:
    project = load_params(repo_root / "params.yaml")
    target = airframes.as_target(project, "jsbsim:T38")
    assert target.fleet.targets["target"].model == "T38" and not target.fleet.targets["target"].fbw_override
    assert target.fleet.targets["updated_target"] == project.fleet.targets["updated_target"]
    assert list(target.sweep.grid.points()) == [PAPER_TRIM]
    assert target.evaluate.off_grid_trims == 0 and target.tl.weight_sweep == ()
    assert airframes.as_target(project, "target").fleet.targets == project.fleet.targets


def test_the_table_has_a_row_per_aircraft_and_maneuver() -> None:
    flight = {"maneuver": "split_s", "vt_fps": 750.0, "h_ft": 15000.0, "completed": True,
              "heading_change_deg": 176.0, "exit_bank_deg": -2.0, "altitude_change_ft": -10603.0}
    scores = {p: {"pqr_mse": 0.0123, "completed": p == "tl", "terminated_reason": ""} for p in airframes.POLICIES}
    records = [{"aircraft": "jsbsim:T38", "pilot": [flight], "transfer": {"split_s": scores}},
               {"aircraft": "source", "pilot": [flight | {"completed": False}], "transfer": {}}]
    text = airframes.markdown(records, "pilot airframes")
    assert "| jsbsim:T38 | ✓ 176° / -2° / -10,603 ft |" in text and "| source | ✗ 176°" in text
    assert "| jsbsim:T38 | split_s | 0.0123 ✗ | 0.0123 ✓ | 0.0123 ✗ |" in text


def test_a_refused_demonstration_is_a_row_and_the_run_goes_on(monkeypatch: pytest.MonkeyPatch, repo_root: Path) -> None:
    project = load_params(repo_root / "params.yaml")
    flown: list[tuple[str, str]] = []

    def transfer(project: Any, name: str, maneuver: str, models: Path, work: Path) -> dict[str, Any]:
        flown.append((name, maneuver))
        if name == "jsbsim:A4" and maneuver == "split_s":
            raise DataError(f"{work / 'demos'}/split_s_vt750_h15000.parquet: compatibility (load_factor): column nz_g: "
                            "leads the other columns by 0.80 s (at most 0.12 s)")
        return {p: {"pqr_mse": 0.01, "completed": True, "terminated_reason": ""} for p in airframes.POLICIES}

    monkeypatch.setattr(airframes, "transfer_rows", transfer)
    monkeypatch.setattr(airframes, "pilot_rows", lambda project, name: [])
    records = airframes.run(project, ["jsbsim:A4", "jsbsim:F4N"], Path("models/cdagger"))
    assert flown == [(a, m) for a in ("jsbsim:A4", "jsbsim:F4N") for m in project.demos.maneuvers]
    refused = records[0]["transfer"]["split_s"]["refused"]
    assert refused.startswith("split_s_vt750_h15000.parquet: compatibility (load_factor): column nz_g")
    text = airframes.markdown(records, "pilot airframes")
    assert "| jsbsim:A4 | split_s | its demonstration refused: split_s_vt750_h15000.parquet: compat" in text
    assert "| jsbsim:F4N | chandelle | 0.01 ✓ |" in text
