"""What a person looks at, checked in a real browser (headless Chromium over the DevTools protocol, software
WebGL): ``pilot view --web`` draws the series and the 3D flight path of a recording, ``pilot view --screenshot``
has the P/Q/R series in the P/Q/R panel, a P/Q/R filter that matches nothing leaves that panel empty (the same
check fails), and the Prefect UI lists a flow run. Screenshots are kept in
``test-artifacts/``. Skipped, with the reason, where no Chromium is installed (``make test`` installs Debian's)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import rerun.blueprint as rrb

from flows import view
from flows.browser import Browser, chromium_binary, page_screenshot, stop_group
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.record import write_recording

pytestmark = [pytest.mark.system,
              pytest.mark.skipif(chromium_binary() is None, reason="chromium not installed (make test installs "
                                 "Debian's chromium as root; or set PILOT_CHROMIUM)")]
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
BIN = Path(sys.executable).parent


def _wait(predicate: Callable[[], bool], seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(1.0)
    raise AssertionError(f"timed out after {seconds:g} s waiting for {what}")


def _answers(url: str) -> bool:
    try:
        return httpx.get(url, timeout=2).status_code == 200
    except httpx.HTTPError:
        return False


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    """One rollout: a climbing turn, body rates tracking a reference, lambda switching to the learner."""
    n = 400
    t = np.arange(n) * 0.05
    table = np.zeros((n, N_OBSERVATION_COLUMNS + 4))
    table[:, ObsIndex.T_S] = t
    table[:, ObsIndex.PN_FT], table[:, ObsIndex.PE_FT] = 3000 * np.sin(t / 10), 3000 * (1 - np.cos(t / 10))
    table[:, ObsIndex.H_FT], table[:, ObsIndex.PSI_RAD] = 15000 + 50 * t, t / 10
    table[:, ObsIndex.P_RPS:ObsIndex.P_RPS + 3] = np.column_stack([0.3 * np.sin(t), 0.2 * np.cos(t / 2),
                                                                   0.1 * np.sin(t / 3)])
    table[:, N_OBSERVATION_COLUMNS:N_OBSERVATION_COLUMNS + 3] = 0.9 * table[:, ObsIndex.P_RPS:ObsIndex.P_RPS + 3]
    table[:, ObsIndex.ELEVATOR_DEG], table[:, N_OBSERVATION_COLUMNS + 3] = -3 + np.sin(t), t > 5
    return write_recording(tmp_path / "cdagger" / "iter_1.rrd", "cdagger",
                           [("chandelle-vt750-h15000", table, "chandelle, cdagger iteration 1: completed")])


def _screenshot_when_drawn(port: int, viewer: subprocess.Popen[bytes], name: str) -> view.Shot:
    """Open the web viewer, wait for the 3D path (the data has arrived), let the plots settle, keep the PNG."""
    with Browser() as browser:
        _wait(lambda: _answers(f"http://127.0.0.1:{port}/") or viewer.poll() is not None, 60, "the web viewer")
        assert viewer.poll() is None, "the viewer exited"
        browser.open(view.web_url(port))
        _wait(lambda: view.measure(browser.screenshot()).path > 0, 150, "the 3D path in the web viewer")
        time.sleep(6)
        return view.measure(browser.screenshot(ARTIFACTS / name))


@pytest.fixture
def serve() -> Iterator[Callable[[Callable[[int], list[str]]], tuple[int, subprocess.Popen[bytes]]]]:
    """Start a viewer command (given its port) in its own process group; all stopped at the end."""
    started: list[subprocess.Popen[bytes]] = []

    def start(command: Callable[[int], list[str]]) -> tuple[int, subprocess.Popen[bytes]]:
        port = view.free_port_pair()
        process = subprocess.Popen(command(port), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                   start_new_session=True)
        started.append(process)
        return port, process

    yield start
    for process in started:
        stop_group(process)


def test_pilot_view_web_draws_the_series_and_the_path(recording: Path, serve, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    port, viewer = serve(lambda port: [str(BIN / "pilot"), "view", str(recording), "--web", "--port", str(port)])
    shot = _screenshot_when_drawn(port, viewer, "pilot-view-web.png")
    # measured on this layout: about 6,000 series pixels and 1,500 path pixels (a legend's dots alone: under 100)
    assert shot.plotted > 2000, f"the time-series panels hold {shot.plotted} series pixels"
    assert shot.path > 500, f"3D view holds {shot.path} path pixels"


def test_pilot_view_screenshot_has_the_series_in_the_pqr_panel(recording: Path, tmp_path: Path) -> None:
    """``pilot view --screenshot``: the P/Q/R panel (left third of the bottom row) holds the P/Q/R colours."""
    out = ARTIFACTS / "pilot-view-screenshot.png"
    done = subprocess.run([str(BIN / "pilot"), "view", str(recording), "--screenshot", str(out)],
                          env={**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}, capture_output=True,
                          text=True, timeout=400, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    shot = view.measure(out.read_bytes(), view.PQR_PANEL)
    assert shot.plotted > 1000 and shot.path > 500, (shot.plotted, shot.path)


def test_a_layout_whose_filters_match_nothing_fails_the_same_check(recording: Path, serve,  # type: ignore[no-untyped-def]
                                                                  tmp_path: Path) -> None:
    """The filter style Rerun accepts but matches to nothing (``/**`` inside a path): the plots stay empty,
    which the pixel check sees, while the valid 3D filter still draws the path."""
    root = "/rollouts/chandelle-vt750-h15000"
    broken = rrb.Blueprint(rrb.Vertical(
        rrb.Spatial3DView(name="3D path", origin="/", contents=["+ /rollouts/**"]),
        rrb.Horizontal(rrb.TimeSeriesView(name="P/Q/R", contents=["+ /rollouts/**/pqr/**"]),
                       rrb.TimeSeriesView(name="controls", contents=[f"+ {root}/controls/**"]),
                       rrb.TimeSeriesView(name="lambda", contents=[f"+ {root}/lambda"])),
        row_shares=[3, 2]), rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"), auto_views=False)
    layout = tmp_path / "broken.rbl"
    broken.save("pilotcore-cdagger", str(layout))
    port, viewer = serve(lambda port: view.command([recording], [layout], web=True, port=port))
    shot = _screenshot_when_drawn(port, viewer, "broken-filter.png")
    in_panel = view.measure(shot.png, view.PQR_PANEL)
    assert shot.path > 500 and shot.plotted > 1000, "the valid controls panel draws"
    assert in_panel.plotted < 100, f"a P/Q/R filter that matches nothing shows {in_panel.plotted} pixels there"


def test_prefect_ui_lists_a_flow_run(tmp_path: Path) -> None:
    port = view.free_port_pair()
    api = f"http://127.0.0.1:{port}/api"
    env = {**os.environ, "PREFECT_HOME": str(tmp_path / "prefect"), "PREFECT_API_URL": api,
           "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "PREFECT_UI_ENABLED": "true"}
    server = subprocess.Popen([sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1",
                               "--port", str(port)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    run_name = f"ui-check-{uuid.uuid4().hex[:8]}"
    try:
        _wait(lambda: _answers(f"{api}/health"), 90, "the Prefect server")
        script = ("from prefect import flow\n@flow(name='pilot-ui-check')\ndef check() -> int:\n    return 1\n"
                  f"check.with_options(flow_run_name={run_name!r})()\n")
        done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120,
                              check=False)
        assert done.returncode == 0, done.stderr[-2000:]
        text = page_screenshot(f"http://127.0.0.1:{port}/runs", ARTIFACTS / "prefect-ui-runs.png", run_name)
        assert "pilot-ui-check" in text and run_name in text and "Completed" in text
    finally:
        stop_group(server)
