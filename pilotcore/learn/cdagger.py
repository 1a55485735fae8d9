"""Confidence-DAgger (the paper's Algorithm 1) on the source, batched.

Each iteration: choose the confidence gain ``c_g`` that maximises Lambda = sum of lambda over the rollouts
while every trajectory stays inside X_stable, by flying all candidate gains and all trims at once; the
rollouts of the chosen gain are the iteration's data. At every 10 ms step the learner's command (held over
its 50 ms period) and the NDI expert's are mixed, ``u = lambda pi* + (1 - lambda) pi_NDI``, with

    lambda = 1  iff  |P_d - P| < c_g max(|P_d|, floor)  (and the same for Q and R)

(the floor keeps lambda defined where the reference rate is near zero; ``params.yaml: cdagger.rate_floor_rps``).
Every visited sample is labelled with the expert's command and aggregated with its lambda; the learner is
retrained on the aggregate (warm start) unless ``e_pqr`` (the paper's mean of (dP + dQ + dR) / 3) is already
below ``epsilon_pqr``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from pilotcore.aircraft.interface import Aircraft
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.evaluate.rollout import NDIPolicy, WindowPolicyController
from pilotcore.units import DEG_PER_RAD

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StableSet:
    """X_stable: the states a C-DAgger trajectory must never leave (``params.yaml: cdagger.stable``)."""

    alpha_min_deg: float = -15.0
    alpha_max_deg: float = 30.0
    nz_min_g: float = -4.0
    nz_max_g: float = 9.0
    max_p_rps: float = 4.0
    max_q_rps: float = 2.0
    max_r_rps: float = 1.0
    min_h_ft: float = 1000.0
    min_vt_fps: float = 250.0

    def violated(self, obs: FloatArray) -> npt.NDArray[np.bool_]:
        alpha = obs[:, ObsIndex.ALPHA_RAD] * DEG_PER_RAD
        return np.asarray((alpha < self.alpha_min_deg) | (alpha > self.alpha_max_deg)
                | (obs[:, ObsIndex.NZ_G] < self.nz_min_g) | (obs[:, ObsIndex.NZ_G] > self.nz_max_g)
                | (np.abs(obs[:, ObsIndex.P_RPS]) > self.max_p_rps) | (np.abs(obs[:, ObsIndex.Q_RPS]) > self.max_q_rps)
                | (np.abs(obs[:, ObsIndex.R_RPS]) > self.max_r_rps) | (obs[:, ObsIndex.H_FT] < self.min_h_ft)
                | (obs[:, ObsIndex.VT_FPS] < self.min_vt_fps) | ~np.isfinite(obs).all(axis=1))


@dataclass(frozen=True)
class CDaggerConfig:
    """``params.yaml: cdagger``."""

    iterations: int = 2
    epsilon_pqr_rps: float = 0.01
    gain_candidates: tuple[float, ...] = (0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
    rate_floor_rps: float = 0.05
    epochs_per_iteration: int = 20
    learning_rate: float = 5e-4
    """Fine-tuning rate of the warm-started learner (lower than BC's: the BC rate undid the warm start)."""
    stable: StableSet = field(default_factory=StableSet)
    dagger_beta: float = 0.5
    """Plain DAgger's fixed mixing probability (the baseline at an equal label budget)."""


def switching(omega: FloatArray, omega_ref: FloatArray, gain: FloatArray, floor: float) -> FloatArray:
    """lambda per aircraft: 1 when every axis tracks within ``gain * max(|ref|, floor)``, else 0."""
    band = gain[:, None] * np.maximum(np.abs(omega_ref), floor)
    return np.asarray(np.all(np.abs(omega - omega_ref) < band, axis=1), dtype=np.float64)


class MixedController:
    """``lambda pi* + (1 - lambda) pi_NDI`` for a batch whose rows may have different gains."""

    def __init__(self, learner: Any, ndi_config: Any, gains: FloatArray, config: CDaggerConfig,
                 period_s: float) -> None:
        self.learner = WindowPolicyController(learner, period_s)
        self.expert = NDIPolicy(ndi_config)
        self.gains, self.config = gains, config
        self.label_log: list[FloatArray] = []
        self.violated = np.zeros(0, dtype=bool)

    def reset(self, aircraft: Aircraft) -> None:
        self.learner.reset(aircraft)
        self.expert.reset(aircraft)
        self.violated = np.zeros(aircraft.n, dtype=bool)
        self.label_log = []

    def __call__(self, aircraft: Aircraft, omega_ref: FloatArray, omega_dot_ref: FloatArray,
                 throttle_ref: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        learner, _ = self.learner(aircraft, omega_ref, omega_dot_ref, throttle_ref, dt_s)
        expert, _ = self.expert(aircraft, omega_ref, omega_dot_ref, throttle_ref, dt_s)
        obs = aircraft.observation()
        lam = switching(obs[:, [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]], omega_ref, self.gains,
                        self.config.rate_floor_rps)
        self.violated |= self.config.stable.violated(obs)
        self.label_log.append(expert.copy())
        return lam[:, None] * learner + (1.0 - lam[:, None]) * expert, lam


def e_pqr(tables: list[FloatArray]) -> float:
    """The paper's e_pqr: mean over rollouts and samples of (dP + dQ + dR) / 3 (rad/s)."""
    errors = [np.abs(t[:, [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]]
                     - t[:, N_OBSERVATION_COLUMNS : N_OBSERVATION_COLUMNS + 3]).mean() for t in tables if len(t)]
    return float(np.mean(errors)) if errors else float("inf")


COMMAND_SCALE = np.array([1.0, 25.0, 21.5, 30.0])
"""Normalised command -> the control columns' units (throttle, deg), the same for source and target."""


LABEL_COLUMNS = ("label_throttle", "label_elevator_deg", "label_aileron_deg", "label_rudder_deg")


def labelled_tables(rollouts: list[Any], label_log: list[FloatArray], every: int, first: int) -> list[FloatArray]:
    """Rollout tables (the applied, mixed commands in the control columns, as flown) with the expert's labels
    appended in :data:`LABEL_COLUMNS`: the learner's inputs are what happened, its targets what the expert
    would have done."""
    out = []
    for i, rollout in enumerate(rollouts):
        steps = np.arange(len(rollout.table)) * every
        labels = np.array([label_log[k][first + i] for k in steps]).reshape(-1, 4)
        out.append(np.hstack([rollout.table, labels * COMMAND_SCALE]))
    return out


def choose_gain(candidates: tuple[float, ...], lam_sums: FloatArray, feasible: npt.NDArray[np.bool_]) -> int:
    """Index of the gain with the largest Lambda among the feasible; the most cautious if none is."""
    if not feasible.any():
        return int(np.argmin(candidates))
    return int(np.argmax(np.where(feasible, lam_sums, -np.inf)))


def fly_candidates(project: Any, learner: Any, reference: FloatArray, maneuver: Any,
                   points: list[tuple[float, float]], gains: tuple[float, ...]) -> dict[str, Any]:
    """Every gain from every trim in one batch; per gain: Lambda, feasibility, rollouts and labelled tables."""
    from pilotcore.aircraft.factory import make_aircraft
    from pilotcore.evaluate.rollout import fly_reference

    config: CDaggerConfig = project.cdagger
    n = len(points)
    per_row_gain = np.repeat(np.array(gains), n)
    aircraft = make_aircraft("source", project)
    aircraft.reset_to([p[0] for p in points] * len(gains), [p[1] for p in points] * len(gains))
    mixed = MixedController(learner, project.ndi, per_row_gain, config, project.evaluate.sample_dt_s)
    ids = [f"{maneuver.id}-vt{p[0]:g}-h{p[1]:g}-cg{g:g}" for g in gains for p in points]
    rollouts = fly_reference(aircraft, mixed, reference, maneuver, project.evaluate, ids)
    every = max(1, round(project.evaluate.sample_dt_s / aircraft.dt_s))
    result = []
    for c, gain in enumerate(gains):
        chunk = rollouts[c * n : (c + 1) * n]
        lam = float(sum(r.table[:, -1].sum() for r in chunk))
        ok = not mixed.violated[c * n : (c + 1) * n].any() and not any(r.terminated_reason for r in chunk)
        result.append({"gain": gain, "lambda_sum": lam, "feasible": ok, "rollouts": chunk,
                       "tables": labelled_tables(chunk, mixed.label_log, every, c * n)})
    return {"candidates": result}


def _code_hash() -> str:
    """The learning and evaluation code an iteration runs: a change to it invalidates resumable iterations."""
    import hashlib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for name in ("learn/cdagger.py", "learn/bc.py", "learn/policy.py", "evaluate/rollout.py", "control/ndi.py"):
        digest.update((root / name).read_bytes())
    return digest.hexdigest()[:16]


def _input_hash(*parts: Any) -> str:
    import hashlib
    import json

    payload = json.dumps([_code_hash(), *parts], sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def evaluate_alone(project: Any, model: Any, reference: FloatArray, maneuver: Any,
                   points: list[tuple[float, float]]) -> tuple[dict[str, Any], list[Any]]:
    """The learner alone at 750/15,000 (first point) and over ``points``: the paper's table and the envelope."""
    from pilotcore.aircraft.factory import make_aircraft
    from pilotcore.evaluate.rollout import envelope_summary, eval_record, evaluate_points
    from pilotcore.learn.bc import TorchPolicy

    runs = evaluate_points(make_aircraft("source", project),
                           WindowPolicyController(TorchPolicy(model), project.evaluate.sample_dt_s),
                           reference, maneuver, project.evaluate, points)
    return {**eval_record(runs[0], maneuver.id, "source", "cdagger", ""), **envelope_summary(runs)}, runs


def run_iteration(project: Any, maneuver: Any, model: Any, reference: FloatArray, data: dict[str, FloatArray],
                  k: int, points: list[tuple[float, float]]) -> dict[str, Any]:
    """One pass of Algorithm 1: gain search, aggregation, e_pqr, retraining (in place on ``model``/``data``)."""
    import dataclasses

    from pilotcore.learn.bc import TorchPolicy, fit, make_windows, split_rollouts

    config: CDaggerConfig = project.cdagger
    search = fly_candidates(project, TorchPolicy(model), reference, maneuver, points, config.gain_candidates)
    candidates = search["candidates"]
    best = choose_gain(config.gain_candidates, np.array([c["lambda_sum"] for c in candidates]),
                       np.array([c["feasible"] for c in candidates]))
    chosen = candidates[best]
    new = {f"{r.rollout_id}-it{k}": t for r, t in zip(chosen["rollouts"], chosen["tables"], strict=True) if len(t)}
    data.update(new)
    error = e_pqr(list(new.values()))
    record: dict[str, Any] = {
        "iteration": k, "gain": chosen["gain"], "lambda_sum": chosen["lambda_sum"],
        "lambda_fraction": chosen["lambda_sum"] / max(1, sum(len(t) for t in new.values())),
        "e_pqr_rps": error, "new_samples": int(sum(len(t) for t in new.values())),
        "aggregate_samples": int(sum(len(t) for t in data.values())),
        "search": [{"gain": c["gain"], "lambda_sum": c["lambda_sum"], "feasible": c["feasible"]} for c in candidates],
        "converged": error < config.epsilon_pqr_rps,
    }
    if not record["converged"]:
        split = split_rollouts(list(data), project.bc.seed)
        window = model.arch.window
        train = make_windows(data, split["train"], window)
        validation = make_windows(data, split["validation"], window)
        bc_config = dataclasses.replace(project.bc, epochs=config.epochs_per_iteration,
                                        learning_rate=config.learning_rate)
        record["training"] = fit(model, train, validation, bc_config, label=f"cdagger {maneuver.id} it{k}")
    return {"record": record, "new": new}


def run_maneuver(project: Any, maneuver_id: str, bc_model: Any, lake: Any, references: Any, out_data: Any,
                 out_models: Any, iterations: int | None = None) -> dict[str, Any]:
    """All iterations for one maneuver; iterations already on disk with the same inputs are reused (resume)."""
    import json
    from pathlib import Path

    from pilotcore import maneuvers
    from pilotcore.data.demos import demo_table
    from pilotcore.data.io import write_parquet
    from pilotcore.learn.bc import load_rollouts
    from pilotcore.learn.policy import load_model, save_model
    from pilotcore.learn.sweep import load_reference, reference_path

    maneuver = maneuvers.get(maneuver_id)
    model, card = load_model(Path(bc_model))
    reference = load_reference(reference_path(Path(references), project, maneuver_id))
    data = load_rollouts(Path(lake), maneuver_id)
    grid = list(project.sweep.grid.points())
    points = [(750.0, 15000.0), *[p for p in grid if p != (750.0, 15000.0)]]
    bc_metrics, _ = evaluate_alone(project, model, reference, maneuver, points)
    history: list[dict[str, Any]] = [{"iteration": 0, **bc_metrics, "policy": "bc"}]
    parent = card["weights_sha256"]
    for k in range(1, (iterations or project.cdagger.iterations) + 1):
        directory = Path(out_models) / maneuver_id / f"iter_{k}"
        key = _input_hash(parent, card.get("data_hash"), project.cdagger, project.ndi, project.evaluate,
                          project.bc, k, sorted(data))
        saved = directory / "card.json"
        if saved.exists() and json.loads(saved.read_text()).get("input_hash") == key:
            model, it_card = load_model(directory)  # resume: this iteration already ran with these inputs
            new_tables = {}
            for path in sorted((Path(out_data) / f"iter={k}" / f"maneuver={maneuver_id}").glob("*.parquet")):
                table = pq.read_table(path)
                new_tables[path.stem] = np.column_stack([table.column(c).to_numpy() for c in table.column_names
                                                         if c != "rollout_id"])
            data.update(new_tables)
            record = it_card["iteration"]
        else:
            result = run_iteration(project, maneuver, model, reference, data, k, points)
            record = result["record"]
            for rollout_id, table in result["new"].items():
                columns = demo_table(table[:, :N_OBSERVATION_COLUMNS], rollout_id)
                extra = ("p_ref_rps", "q_ref_rps", "r_ref_rps", "lambda", *LABEL_COLUMNS)
                for j, name in enumerate(extra):
                    columns = columns.append_column(name, pa.array(table[:, N_OBSERVATION_COLUMNS + j]))
                columns = columns.select([*columns.column_names[:18], *extra, "rollout_id"])
                part = Path(out_data) / f"iter={k}" / f"maneuver={maneuver_id}" / f"{rollout_id}.parquet"
                write_parquet(columns, part, {"maneuver": maneuver_id, "iteration": k, "producer": "cdagger",
                                              "labels": "expert (NDI) commands in the label_* columns",
                                              "gain": record["gain"]})
            metrics, _ = evaluate_alone(project, model, reference, maneuver, points)
            record = {**record, **metrics, "policy": f"cdagger_it{k}"}
            save_model(model, directory, {**card, "stage": "cdagger", "iteration": record, "input_hash": key,
                                          "parent_weights_sha256": parent})
        history.append(record)
        parent = json.loads(saved.read_text())["weights_sha256"]
        if record.get("converged"):
            break
    final = Path(out_models) / maneuver_id
    save_model(model, final, {**card, "stage": "cdagger", "iteration": history[-1], "history_len": len(history)})
    return {"history": history}
