"""Rerun recordings of rollouts: one ``.rrd`` per stage (per iteration for C-DAgger), one entity path per rollout,
one timeline ``t`` (s), one application id per stage (``pilotcore-<stage>``) so one review layout serves every
file of a stage.

Per rollout ``rollouts/<id>``: the whole flight path as a line (``path``, east-north-up in ft), the aircraft's
pose at the time cursor (``aircraft``: position and body-to-ENU attitude from phi, theta, psi, drawn as a
wire-frame glyph in ``aircraft/shape``), P/Q/R against the reference (``pqr/p``, ``pqr/p_ref``, ...), the four
controls (``controls/...``), lambda (who flew: 1 learner, 0 expert) where it applies, and static text with the
trim and the outcome (``info``). Every series has a fixed colour and name, so a layout reads the same for every
file. Written column-wise (``send_columns``), so recording costs little.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.data.io import atomic_path
from pilotcore.data.schema import ObsIndex, RolloutIndex
from pilotcore.record import canonical

FloatArray = npt.NDArray[np.float64]
TIMELINE = "t"
APPLICATION_PREFIX = "pilotcore-"
_CONTROLS = (("throttle", ObsIndex.THROTTLE), ("elevator_deg", ObsIndex.ELEVATOR_DEG),
             ("aileron_deg", ObsIndex.AILERON_DEG), ("rudder_deg", ObsIndex.RUDDER_DEG))
SERIES_COLORS: dict[str, tuple[int, int, int]] = {
    "p": (235, 100, 40), "q": (40, 190, 90), "r": (150, 70, 230),
    "p_ref": (140, 55, 15), "q_ref": (15, 105, 45), "r_ref": (85, 35, 140),
    "throttle": (230, 200, 40), "elevator_deg": (40, 190, 90), "aileron_deg": (235, 100, 40),
    "rudder_deg": (150, 70, 230), "lambda": (200, 80, 220),
}
"""Fixed series colours (p/q/r bright, their references dark), none of them a colour of the viewer's own, so the
review layout reads the same for every file and the browser test can tell plotted data from the viewer itself."""
TRAINING_COLORS = ((0, 170, 200), (240, 200, 0), (150, 90, 30), (90, 200, 60), (220, 60, 120))
"""One colour per training run (``chandelle/tl_td3``, ``chandelle/td3_scratch``, ...), the same in every plot."""
PATH_COLOR = (255, 40, 200)
AIRCRAFT_COLOR = (20, 30, 90)
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]")


def application_id(stage: str) -> str:
    return f"{APPLICATION_PREFIX}{stage}"


def entity_name(name: str) -> str:
    """A rollout name as one entity path segment: ``tl@700/16000`` -> ``tl_at_700_16000``, ``tl_weight+10%`` ->
    ``tl_weight_p10pct`` (Rerun would escape these characters, and a ``/`` would nest one rollout in another)."""
    return _UNSAFE.sub("_", name.replace("@", "_at_").replace("+", "_p").replace("%", "pct"))


def body_to_enu(phi: FloatArray, theta: FloatArray, psi: FloatArray) -> FloatArray:
    """(N, 3, 3) rotation matrices from body axes (x forward, y right, z down) to east-north-up: the 3-2-1 Euler
    direction cosines to north-east-down (Stevens & Lewis eq. 1.3-20, transposed), then NED -> ENU."""
    cphi, sphi, cth, sth, cpsi, spsi = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    ned = np.empty((len(phi), 3, 3))
    ned[:, 0] = np.column_stack([cth * cpsi, sphi * sth * cpsi - cphi * spsi, cphi * sth * cpsi + sphi * spsi])
    ned[:, 1] = np.column_stack([cth * spsi, sphi * sth * spsi + cphi * cpsi, cphi * sth * spsi - sphi * cpsi])
    ned[:, 2] = np.column_stack([-sth, sphi * cth, cphi * cth])
    enu: FloatArray = np.einsum("ij,njk->nik", _NED_TO_ENU, ned)
    return enu


def aircraft_glyph(length_ft: float) -> list[FloatArray]:
    """A wire-frame aircraft in body axes (fuselage, wing, tail plane, fin up), ``length_ft`` nose to tail."""
    half, span = length_ft / 2, length_ft * 0.6
    return [np.array([[half, 0, 0], [-half, 0, 0]]),
            np.array([[0.1 * half, -span / 2, 0], [0.2 * half, 0, 0], [0.1 * half, span / 2, 0]]),
            np.array([[-half, -span / 5, 0], [-0.8 * half, 0, 0], [-half, span / 5, 0]]),
            np.array([[-0.8 * half, 0, 0], [-half, 0, -span / 4]])]


def _series(rec: Any, rr: Any, entity: str, name: str, times: list[Any], values: FloatArray) -> None:
    rec.log(entity, rr.SeriesLines(colors=[SERIES_COLORS[name]], names=[name], widths=[2.0]), static=True)
    rec.send_columns(entity, indexes=times, columns=rr.Scalars.columns(scalars=values))


def _log_rollout(rec: Any, rr: Any, entity: str, table: FloatArray, info: str) -> None:
    t = table[:, ObsIndex.T_S]
    times = [rr.TimeColumn(TIMELINE, duration=t)]
    position = np.column_stack([table[:, ObsIndex.PE_FT], table[:, ObsIndex.PN_FT], table[:, ObsIndex.H_FT]])
    rotation = body_to_enu(table[:, ObsIndex.PHI_RAD], table[:, ObsIndex.THETA_RAD], table[:, ObsIndex.PSI_RAD])
    rec.log(f"{entity}/path", rr.LineStrips3D([position], colors=[PATH_COLOR], radii=[rr.Radius.ui_points(2.0)]),
            static=True)
    extent_ft = float(np.ptp(position, axis=0).max()) if len(position) > 1 else 0.0
    rec.log(f"{entity}/aircraft/shape", rr.LineStrips3D(aircraft_glyph(max(0.08 * extent_ft, 60.0)),
                                                        colors=[AIRCRAFT_COLOR], radii=[rr.Radius.ui_points(2.5)]),
            static=True)
    rec.send_columns(f"{entity}/aircraft", indexes=times,
                     columns=rr.Transform3D.columns(translation=position, mat3x3=rotation))
    for k, name in enumerate(("p", "q", "r")):
        _series(rec, rr, f"{entity}/pqr/{name}", name, times, table[:, ObsIndex.P_RPS + k])
        if table.shape[1] > RolloutIndex.P_REF_RPS:
            _series(rec, rr, f"{entity}/pqr/{name}_ref", f"{name}_ref", times, table[:, RolloutIndex.P_REF_RPS + k])
    for name, column in _CONTROLS:
        _series(rec, rr, f"{entity}/controls/{name}", name, times, table[:, column])
    if table.shape[1] > RolloutIndex.LAMBDA:
        _series(rec, rr, f"{entity}/lambda", "lambda", times, table[:, RolloutIndex.LAMBDA])
    rec.log(f"{entity}/info", rr.TextDocument(info), static=True)


def _write(path: Path, stage: str, recording_id: str, name: str, log: Callable[[Any, Any], None]) -> Path:
    """``log(rec, rr)`` into a recording of ``stage`` written atomically at ``path`` as byte-reproducible bytes
    (:mod:`pilotcore.record.canonical`): the same logging gives the same file in every process."""
    import rerun as rr

    with atomic_path(path) as tmp:
        raw = tmp.with_name(f"{tmp.name}.raw")
        try:
            rec = canonical.stream(application_id(stage), recording_id)
            rec.save(str(raw))
            rec.send_recording_name(name)
            log(rec, rr)
            rec.flush()
            rec.disconnect()
            canonical.canonicalize(raw, tmp)
        finally:
            raw.unlink(missing_ok=True)
    return path


def write_recording(path: Path, stage: str, rollouts: Iterable[tuple[str, FloatArray, str]],
                    name: str | None = None) -> Path:
    """One recording of a stage: ``rollouts`` yields (rollout id, table, info text); an id's ``/`` nests it
    under a group (``chandelle/tl``), each segment made safe with :func:`entity_name` by the caller. ``name`` is
    the recording's name in the viewer's recordings list (stage and file stem by default). Written atomically,
    the same bytes for the same rollouts."""
    name = name or f"{stage} {path.stem}"

    def log(rec: Any, rr: Any) -> None:
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for rollout_id, table, info in rollouts:
            if len(table):
                _log_rollout(rec, rr, f"rollouts/{rollout_id}", table, info)

    return _write(path, stage, name.replace(" ", "-"), name, log)


def write_curves(path: Path, stage: str, curves: dict[str, tuple[list[int], list[float]]],
                 timeline: str = "episode") -> Path:
    """Training curves (entity ``<run>/<curve>`` -> (indexes, values)) on the sequence timeline ``timeline``
    (episode numbers by default), under the stage's application id, one colour per run. Atomic, reproducible."""
    runs = sorted({entity.rsplit("/", 1)[0] for entity in curves})

    def log(rec: Any, rr: Any) -> None:
        for entity, (episodes, values) in curves.items():
            if len(episodes):
                colour = TRAINING_COLORS[runs.index(entity.rsplit("/", 1)[0]) % len(TRAINING_COLORS)]
                rec.log(f"training/{entity}", rr.SeriesLines(names=[entity], widths=[2.0], colors=[colour]),
                        static=True)
                rec.send_columns(f"training/{entity}", indexes=[rr.TimeColumn(timeline, sequence=episodes)],
                                 columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))

    return _write(path, stage, f"{stage}-{path.stem}", f"{stage} {path.stem}", log)


def read_entity_rows(path: Path) -> dict[str, int]:
    """Rows per entity path of a recording (for tests and `pilot view --summary`)."""
    import rerun.chunk as rc

    counts: dict[str, int] = {}
    for chunk in rc.RrdReader(str(path)).store().stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


def read_application_id(path: Path) -> str:
    """The application id of a recording file (``pilotcore-<stage>``); '' where the file holds no recording."""
    import rerun.chunk as rc

    entries = rc.RrdReader(str(path)).recordings()
    return str(entries[0].application_id) if entries else ""
