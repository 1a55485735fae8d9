"""Rerun recordings of rollouts: one ``.rrd`` per stage, one entity path per rollout, one timeline ``t`` (s).

Per rollout ``rollouts/<id>``: the aircraft's pose (``aircraft``: east-north-up position in ft and attitude
from phi, theta, psi) and its flight path (``path``), P/Q/R against the reference (``pqr/p``, ``pqr/p_ref``,
...), the four controls (``controls/...``), lambda (who flew: 1 learner, 0 expert) where it applies, and
static text with the trim and the outcome. Written column-wise (``send_columns``), so recording costs little.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.data.io import atomic_path
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex

FloatArray = npt.NDArray[np.float64]
TIMELINE = "t"
_CONTROLS = (("throttle", ObsIndex.THROTTLE), ("elevator_deg", ObsIndex.ELEVATOR_DEG),
             ("aileron_deg", ObsIndex.AILERON_DEG), ("rudder_deg", ObsIndex.RUDDER_DEG))


def attitude_quaternions(phi: FloatArray, theta: FloatArray, psi: FloatArray) -> FloatArray:
    """Body-to-NED rotation (3-2-1 Euler) as (x, y, z, w) quaternions."""
    cphi, sphi = np.cos(phi / 2), np.sin(phi / 2)
    cth, sth = np.cos(theta / 2), np.sin(theta / 2)
    cpsi, spsi = np.cos(psi / 2), np.sin(psi / 2)
    w = cphi * cth * cpsi + sphi * sth * spsi
    x = sphi * cth * cpsi - cphi * sth * spsi
    y = cphi * sth * cpsi + sphi * cth * spsi
    z = cphi * cth * spsi - sphi * sth * cpsi
    return np.column_stack([x, y, z, w])


def _log_rollout(rec: Any, rr: Any, entity: str, table: FloatArray, info: str) -> None:
    t = table[:, ObsIndex.T_S]
    times = [rr.TimeColumn(TIMELINE, duration=t)]
    position = np.column_stack([table[:, ObsIndex.PE_FT], table[:, ObsIndex.PN_FT], table[:, ObsIndex.H_FT]])
    quaternion = attitude_quaternions(table[:, ObsIndex.PHI_RAD], table[:, ObsIndex.THETA_RAD],
                                      table[:, ObsIndex.PSI_RAD])
    rec.send_columns(f"{entity}/aircraft", indexes=times,
                     columns=rr.Transform3D.columns(translation=position, quaternion=quaternion))
    rec.send_columns(f"{entity}/path", indexes=times,
                     columns=rr.Points3D.columns(positions=position).partition(lengths=np.ones(len(t), int)))
    for k, name in enumerate(("p", "q", "r")):
        rec.send_columns(f"{entity}/pqr/{name}", indexes=times,
                         columns=rr.Scalars.columns(scalars=table[:, ObsIndex.P_RPS + k]))
        if table.shape[1] > N_OBSERVATION_COLUMNS:
            rec.send_columns(f"{entity}/pqr/{name}_ref", indexes=times,
                             columns=rr.Scalars.columns(scalars=table[:, N_OBSERVATION_COLUMNS + k]))
    for name, column in _CONTROLS:
        rec.send_columns(f"{entity}/controls/{name}", indexes=times,
                         columns=rr.Scalars.columns(scalars=table[:, column]))
    if table.shape[1] > N_OBSERVATION_COLUMNS + 3:
        rec.send_columns(f"{entity}/lambda", indexes=times,
                         columns=rr.Scalars.columns(scalars=table[:, N_OBSERVATION_COLUMNS + 3]))
    rec.log(f"{entity}/info", rr.TextDocument(info), static=True)


def write_recording(path: Path, stage: str, rollouts: Iterable[tuple[str, FloatArray, str]]) -> Path:
    """One recording of a stage: ``rollouts`` yields (rollout id, table, info text). Written atomically."""
    import rerun as rr

    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(f"pilotcore-{stage}", recording_id=f"{stage}-{path.stem}")
        rec.save(str(tmp))
        for rollout_id, table, info in rollouts:
            if len(table):
                _log_rollout(rec, rr, f"rollouts/{rollout_id}", table, info)
        rec.flush()
        rec.disconnect()
    return path


def write_curves(path: Path, stage: str, curves: dict[str, tuple[list[int], list[float]]],
                 timeline: str = "episode") -> Path:
    """Training curves (entity -> (indexes, values)) on the sequence timeline ``timeline`` (episode numbers by
    default). Atomic."""
    import rerun as rr

    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(f"pilotcore-{stage}", recording_id=f"{stage}-{path.stem}")
        rec.save(str(tmp))
        for entity, (episodes, values) in curves.items():
            if len(episodes):
                rec.send_columns(f"training/{entity}", indexes=[rr.TimeColumn(timeline, sequence=episodes)],
                                 columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))
        rec.flush()
        rec.disconnect()
    return path


def read_entity_rows(path: Path) -> dict[str, int]:
    """Rows per entity path of a recording (for tests and `pilot view --summary`)."""
    import rerun.chunk as rc

    counts: dict[str, int] = {}
    for chunk in rc.RrdReader(str(path)).store().stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts
