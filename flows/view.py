"""``pilot view``: a stage's recordings in the Rerun viewer, laid out for review.

The layout is built from the entity paths actually in the recordings (read back with Rerun's own reader), one
blueprint per application (``pilotcore-<stage>``), so every file of a stage (each C-DAgger iteration) opens
with it. Rerun's entity filters accept ``/**`` only as a suffix, so every filter names a real rollout path.

Tabs: *all rollouts* (every flight path in 3D, P/Q/R against their references, the controls, lambda), *training*
where a file has training curves, and one tab per rollout (its path and the aircraft's pose at the time cursor,
its trim and outcome, its series). ``--rollout`` picks rollouts (a name or a glob); two or more picked, from one
file or several (C-DAgger iteration k against k+1, TL against TL+TD3), are copied into one comparison recording
with a colour per rollout and laid out channel by channel.

Native viewer by default; ``--web`` serves the bundled web viewer on 127.0.0.1 only; ``--screenshot`` takes a
PNG of the web viewer in headless Chromium. Layouts and comparison recordings go to the cache folder
(``$XDG_CACHE_HOME/pilotcore/view``), never next to DVC outputs. The viewer runs with Rerun's analytics off.
"""

from __future__ import annotations

import fnmatch
import hashlib
import io
import json
import os
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import httpx
import numpy as np

from flows.browser import Browser, stop_group
from pilotcore.data.io import atomic_path
from pilotcore.errors import PilotcoreError
from pilotcore.record import (
    PATH_COLOR,
    SERIES_COLORS,
    TRAINING_COLORS,
    application_id,
    entity_name,
    read_application_id,
)

ROLLOUTS = "/rollouts/"
COMPARE_COLORS = TRAINING_COLORS
"""One colour per compared rollout (its path and its P/Q/R); the first rollout's reference in grey."""
REFERENCE_GREY = (170, 170, 170)


@dataclass
class Contents:
    """What the recordings of one application hold: rollout roots (``/rollouts/<name>``), those with lambda,
    and the training series."""

    application_id: str
    """The Rerun application id the recordings were written under (one per stage)."""
    files: dict[Path, list[str]] = field(default_factory=dict)
    """Each file's rollout roots."""
    rollouts: list[str] = field(default_factory=list)
    """Every rollout root (``/rollouts/<name>``), in the order the files hold them."""
    with_lambda: set[str] = field(default_factory=set)
    """The rollout roots that log lambda (who flew: learner or expert)."""
    training: list[str] = field(default_factory=list)
    """The training series (entity paths of the curves), for a training-curves layout."""
    entity_paths: set[str] = field(default_factory=set)
    """Every entity path the recordings hold."""

    def add(self, recording: Path, entity_paths: Iterable[str]) -> None:
        roots = self.files.setdefault(recording, [])
        for path in entity_paths:
            self.entity_paths.add(path)
            if path.startswith(ROLLOUTS) and path.endswith("/info"):
                roots.append(path[:-5])
            elif path.startswith(ROLLOUTS) and path.endswith("/lambda"):
                self.with_lambda.add(path[:-7])
            elif path.startswith("/training/") and path not in self.training:
                self.training.append(path)
        self.rollouts = sorted(set(self.rollouts) | set(roots))


def cache_folder() -> Path:
    """``$XDG_CACHE_HOME/pilotcore/view`` (``~/.cache/pilotcore/view``): layouts and comparison recordings."""
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return root / "pilotcore" / "view"


def entity_paths(recording: Path) -> list[str]:
    """The entity paths of a recording, in the order Rerun stores them."""
    import rerun.chunk as rc

    try:
        return list(dict.fromkeys(chunk.entity_path for chunk in rc.RrdReader(str(recording)).store().stream()))
    except (RuntimeError, ValueError, OSError) as error:
        raise PilotcoreError(f"{recording}: not a readable Rerun recording ({error})") from None


def read_contents(recordings: list[Path]) -> dict[str, Contents]:
    """The recordings grouped by application id, each group's entity paths read back."""
    groups: dict[str, Contents] = {}
    for path in recordings:
        paths = entity_paths(path)  # first: it refuses a file that is not a recording in one line
        app = read_application_id(path)
        if not app:
            raise PilotcoreError(f"{path}: no recording in this file")
        groups.setdefault(app, Contents(app)).add(path, paths)
    return groups


def rollout_name(root: str) -> str:
    """``/rollouts/chandelle/tl`` -> ``chandelle/tl``: the name ``--rollout`` matches."""
    return root[len(ROLLOUTS):]


def select(contents: dict[str, Contents], patterns: list[str]) -> list[tuple[Path, str]]:
    """(file, rollout root) for every rollout whose name equals a pattern or matches it as a glob."""
    picked: list[tuple[Path, str]] = []
    for group in contents.values():
        for path, roots in group.files.items():
            picked += [(path, r) for r in roots if any(fnmatch.fnmatchcase(rollout_name(r), p) for p in patterns)]
    if not picked:
        known = sorted({rollout_name(r) for g in contents.values() for r in g.rollouts})
        shown = ", ".join(known[:12]) + (", ..." if len(known) > 12 else "")
        raise PilotcoreError(f"--rollout {' '.join(patterns)}: matches no rollout (these files hold: {shown})")
    return picked


def labels(picked: list[tuple[Path, str]]) -> list[str]:
    """An entity name per picked rollout: its name, with the file's path below the files' common folder in
    front when several files are compared (``iter_1``, ``iter_2``; ``cdagger-chandelle-iter_2``,
    ``dagger-chandelle-iter_2``)."""
    files = list(dict.fromkeys(path.resolve() for path, _ in picked))
    if len(files) == 1:
        return [entity_name(rollout_name(r)) for _, r in picked]
    common = Path(os.path.commonpath([str(f.parent) for f in files]))
    return [entity_name("-".join([*p.resolve().relative_to(common).with_suffix("").parts, rollout_name(r)]))
            for p, r in picked]


def write_comparison(picked: list[tuple[Path, str]], folder: Path) -> Path:
    """One recording (application ``pilotcore-compare``) holding the picked rollouts side by side, each under
    ``/rollouts/<file>-<rollout>`` with its own colour. Atomic; named by a hash of what it holds."""
    import rerun as rr
    import rerun.chunk as rc

    names = labels(picked)
    digest = hashlib.sha256(json.dumps([[str(p.resolve()), p.stat().st_mtime_ns, r] for p, r in picked])
                            .encode()).hexdigest()[:16]
    out = folder / f"compare-{digest}.rrd"
    with atomic_path(out) as tmp:
        rec = rr.RecordingStream(application_id("compare"), recording_id=f"compare-{digest}")
        rec.save(str(tmp))
        rec.send_recording_name("compare " + " vs ".join(names))
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for k, ((path, root), name) in enumerate(zip(picked, names, strict=True)):
            target = ROLLOUTS + name
            chunks = [c.with_entity_path(target + c.entity_path[len(root):])
                      for c in rc.RrdReader(str(path)).store().stream() if c.entity_path.startswith(root + "/")]
            rec.send_chunks(chunks)
            colour = COMPARE_COLORS[k % len(COMPARE_COLORS)]
            rec.log(f"{target}/path", rr.LineStrips3D.from_fields(colors=[colour]), static=True)
            for axis in "pqr":
                rec.log(f"{target}/pqr/{axis}", rr.SeriesLines(colors=[colour], names=[f"{axis} {name}"]),
                        static=True)
                rec.log(f"{target}/pqr/{axis}_ref", rr.SeriesLines(colors=[REFERENCE_GREY],
                                                                   names=[f"{axis} reference"]), static=True)
        rec.flush()
        rec.disconnect()
    return out


def _time_series(rrb: Any, name: str, contents: list[str]) -> Any:
    """A time-series view whose time axis spans the whole recording (by default Rerun's follows the cursor over
    a sequence timeline, which shows the last thousand steps of a training curve)."""
    whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    return rrb.TimeSeriesView(name=name, contents=contents, axis_x=rrb.TimeAxis(view_range=whole))


def rollout_panel(rrb: Any, name: str, roots: list[str], with_lambda: set[str]) -> Any:
    """The review of ``roots``: 3D paths with the aircraft at the cursor and the trim and outcome on top; P/Q/R
    against their references, the controls and lambda below, on the shared time axis."""
    top = [rrb.Spatial3DView(name="3D path", origin="/", contents=[f"+ {r}/path" for r in roots] +
                             [f"+ {r}/aircraft/**" for r in roots])]
    if len(roots) == 1:
        top.append(rrb.TextDocumentView(name="trim and outcome", origin=f"{roots[0]}/info"))
    below = [_time_series(rrb, "P/Q/R vs reference (rad/s)", [f"+ {r}/pqr/**" for r in roots]),
             _time_series(rrb, "controls (throttle 0-1, surfaces deg)", [f"+ {r}/controls/**" for r in roots])]
    lambdas = [f"+ {r}/lambda" for r in roots if r in with_lambda]
    if lambdas:
        below.append(_time_series(rrb, "lambda (1 learner, 0 expert)", lambdas))
    return rrb.Vertical(rrb.Horizontal(*top, column_shares=[4, 1][:len(top)]), rrb.Horizontal(*below),
                        row_shares=[3, 2], name=name)


def comparison_panel(rrb: Any, roots: list[str]) -> Any:
    """Compared rollouts channel by channel: p, q and r each with every rollout and the first one's reference."""
    below = [_time_series(rrb, f"{axis} (rad/s)", [f"+ {r}/pqr/{axis}" for r in roots] +
                          [f"+ {roots[0]}/pqr/{axis}_ref"]) for axis in "pqr"]
    top = rrb.Spatial3DView(name="3D paths", origin="/", contents=[f"+ {r}/path" for r in roots] +
                            [f"+ {r}/aircraft/**" for r in roots])
    return rrb.Vertical(top, rrb.Horizontal(*below), row_shares=[3, 2], name="compare")


def training_panel(rrb: Any, series: list[str]) -> Any:
    """One plot per kind of training curve (episode reward, Q0, evaluation PQR-MSE, ...), every run in it."""
    kinds: dict[str, list[str]] = {}
    for path in series:
        kinds.setdefault(path.rsplit("/", 1)[1], []).append(f"+ {path}")
    return rrb.Grid(*[_time_series(rrb, kind.replace("_", " "), paths) for kind, paths in kinds.items()],
                    name="training")


def blueprint(group: Contents, rollouts: list[str] | None = None, screenshot: bool = False) -> Any:
    """The review layout of one application: see the module docstring. ``rollouts`` restricts it to those
    roots; ``screenshot`` folds the side panels away."""
    import rerun.blueprint as rrb

    roots = rollouts if rollouts is not None else group.rollouts
    tabs: list[Any] = []
    if group.application_id == application_id("compare") and len(roots) > 1:
        tabs.append(comparison_panel(rrb, roots))
    elif roots and rollouts is None:
        tabs.append(rollout_panel(rrb, "all rollouts", roots, group.with_lambda))
    if group.training and rollouts is None:
        tabs.append(training_panel(rrb, group.training))
    tabs += [rollout_panel(rrb, rollout_name(r), [r], group.with_lambda) for r in roots]
    if not tabs:
        raise PilotcoreError(f"{', '.join(map(str, group.files))}: no rollouts or training curves to lay out")
    state: Literal["collapsed", "expanded"] = "collapsed" if screenshot else "expanded"
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), rrb.BlueprintPanel(state=state),
                         rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state=state), auto_views=False)


def views(node: Any) -> Iterable[Any]:
    """Every view of a blueprint (or container), depth first."""
    import rerun.blueprint as rrb

    if isinstance(node, rrb.Blueprint):
        yield from views(node.root_container)
    elif isinstance(node, rrb.Container):
        for child in node.contents:
            yield from views(child)
    else:
        yield node


def layout_problems(layout: Any, entity_paths: Iterable[str]) -> list[str]:
    """Filters of ``layout`` that match nothing in ``entity_paths``: Rerun accepts ``/**`` only as a suffix, so
    ``/rollouts/**/pqr/**`` is valid syntax that shows an empty view. One line per problem."""
    paths = set(entity_paths)
    problems = []
    for view in views(layout):
        contents = view.contents if view.contents is not None else "$origin/**"
        for expression in [contents] if isinstance(contents, str) else list(contents):
            rule = expression.removeprefix("+ ").replace("$origin", str(view.origin or ""))
            prefix = rule.removesuffix("/**")
            if "*" in prefix:
                problems.append(f"{view.name}: {expression!r} has a wildcard before the end (Rerun matches none)")
            elif not any(p == prefix or p.startswith(prefix + "/") for p in paths):
                problems.append(f"{view.name}: {expression!r} names no entity in the recordings")
    return problems


def save_blueprint(path: Path, group: Contents, rollouts: list[str] | None = None,
                   screenshot: bool = False) -> Path:
    """Write the layout (``.rbl``) for the group's application id. Atomic."""
    with atomic_path(path) as tmp:
        out = tmp.with_name(tmp.name + ".rbl")  # Rerun names the file by the suffix it is given
        try:
            blueprint(group, rollouts, screenshot).save(group.application_id, str(out))
            out.replace(tmp)
        finally:
            out.unlink(missing_ok=True)
    return path


@dataclass(frozen=True)
class Plan:
    """What ``pilot view`` opens: recordings and one layout per application."""

    recordings: list[Path]
    """The recording files to open (a comparison recording where two or more rollouts are picked)."""
    layouts: list[Path]
    """One blueprint file per application id."""


def plan(recordings: list[Path], patterns: list[str], folder: Path, screenshot: bool = False,
         layout_out: Path | None = None) -> Plan:
    """The recordings to open and their layouts (written to ``folder``, or to ``layout_out`` for one
    application): the picked rollouts in a comparison recording where two or more are picked."""
    contents = read_contents(recordings)
    picked = select(contents, patterns) if patterns else []
    if len(picked) > 1:
        recordings = [write_comparison(picked, folder)]
        contents = read_contents(recordings)
    chosen = {root for _, root in picked} if len(picked) == 1 else None
    layouts = []
    for app, group in contents.items():
        if layout_out is not None and len(contents) == 1:
            target = layout_out
        elif layout_out is not None:
            target = layout_out.with_name(f"{layout_out.stem}.{app}{layout_out.suffix or '.rbl'}")
        else:
            target = folder / f"{app}.rbl"
        rollouts = [r for r in group.rollouts if r in chosen] if chosen is not None else None
        if rollouts == []:
            continue  # the picked rollout is in another application's files
        problems = layout_problems(blueprint(group, rollouts, screenshot), group.entity_paths)
        if problems:
            raise PilotcoreError(f"{group.application_id} layout: {problems[0]}")
        layouts.append(save_blueprint(target, group, rollouts, screenshot))
    return Plan(recordings, layouts)


def analytics_config(folder: Path) -> Path:
    """A Rerun configuration folder with analytics off (Rerun has no environment switch for it, only this
    file), used as ``XDG_CONFIG_HOME`` of every viewer ``pilot view`` starts, whatever the user's own setting."""
    config = folder / "config"
    settings = config / "rerun" / "analytics.json"
    if not settings.exists():
        _write_analytics_off(settings, folder / "data" / "rerun" / "analytics")
    return config


def viewer_environment(folder: Path) -> dict[str, str]:
    """This process's environment with Rerun's configuration (analytics off) in the cache folder."""
    return {**os.environ, "XDG_CONFIG_HOME": str(analytics_config(folder))}


def command(recordings: list[Path], layouts: list[Path], web: bool, port: int) -> list[str]:
    """The viewer command line (native, or the web viewer bound to loopback on ``port``, its data server on
    ``port + 1``)."""
    viewer = [sys.executable, "-m", "rerun"]
    if web:
        viewer += ["--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(port), "--port", str(port + 1)]
    return [*viewer, *map(str, recordings), *map(str, layouts)]


def web_url(port: int) -> str:
    """The web viewer's address with its data server (``port + 1``) to connect to."""
    return f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{port + 1}%2Fproxy"


def open_viewer(view: Plan, web: bool, port: int, folder: Path) -> int:
    """Run the viewer until it is closed; its exit code."""
    return subprocess.call(command(view.recordings, view.layouts, web, port), env=viewer_environment(folder))


def colour_pixels(png: bytes, colours: Iterable[tuple[int, int, int]], box: tuple[float, float, float, float],
                  tolerance: int = 14) -> int:
    """Pixels of ``png`` within ``tolerance`` (per channel) of any of ``colours``, inside ``box`` (left, top,
    right, bottom as fractions of the image)."""
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)
    height, width = image.shape[:2]
    left, top, right, bottom = box
    part = image[int(top * height):int(bottom * height), int(left * width):int(right * width)]
    hits = np.zeros(part.shape[:2], dtype=bool)
    for colour in colours:
        hits |= (np.abs(part - np.asarray(colour, dtype=np.int16)) <= tolerance).all(axis=-1)
    return int(hits.sum())


SERIES = tuple(SERIES_COLORS[k] for k in ("p", "q", "r", "p_ref", "q_ref", "r_ref")) + COMPARE_COLORS
"""The P/Q/R colours (the controls share them: aileron p's, elevator q's, rudder r's) and the comparison
colours, which a comparison gives its paths and its series alike; they appear only in plots and legends."""
WHOLE = (0.0, 0.0, 1.0, 1.0)


@dataclass(frozen=True)
class Shot:
    """A screenshot of the viewer and what it shows."""

    png: bytes
    """The PNG bytes."""
    plotted: int
    """Pixels of the P/Q/R colours (the time-series panels)."""
    path: int
    """Pixels of the path colour (the 3D view)."""


PQR_PANEL = (0.0, 0.6, 0.33, 0.97)
"""Where the P/Q/R panel of a one-rollout layout lies in a screenshot (side panels folded away): the left third
of the bottom row (the controls, which share the P/Q/R colours, are in the middle third)."""


def measure(png: bytes, box: tuple[float, float, float, float] = WHOLE) -> Shot:
    """Series pixels inside ``box`` and path pixels anywhere in a screenshot."""
    return Shot(png, colour_pixels(png, SERIES, box), colour_pixels(png, (PATH_COLOR, *COMPARE_COLORS), WHOLE))


def free_port_pair() -> int:
    """A loopback port whose next port is free too (the web viewer and its data server)."""
    for _ in range(50):
        with socket.socket() as first, socket.socket() as second:
            first.bind(("127.0.0.1", 0))
            port = int(first.getsockname()[1])
            try:
                second.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
            return port
    raise PilotcoreError("no two free consecutive loopback ports for the web viewer")


def screenshot(view: Plan, out: Path, port: int, folder: Path, timeout_s: float = 150.0,
               settle_s: float = 6.0) -> Shot:
    """Serve ``view`` in the web viewer, open it in headless Chromium, wait until a path or a series is drawn
    (or ``timeout_s``), then ``settle_s`` more for the rest, and keep the screenshot as ``out`` (PNG)."""
    # its own process group: ``python -m rerun`` starts the viewer binary as a child, which must stop with it
    viewer = subprocess.Popen(command(view.recordings, view.layouts, True, port), env=viewer_environment(folder),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        with Browser() as browser:
            _wait_for_server(port, viewer)
            browser.open(web_url(port))
            shot = _wait_for_path(browser, viewer, timeout_s)
            if viewer.poll() is not None:
                raise PilotcoreError(f"rerun: the web viewer exited with code {viewer.returncode}")
            if shot.path == 0 and shot.plotted == 0:
                raise PilotcoreError(f"rerun: nothing drawn in the web viewer within {timeout_s:g} s")
            time.sleep(settle_s)
            shot = measure(browser.screenshot())
    finally:
        stop_group(viewer)
    with atomic_path(out) as tmp:
        tmp.write_bytes(shot.png)
    return shot


def _wait_for_server(port: int, viewer: subprocess.Popen[bytes], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if viewer.poll() is not None:
            raise PilotcoreError(f"rerun: the web viewer exited with code {viewer.returncode} (port {port} in use?)")
        try:
            httpx.get(f"http://127.0.0.1:{port}/", timeout=2)
            return
        except httpx.HTTPError:
            time.sleep(0.3)
    raise PilotcoreError(f"rerun: the web viewer did not answer on 127.0.0.1:{port} within {timeout_s:g} s")


def _wait_for_path(browser: Browser, viewer: subprocess.Popen[bytes], timeout_s: float) -> Shot:
    deadline = time.monotonic() + timeout_s
    shot = measure(browser.screenshot())
    while shot.path == 0 and shot.plotted == 0 and time.monotonic() < deadline and viewer.poll() is None:
        time.sleep(2.0)
        shot = measure(browser.screenshot())
    return shot


def rerun_analytics_off(config_home: Path | None = None) -> str:
    """Turn the user's Rerun analytics off where the user has not chosen (no ``rerun/analytics.json`` in
    ``$XDG_CONFIG_HOME``, ``~/.config`` by default): what ``rerun analytics disable`` writes, without the
    first-run notice it prints first. A choice already made is left as it is."""
    home = config_home or Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    settings = home / "rerun" / "analytics.json"
    if settings.exists():
        try:
            enabled = json.loads(settings.read_text()).get("analytics_enabled", True)
        except (ValueError, AttributeError):
            return f"{settings}: not Rerun's JSON; left as it is (rerun analytics disable rewrites it)"
        return f"{settings}: Rerun analytics {'on' if enabled else 'off'} (left as chosen)"
    _write_analytics_off(settings, Path.home() / ".local" / "share" / "rerun" / "analytics")
    return f"{settings}: Rerun analytics off"


def _write_analytics_off(settings: Path, data_dir: Path) -> None:
    settings.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(settings) as tmp:
        tmp.write_text(json.dumps({"analytics_enabled": False, "analytics_id": uuid.uuid4().hex, "metadata": {},
                                   "config_file_path": str(settings), "data_dir_path": str(data_dir)}))


if __name__ == "__main__":  # `make install`: the project's `rerun` starts without the analytics notice
    print(rerun_analytics_off())
