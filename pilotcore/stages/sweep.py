"""Step 0 of the paper: the NDI expert replicates each demonstration on the source over the trim grid.

:func:`run_chunk` flies one batch of trims for one maneuver (pure computation; the Prefect flow fans chunks
out, :func:`collect` gathers them) and :func:`run` flies every chunk in turn; :func:`write` writes the completed
rollouts as a partitioned Parquet lake (``maneuver=<m>/vt=<v>/h=<h>/part-0.parquet``), atomically as a whole,
plus metrics, a report and the Rerun recording. Rollouts that terminate, depart or miss the maneuver's criterion
never enter the lake; they are listed with their reason in ``metrics/sweep.json``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from pilotcore import __version__, maneuvers
from pilotcore.aircraft import airframes
from pilotcore.aircraft.source import SourceAircraft
from pilotcore.aircraft.trim import trim
from pilotcore.closure import code_hash
from pilotcore.data.io import atomic_path, read_metadata, rollout_id, write_json, write_parquet
from pilotcore.data.schema import OBSERVATION_COLUMNS, UNITS
from pilotcore.evaluate.rollout import ROLLOUT_EXTRA_COLUMNS, NDIPolicy, Rollout, fly_reference
from pilotcore.learn import checkpoint
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference, reference_path
from pilotcore.record import write_recording
from pilotcore.stages.project import ProjectParams, source_params

FloatArray = npt.NDArray[np.float64]
ROLLOUT_COLUMNS: tuple[str, ...] = (*OBSERVATION_COLUMNS, *ROLLOUT_EXTRA_COLUMNS)


@dataclass(frozen=True)
class SweepInputs:
    """What the stage reads."""

    references: Path
    """The folder of references (``data/references``), the demo trim's per maneuver."""


@dataclass(frozen=True)
class SweepOutputs:
    """What the stage writes."""

    lake: Path
    """The Parquet lake (``data/sweep``), replaced as a whole."""
    metrics: Path
    """The metrics JSON (``metrics/sweep.json``)."""
    report: Path
    """The markdown table of PQR-MSE over the grid (``reports/sweep.md``)."""
    recording: Path
    """The Rerun recording of every rollout (``recordings/sweep.rrd``)."""


@dataclass(frozen=True)
class Chunk:
    """One batch of the sweep's work: trims of one maneuver flown side by side."""

    maneuver: str
    """The maneuver id."""
    points: tuple[tuple[float, float], ...]
    """The trims (vt ft/s, h ft)."""


@dataclass(frozen=True)
class SweepResult:
    """The stage's result: every maneuver's rollouts over the grid."""

    rollouts: dict[str, list[Rollout]]
    """By maneuver id, each maneuver's rollouts sorted by (vt, h); those that did not complete included."""
    reference_demos: dict[str, Any]
    """By maneuver id, the demonstration its reference came from (the reference's ``demo`` metadata)."""

    def metrics(self) -> dict[str, Any]:
        """``metrics/sweep.json``: per maneuver the trims, completions, PQR-MSE spread, samples, the reference
        trim's flight and the excluded rollouts with their reason."""
        return {m: _summary(m, rs) for m, rs in self.rollouts.items()}


def references(project: ProjectParams, inputs: SweepInputs) -> dict[str, FloatArray]:
    """The demo trim's reference of every maneuver."""
    return {m: load_reference(reference_path(inputs.references, project.sweep.demo_trim, m))
            for m in project.sweep.maneuvers}


def chunks(project: ProjectParams) -> list[Chunk]:
    """The sweep's work split into ``sweep.chunks`` batches of grid points per maneuver."""
    points = project.sweep.grid.points()
    parts = np.array_split(np.arange(len(points)), min(project.sweep.chunks, len(points)))
    return [Chunk(m, tuple(points[i] for i in part)) for m in project.sweep.maneuvers for part in parts]


def run_chunk(project: ProjectParams, chunk: Chunk, reference: FloatArray) -> list[Rollout]:
    """Trim and fly one batch; points that cannot be trimmed come back as rollouts with no samples."""
    params = source_params(project)
    vt = np.array([p[0] for p in chunk.points])
    h = np.array([p[1] for p in chunk.points])
    drawn = airframes.draw(project.airframes, params.as_vector(), [airframe_key(chunk.maneuver, v, a)
                                                                    for v, a in chunk.points])
    trims = trim(params, vt, h, matrix=drawn)
    ok = np.flatnonzero(trims.converged)
    out: list[Rollout] = []
    if ok.size:
        sub = type(trims)(trims.states[ok], trims.controls[ok], trims.converged[ok], trims.residual[ok],
                          tuple(trims.reasons[i] for i in ok), trims.params[ok])
        aircraft = SourceAircraft(params, project.sim.dt_s)
        aircraft.reset(sub)
        out = fly_reference(aircraft, NDIPolicy(project.ndi), reference, maneuvers.get(chunk.maneuver),
                            project.evaluate, [rollout_id(chunk.maneuver, vt[i], h[i]) for i in ok])
    empty = np.zeros((0, len(ROLLOUT_COLUMNS)))
    for i in np.flatnonzero(~trims.converged):
        out.append(Rollout(rollout_id(chunk.maneuver, vt[i], h[i]), float(vt[i]), float(h[i]), empty,
                           f"cannot trim: {trims.reasons[i]}", False, ()))
    return sorted(out, key=lambda r: (r.vt_fps, r.h_ft))


def airframe_key(maneuver: str, vt_fps: float, h_ft: float) -> str:
    """The key of the airframe the sweep flies ``maneuver`` with from the trim (vt, h) (``airframes``)."""
    return f"sweep/{maneuver}/{vt_fps:g}/{h_ft:g}"


def chunk_key(project: ProjectParams, chunk: Chunk, reference: FloatArray) -> str:
    """Everything a chunk's rollouts depend on: code, source aircraft and its airframe draws, NDI, sampling, its
    trims, the reference."""
    config = [code_hash(__name__), source_params(project).content_hash(), dataclasses.asdict(project.airframes),
              dataclasses.asdict(project.sim), dataclasses.asdict(project.ndi), dataclasses.asdict(project.evaluate),
              chunk.maneuver, chunk.points]
    return checkpoint.run_key(config, reference)[:20]


def save_chunk(path: Path, rollouts: list[Rollout]) -> None:
    """A finished chunk's rollouts as one ``.npz`` (no pickle), atomically: what an interrupted sweep resumes."""
    meta = [{"rollout_id": r.rollout_id, "vt_fps": r.vt_fps, "h_ft": r.h_ft, "terminated_reason": r.terminated_reason,
             "completed": r.completed, "completion_reasons": list(r.completion_reasons), "metrics": r.metrics}
            for r in rollouts]
    arrays = {f"table_{i}": r.table for i, r in enumerate(rollouts)}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez(handle, **arrays)  # type: ignore[arg-type]


def load_chunk(path: Path) -> list[Rollout] | None:
    """The rollouts :func:`save_chunk` wrote, or None when there is no such file."""
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(data["meta"].tobytes())
        return [Rollout(m["rollout_id"], m["vt_fps"], m["h_ft"], data[f"table_{i}"], m["terminated_reason"],
                        m["completed"], tuple(m["completion_reasons"]), m["metrics"]) for i, m in enumerate(meta)]


def collect(project: ProjectParams, inputs: SweepInputs, work: list[Chunk],
            flown: dict[int, list[Rollout]]) -> SweepResult:
    """The stage's result from the rollouts of every chunk of ``work`` (``flown`` by its index in ``work``)."""
    rollouts: dict[str, list[Rollout]] = {m: [] for m in project.sweep.maneuvers}
    for i, chunk in enumerate(work):
        rollouts[chunk.maneuver] += flown[i]
    for flights in rollouts.values():
        flights.sort(key=lambda r: (r.vt_fps, r.h_ft))
    return SweepResult(rollouts, reference_demos(project, inputs, list(rollouts)))


def reference_demos(project: ProjectParams, inputs: SweepInputs, maneuver_ids: list[str]) -> dict[str, Any]:
    """By maneuver, the demonstration its reference came from (recorded in every file of the lake)."""
    return {m: read_metadata(reference_path(inputs.references, project.sweep.demo_trim, m)).get("demo")
            for m in maneuver_ids}


def run(project: ProjectParams, inputs: SweepInputs) -> SweepResult:
    """Every chunk flown in turn (the ``sweep`` flow fans them out)."""
    loaded = references(project, inputs)
    work = chunks(project)
    return collect(project, inputs, work, {i: run_chunk(project, c, loaded[c.maneuver]) for i, c in enumerate(work)})


def _partition(out_dir: Path, maneuver: str, vt: float, h: float) -> Path:
    return out_dir / f"maneuver={maneuver}" / f"vt={vt:g}" / f"h={h:g}" / "part-0.parquet"


def _table(rollout: Rollout) -> pa.Table:
    columns: dict[str, Any] = {name: rollout.table[:, i] for i, name in enumerate(ROLLOUT_COLUMNS)}
    columns["rollout_id"] = [rollout.rollout_id] * len(rollout.table)
    return pa.table(columns)


def _summary(maneuver: str, rollouts: list[Rollout]) -> dict[str, Any]:
    done = [r for r in rollouts if r.completed]
    pqr = np.array([r.metrics["pqr_mse"] for r in done]) if done else np.array([np.nan])
    at_paper = next((r for r in rollouts if (r.vt_fps, r.h_ft) == PAPER_TRIM), None)
    return {
        "policy": "ndi",
        "trims": len(rollouts),
        "completed": len(done),
        "completion_rate": len(done) / len(rollouts) if rollouts else 0.0,
        "pqr_mse_median": float(np.median(pqr)),
        "pqr_mse_max": float(np.max(pqr)),
        "samples": int(sum(len(r.table) for r in done)),
        "at_750_15000": None if at_paper is None else {**at_paper.metrics, "completed": at_paper.completed},
        "excluded": [{"rollout_id": r.rollout_id, "reason": r.terminated_reason or "; ".join(r.completion_reasons)}
                     for r in rollouts if not r.completed],
    }


def report_markdown(results: dict[str, list[Rollout]]) -> str:
    """A PQR-MSE table over the grid per maneuver (rows: altitude, columns: airspeed)."""
    lines = ["# NDI sweep: PQR-MSE (rad^2/s^2) over the trim grid", ""]
    for maneuver, rollouts in results.items():
        vts = sorted({r.vt_fps for r in rollouts})
        hs = sorted({r.h_ft for r in rollouts})
        cell = {(r.vt_fps, r.h_ft): r for r in rollouts}
        lines += [f"## {maneuver}", "", "| h (ft) \\ vt (ft/s) | " + " | ".join(f"{v:g}" for v in vts) + " |",
                  "|---|" + "---|" * len(vts)]
        for h in hs:
            row = [f"{cell[(v, h)].metrics['pqr_mse']:.2e}" if cell[(v, h)].completed else "failed" for v in vts]
            lines.append(f"| {h:g} | " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def write(project: ProjectParams, result: SweepResult, outputs: SweepOutputs) -> dict[str, Any]:
    """Write the lake (atomically, as a whole directory), metrics, report and recording; returns the metrics."""
    out_dir = outputs.lake
    staging = out_dir.with_name(f".tmp-{out_dir.name}-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        _write_partitions(project, result, staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)  # a failed write (disk full, ...) leaves no half lake
        raise
    if out_dir.exists():
        shutil.rmtree(out_dir)
    staging.mkdir(parents=True, exist_ok=True)
    os.replace(staging, out_dir)
    metrics = result.metrics()
    write_json(metrics, outputs.metrics)
    with atomic_path(outputs.report) as tmp:
        tmp.write_text(report_markdown(result.rollouts))
    write_recording(outputs.recording, "sweep", (
        (r.rollout_id, r.table, _info(m, r)) for m, rs in result.rollouts.items() for r in rs))
    return metrics


def _write_partitions(project: ProjectParams, result: SweepResult, staging: Path) -> None:
    params = source_params(project)
    for maneuver, rollouts in result.rollouts.items():
        for r in rollouts:
            if not r.completed:
                continue
            write_parquet(_table(r), _partition(staging, maneuver, r.vt_fps, r.h_ft), {
                "maneuver": maneuver, "aircraft": params.name, "aircraft_params_hash": params.content_hash(),
                "trim": {"vt_fps": r.vt_fps, "h_ft": r.h_ft}, "producer": "ndi",
                "producer_version": __version__, "reference": result.reference_demos[maneuver],
                "params": {"ndi": project.ndi.__dict__, "evaluate": project.evaluate.__dict__,
                           "dt_s": project.sim.dt_s},
                "metrics": r.metrics, "units": UNITS,
                **({"airframe": airframes.factors(project.airframes, airframe_key(maneuver, r.vt_fps, r.h_ft))}
                   if project.airframes.randomise else {}),
            })


def _info(maneuver: str, r: Rollout) -> str:
    return r.describe(f"{maneuver}, policy ndi")
