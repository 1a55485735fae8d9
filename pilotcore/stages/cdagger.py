"""Stages ``cdagger`` and ``dagger``: the iterations per maneuver, resumable, with their data, models and reports.

:func:`run_maneuver` runs one maneuver's iterations and :func:`run` every maneuver's. Each iteration persists its
data partition, model directory and recording as it finishes (under :class:`CDaggerInputs`' ``data``, ``models``
and ``recordings``): that is what a killed stage resumes from, as other stages resume from their checkpoints.
:func:`write` writes the stage's outputs: the handed-on model per maneuver, the metrics and the reports.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from pilotcore import hold, maneuvers
from pilotcore.closure import code_hash
from pilotcore.data.demos import demo_table
from pilotcore.data.io import atomic_path, write_json, write_parquet
from pilotcore.data.io import rollout_id as trim_id
from pilotcore.data.schema import N_OBSERVATION_COLUMNS
from pilotcore.errors import ConfigError
from pilotcore.evaluate import paper
from pilotcore.evaluate.figures import plot_envelope_comparison
from pilotcore.learn.bc import load_rollouts
from pilotcore.learn.cdagger import (
    LABEL_COLUMNS,
    METHODS,
    Settings,
    evaluate_alone,
    expert_outside_stable,
    merit,
    run_iteration,
    stop_reason,
)
from pilotcore.learn.policy import CompositeLSTMPolicy, load_model, save_model
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference, reference_path
from pilotcore.record import write_recording
from pilotcore.stages.project import ProjectParams

FloatArray = npt.NDArray[np.float64]


def _input_hash(*parts: Any) -> str:
    """An iteration's inputs and the code it runs (this stage's import closure): equal hashes, equal results."""
    payload = json.dumps([code_hash(__name__)[:16], *parts], sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _write_partition(table: FloatArray, rollout_id: str, path: Any, metadata: dict[str, Any]) -> None:
    columns = demo_table(table[:, :N_OBSERVATION_COLUMNS], rollout_id)
    extra = ("p_ref_rps", "q_ref_rps", "r_ref_rps", "lambda", *LABEL_COLUMNS)
    for j, name in enumerate(extra):
        columns = columns.append_column(name, pa.array(table[:, N_OBSERVATION_COLUMNS + j]))
    write_parquet(columns.select([*columns.column_names[:18], *extra, "rollout_id"]), path, metadata)


def _read_partitions(folder: Any, rollout_ids: list[str]) -> dict[str, FloatArray]:
    tables = {}
    for rollout_id in rollout_ids:
        table = pq.read_table(folder / f"{rollout_id}.parquet")
        tables[rollout_id] = np.column_stack([table.column(c).to_numpy() for c in table.column_names
                                              if c != "rollout_id"])
    return tables


class Iterations:
    """The iterations of one maneuver and the state they carry from one to the next: the learner, the
    aggregate data, the parent model's weights hash. :meth:`step` runs iteration ``k`` (or takes it from disk
    when it already ran with the same inputs); the ``cdagger`` flow runs each step as a Prefect task."""

    def __init__(self, project: ProjectParams, maneuver_id: str, bc_model: Path, lake: Path, references: Path,
                 out_data: Path, out_models: Path, method: str, out_recordings: Path | None) -> None:
        if method not in METHODS:
            raise ValueError(f"method: unknown '{method}'; known: {', '.join(METHODS)}")
        self.project, self.maneuver_id, self.method = project, maneuver_id, method
        self.settings = Settings(project.cdagger, project.bc, project.ndi, project.evaluate, project.fleet,
                                        project.airframes)
        self.maneuver = maneuvers.get(maneuver_id)
        self.out_data, self.out_models, self.out_recordings = Path(out_data), Path(out_models), out_recordings
        self.model, self.card = load_model(Path(bc_model))
        self.reference = load_reference(reference_path(Path(references), project.sweep.demo_trim, maneuver_id))
        self.data = load_rollouts(Path(lake), maneuver_id)
        grid = list(project.sweep.grid.points())
        self.points = [PAPER_TRIM, *[p for p in grid if p != PAPER_TRIM]]
        # Only C-DAgger's gain search uses X_stable; plain DAgger never tests it.
        outside = expert_outside_stable(self.settings, self.reference, self.maneuver, self.points) \
            if method == "cdagger" else []
        if outside:
            raise ConfigError(f"cdagger.stable: the NDI expert itself leaves X_stable on the {maneuver_id} at "
                              f"{'; '.join(outside)}; no gain could ever be feasible there. Widen those bounds")
        self.parent = self.card["weights_sha256"]
        self.last = 0
        """The last iteration whose state this object holds."""

    def bc_record(self) -> dict[str, Any]:
        """Iteration 0: the BC policy alone."""
        metrics, _ = evaluate_alone(self.settings, self.model, self.reference, self.maneuver, self.points)
        return {"iteration": 0, **metrics, "policy": "bc"}

    def key(self, k: int) -> str:
        """The input hash of iteration ``k`` given the state after ``k - 1``."""
        project = self.project
        return _input_hash(self.method, self.parent, self.card.get("data_hash"), project.cdagger, project.ndi,
                           project.evaluate, project.bc, project.airframes, k, sorted(self.data))

    def _directory(self, k: int) -> Path:
        return self.out_models / self.maneuver_id / f"iter_{k}"

    def _partition(self, k: int) -> Path:
        return self.out_data / f"iter={k}" / f"maneuver={self.maneuver_id}"

    def finished(self, k: int, key: str) -> bool:
        """Iteration ``k`` ran with the inputs of ``key`` and every file it wrote is there."""
        saved = self._directory(k) / "card.json"
        done = json.loads(saved.read_text()) if saved.exists() else {}
        written = done.get("iteration", {}).get("rollouts")
        return (done.get("input_hash") == key and written is not None
                and all((self._partition(k) / f"{r}.parquet").exists() for r in written))

    def step(self, k: int, key: str) -> dict[str, Any]:
        """Iteration ``k``: resumed from its files when :meth:`finished`, otherwise run and written."""
        record = self.resume(k) if self.finished(k, key) else self._run(k, key)
        self.last = k
        return record

    def resume(self, k: int) -> dict[str, Any]:
        """The state after iteration ``k`` from exactly the files it wrote."""
        self.model, it_card = load_model(self._directory(k))
        record: dict[str, Any] = it_card["iteration"]
        self.data.update(_read_partitions(self._partition(k), record["rollouts"]))
        self.parent, self.last = it_card["weights_sha256"], k
        return record

    def _run(self, k: int, key: str) -> dict[str, Any]:
        partition = self._partition(k)
        shutil.rmtree(partition, ignore_errors=True)  # a stale partition of another run must not leak in
        method, maneuver_id = self.method, self.maneuver_id
        result = run_iteration(self.settings, self.maneuver, self.model, self.reference, self.data, k, self.points,
                               method)
        record = {**result["record"], "rollouts": sorted(result["new"])}
        for rollout_id, table in result["new"].items():
            _write_partition(table, rollout_id, partition / f"{rollout_id}.parquet",
                             {"maneuver": maneuver_id, "iteration": k, "producer": method,
                              "labels": "expert (NDI) commands in the label_* columns", "gain": record["gain"]})
        hold.point("cdagger-iteration", k)
        if self.out_recordings is not None:
            path = Path(self.out_recordings) / maneuver_id / f"iter_{k}.rrd"
            # named by trim only (the gain is in the info text), so every iteration's file has the same rollouts
            write_recording(path, method, [
                (trim_id(maneuver_id, r.vt_fps, r.h_ft), r.table,
                 r.describe(f"{method} iteration {k} (c_g {record['gain']})")) for r in result["rollouts"]],
                name=f"{method} {maneuver_id} iteration {k}")
            record["recording"] = str(path)
        metrics, _ = evaluate_alone(self.settings, self.model, self.reference, self.maneuver, self.points)
        record = {**record, **metrics, "recording": record.get("recording", ""), "policy": f"{method}_it{k}"}
        saved = save_model(self.model, self._directory(k), {**self.card, "stage": method, "iteration": record,
                                                            "input_hash": key, "parent_weights_sha256": self.parent})
        self.parent = json.loads((saved / "card.json").read_text())["weights_sha256"]
        return record


Step = Callable[[Iterations, int, str], dict[str, Any]]
"""How one iteration is run: ``(iterations, k, key) -> record``; by default :meth:`Iterations.step`."""


def _direct(iterations: Iterations, k: int, key: str) -> dict[str, Any]:
    return iterations.step(k, key)


@dataclass(frozen=True)
class CDaggerInputs:
    """What the stage reads, and where each iteration is persisted as it finishes."""

    bc_models: Path
    """The bc stage's models, one directory per maneuver (``models/bc``)."""
    lake: Path
    """The sweep's Parquet lake (``data/sweep``)."""
    references: Path
    """The folder of references (``data/references``)."""
    data: Path
    """Each iteration's aggregated rollouts: ``<data>/iter=<k>/maneuver=<m>/`` (``data/cdagger``)."""
    models: Path
    """Each iteration's model: ``<models>/<maneuver>/iter_<k>`` (``models/cdagger``)."""
    method: str = "cdagger"
    """``cdagger`` (Algorithm 1) or ``dagger`` (the baseline)."""
    recordings: Path | None = None
    """One Rerun file per iteration and maneuver: ``<recordings>/<maneuver>/iter_<k>.rrd`` (None: none)."""


@dataclass(frozen=True)
class CDaggerOutputs:
    """What the stage writes once every maneuver's iterations are done."""

    models: Path
    """The handed-on model of each maneuver goes to ``<models>/<maneuver>`` (beside its ``iter_<k>``)."""
    metrics: Path
    """The metrics JSON (``metrics/cdagger.json``)."""
    reports: Path | None = None
    """The folder of ``<method>.md`` and the envelope maps (None: no reports)."""


_NOT_METRICS = ("search", "training", "completion_reasons", "envelope", "rollouts")
"""The parts of an iteration's record that stay out of the metrics JSON (the reports and cards hold them)."""


@dataclass(frozen=True)
class CDaggerManeuver:
    """One maneuver's iterations and the one handed on."""

    history: list[dict[str, Any]]
    """Per iteration (0: the BC policy alone) its record: the ``pilot eval`` fields at the reference trim, the
    envelope coverage, the gain, lambda and the aggregate's size."""
    final: dict[str, Any]
    """The record of the iteration handed on (:func:`select_final`)."""
    model: CompositeLSTMPolicy
    """Its policy."""
    card: dict[str, Any]
    """Its model card, with the selection recorded."""

    def metrics(self) -> dict[str, Any]:
        """``bc``, ``it<k>`` and ``final``: each iteration's record without its bulky parts."""
        rows = {f"it{h['iteration']}" if h["iteration"] else "bc": h for h in self.history}
        return {name: {k: v for k, v in h.items() if k not in _NOT_METRICS}
                for name, h in {**rows, "final": self.final}.items()}


@dataclass(frozen=True)
class CDaggerResult:
    """The stage's result: every maneuver's :class:`CDaggerManeuver`."""

    method: str
    """``cdagger`` or ``dagger``."""
    maneuvers: dict[str, CDaggerManeuver]
    """By maneuver id, in the order of ``sweep.maneuvers``."""

    def metrics(self) -> dict[str, Any]:
        """``metrics/cdagger.json`` (or ``dagger.json``)."""
        return {m: r.metrics() for m, r in self.maneuvers.items()}


def run_maneuver(project: ProjectParams, maneuver_id: str, inputs: CDaggerInputs, iterations: int | None = None,
                 run_step: Step = _direct) -> CDaggerManeuver:
    """All iterations for one maneuver (at most ``iterations``, default ``cdagger.iterations``); iterations already
    on disk with the same inputs are reused (resume). ``run_step`` runs each iteration (the flow's Prefect task);
    when it returns without running the step (a cached task), the iteration's files are read (or, if they are
    gone, the iteration runs)."""
    state = Iterations(project, maneuver_id, inputs.bc_models / maneuver_id, inputs.lake, inputs.references,
                       inputs.data, inputs.models, inputs.method, inputs.recordings)
    history = [state.bc_record()]
    config = project.cdagger if iterations is None else dataclasses.replace(project.cdagger, iterations=iterations)
    stopped = ""
    for k in range(1, config.iterations + 1):
        key = state.key(k)
        record = run_step(state, k, key)
        if state.last != k:  # a cached task: the state after iteration k is in its files (or runs again)
            record = state.step(k, key)
        history.append(record)
        if stopped := stop_reason(history, config):
            break
    final = select_final(history)
    model, card = load_model(inputs.models / maneuver_id / f"iter_{final['iteration']}")
    card = {**card, "history_len": len(history), "selected_iteration": final["iteration"],
            "selection": "best grid completion, then lowest PQR-MSE at 750/15,000", "stopped": stopped}
    return CDaggerManeuver(history, final, model, card)


def run(project: ProjectParams, inputs: CDaggerInputs) -> CDaggerResult:
    """:func:`run_maneuver` for every maneuver in turn (the ``cdagger`` flow runs them side by side)."""
    return CDaggerResult(inputs.method, {m: run_maneuver(project, m, inputs) for m in project.sweep.maneuvers})


def write(project: ProjectParams, result: CDaggerResult, outputs: CDaggerOutputs) -> dict[str, Any]:
    """The handed-on model of every maneuver, the metrics and (with ``outputs.reports``) the reports; returns the
    metrics."""
    for m, r in result.maneuvers.items():
        save_model(r.model, outputs.models / m, r.card)
    metrics = result.metrics()
    write_json(metrics, outputs.metrics)
    if outputs.reports is not None:
        write_reports(result.maneuvers, result.method, outputs.reports)
    return metrics


def select_final(history: list[dict[str, Any]]) -> dict[str, Any]:
    """The iteration handed on (to transfer learning): the best completion over the training grid, then the
    lowest PQR-MSE at 750/15,000. Only training trims decide; the held-out trims stay unseen. Algorithm 1's
    stopping rule (e_pqr < epsilon) still decides when the iterations end."""
    return max(history[1:] or history, key=merit)


def write_reports(results: dict[str, CDaggerManeuver], method: str, reports: Path) -> None:
    """Per maneuver, the envelope map of BC beside the selected iteration (``<method>_<maneuver>_envelope.png``)
    and the table of iterations (``<method>.md``), the paper's numbers beside ours."""
    name = "C-DAgger" if method == "cdagger" else "DAgger"
    lines = [f"# {name} on the source, learner alone at 750 ft/s / 15,000 ft (MSE rad²/s²)", "",
             "Grid: completion over the training trims; off-grid: over `evaluate.off_grid_trims` random trims of "
             "the envelope; perturbed: over `evaluate.perturbed_starts` perturbed starts at the demo trim. No "
             "rollout of the last two is ever trained on.", ""]
    for maneuver, result in results.items():
        history, final = result.history, result.final
        plot_envelope_comparison({"BC": history[0]["envelope"], f"{name} it{final['iteration']}": final["envelope"]},
                                 f"{maneuver}: BC vs {name}", reports / f"{method}_{maneuver}_envelope.png")
        lines += [f"## {maneuver}", "", "| policy | P | Q | R | PQR | paper PQR | completed | grid | off-grid |"
                  " perturbed | c_g | Lambda/samples | aggregate |", "|" + "---|" * 13]
        for h in history:
            row = "bc" if h["iteration"] == 0 else f"it{h['iteration']}"
            published = paper.CDAGGER.get(maneuver, {}).get(row, {}).get("pqr_mse") if method == "cdagger" else None
            off, perturbed = h.get("off_grid_completion_rate"), h.get("perturbed_completion_rate")
            lines.append(
                f"| {row} | {h['p_mse']:.4g} | {h['q_mse']:.4g} | {h['r_mse']:.4g} | {h['pqr_mse']:.4g} | "
                f"{published if published is not None else '—'} | {'yes' if h['completed'] else 'no'} | "
                f"{100 * h['completion_rate']:.0f} % | {'—' if off is None else f'{100 * off:.0f} %'} | "
                f"{'—' if perturbed is None else f'{100 * perturbed:.0f} %'} | "
                f"{h.get('gain') if h.get('gain') is not None else '—'} | "
                f"{h.get('lambda_fraction', float('nan')):.2f} | {h.get('aggregate_samples', '—')} |")
        lines += ["", f"Handed on: iteration {final['iteration']} (best grid completion, then lowest PQR-MSE).", ""]
    with atomic_path(reports / f"{method}.md") as tmp:
        tmp.write_text("\n".join(lines))
