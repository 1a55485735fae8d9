"""``pilot view``: a stage's recordings in the Rerun viewer, laid out for review.

The blueprint: the 3D flight paths and aircraft poses on top; below, P/Q/R against their references, the four
controls, and lambda (who flew: 1 learner, 0 expert) on the shared time axis. Native viewer by default;
``--web`` serves the bundled web viewer on 127.0.0.1 only.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def blueprint() -> object:
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Spatial3DView(name="3D path", origin="/", contents=["+ /rollouts/**/path", "+ /rollouts/**/aircraft"]),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="P/Q/R vs reference", contents=["+ /rollouts/**/pqr/**"]),
                rrb.TimeSeriesView(name="controls", contents=["+ /rollouts/**/controls/**"]),
                rrb.TimeSeriesView(name="lambda (1 learner, 0 expert)", contents=["+ /rollouts/**/lambda"]),
                rrb.TimeSeriesView(name="training", contents=["+ /training/**"]),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        auto_views=False,
    )


def save_blueprint(path: Path, recordings: list[Path]) -> Path:
    """Write the blueprint (``.rbl``) for the application id the recordings were written with."""
    from pilotcore.data.io import atomic_path

    app_id = _application_id(recordings[0])
    bp: object = blueprint()
    with atomic_path(path) as tmp:
        out = tmp.with_suffix(".rbl")
        bp.save(app_id, str(out))  # type: ignore[attr-defined]
        out.replace(tmp)
    return path


def _application_id(recording: Path) -> str:
    import rerun.chunk as rc

    entries = rc.RrdReader(str(recording)).recordings()
    if not entries:
        from pilotcore.errors import PilotcoreError

        raise PilotcoreError(f"{recording}: no recording in this file")
    return str(entries[0].application_id)


def command(recordings: list[Path], blueprint_path: Path, web: bool, port: int) -> list[str]:
    """The viewer command line (native, or the web viewer bound to loopback)."""
    viewer = [sys.executable, "-m", "rerun"]
    if web:
        viewer += ["--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(port)]
    return [*viewer, *map(str, recordings), str(blueprint_path)]


def open_viewer(recordings: list[Path], blueprint_path: Path, web: bool, port: int) -> int:
    return subprocess.call(command(recordings, blueprint_path, web, port))
