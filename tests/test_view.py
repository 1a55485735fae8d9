"""``pilot view``: the review layout is written for the recordings' application, the web viewer binds to
loopback, and bad paths are refused in one line."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from flows import view
from flows.cli import app
from pilotcore.data.schema import N_OBSERVATION_COLUMNS
from pilotcore.record import write_recording

pytestmark = pytest.mark.unit


def _recording(tmp_path: Path) -> Path:
    table = np.zeros((5, N_OBSERVATION_COLUMNS + 4))
    table[:, 0] = np.arange(5) * 0.05
    return write_recording(tmp_path / "cdagger.rrd", "cdagger", [("r1", table, "test")])


def test_blueprint_is_saved_for_the_recordings_application(tmp_path: Path) -> None:
    import rerun.chunk as rc

    rrd = _recording(tmp_path)
    result = CliRunner().invoke(app, ["view", str(rrd), "--blueprint-out", str(tmp_path / "layout.rbl")])
    assert result.exit_code == 0, result.output
    entries = rc.RrdReader(str(tmp_path / "layout.rbl")).blueprints()
    assert entries and entries[0].application_id == "pilotcore-cdagger"


def test_web_viewer_binds_to_loopback(tmp_path: Path) -> None:
    line = view.command([tmp_path / "a.rrd"], tmp_path / "b.rbl", web=True, port=9091)
    assert line[:3] == [sys.executable, "-m", "rerun"]
    assert line[line.index("--bind") + 1] == "127.0.0.1" and "--web-viewer" in line


def test_missing_recording_is_one_line_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["view", str(tmp_path / "nope.rrd")])
    assert result.exit_code == 2 and "not a .rrd file or a folder" in result.output
    assert "Traceback" not in result.output
