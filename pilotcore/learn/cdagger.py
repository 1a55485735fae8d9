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

The baseline, plain DAgger (Ross et al. 2011), runs through the same functions with ``method="dagger"``: no
gain search, and at every step the expert flies with probability ``beta_k = dagger_beta ** (k - 1)`` (the
first iteration all expert), the learner otherwise; the same trims, durations and labelling, so both methods
spend the same expert-label budget up to early terminations (counted in ``aggregate_samples``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft import airframes
from pilotcore.aircraft.airframes import AirframeConfig
from pilotcore.aircraft.factory import Fleet, make_aircraft
from pilotcore.aircraft.interface import Aircraft
from pilotcore.control.ndi import NDIConfig
from pilotcore.data.schema import LABEL_COLUMNS as LABEL_COLUMNS  # the labels' names, as the stage writes them
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ROLLOUT_REFERENCE_RATES, ObsIndex, RolloutIndex
from pilotcore.errors import ConfigError
from pilotcore.evaluate.coverage import coverage_record, fly_sets
from pilotcore.evaluate.rollout import NDIPolicy, RolloutConfig, WindowPolicyController, eval_record, fly_reference
from pilotcore.learn.bc import BCConfig, TorchPolicy, fit, make_windows, split_rollouts
from pilotcore.units import DEG_PER_RAD

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StableSet:
    """X_stable: the states a C-DAgger trajectory must never leave (``params.yaml: cdagger.stable``)."""

    alpha_min_deg: float = -15.0
    """Lowest angle of attack, deg."""
    alpha_max_deg: float = 30.0
    """Highest angle of attack, deg."""
    nz_min_g: float = -4.0
    """Lowest normal load factor, g (the Split-S's inverted push goes negative)."""
    nz_max_g: float = 9.0
    """Highest normal load factor, g."""
    max_p_rps: float = 4.0
    """Largest |roll rate|, rad/s."""
    max_q_rps: float = 2.0
    """Largest |pitch rate|, rad/s."""
    max_r_rps: float = 1.0
    """Largest |yaw rate|, rad/s."""
    min_h_ft: float = 1000.0
    """Lowest altitude, ft."""
    min_vt_fps: float = 250.0
    """Lowest true airspeed, ft/s."""

    def _bounds(self, obs: FloatArray) -> list[tuple[str, FloatArray, npt.NDArray[np.bool_]]]:
        """Per bound: its name, the quantity it bounds per row, and the rows beyond it."""
        alpha = obs[:, ObsIndex.ALPHA_RAD] * DEG_PER_RAD
        nz, h, vt = obs[:, ObsIndex.NZ_G], obs[:, ObsIndex.H_FT], obs[:, ObsIndex.VT_FPS]
        rates = {name: np.abs(obs[:, column]) for name, column in
                 (("max_p_rps", ObsIndex.P_RPS), ("max_q_rps", ObsIndex.Q_RPS), ("max_r_rps", ObsIndex.R_RPS))}
        return [("alpha_min_deg", alpha, alpha < self.alpha_min_deg),
                ("alpha_max_deg", alpha, alpha > self.alpha_max_deg),
                ("nz_min_g", nz, nz < self.nz_min_g), ("nz_max_g", nz, nz > self.nz_max_g),
                *((name, rate, rate > getattr(self, name)) for name, rate in rates.items()),
                ("min_h_ft", h, h < self.min_h_ft), ("min_vt_fps", vt, vt < self.min_vt_fps)]

    def violated(self, obs: FloatArray) -> npt.NDArray[np.bool_]:
        """Per row: outside X_stable (any bound crossed, or a state not finite)."""
        outside = np.asarray(~np.isfinite(obs).all(axis=1))
        for _, _, beyond in self._bounds(obs):
            outside |= beyond
        return outside

    def crossed(self, table: FloatArray) -> list[str]:
        """Which bounds a trajectory (rows in the observation order) crosses, each with its extreme value."""
        out = ["not finite"] if not np.isfinite(table).all() else []
        for name, value, beyond in self._bounds(table):
            if beyond.any():
                extreme = value.min() if name.startswith(("min_", "alpha_min", "nz_min")) else value.max()
                out.append(f"{name} ({extreme:.3g})")
        return out


@dataclass(frozen=True)
class CDaggerConfig:
    """``params.yaml: cdagger``."""

    iterations: int = 2
    """Most iterations per maneuver; they end sooner once an iteration's e_pqr is below ``epsilon_pqr_rps``, or by
    the stop rule (``stop_completion``)."""
    stop_completion: float = 0.0
    """The stop rule: a maneuver's iterations end once the learner alone completes at least this share of the grid
    trims and the iteration gained nothing on the best before it (no higher grid completion, no lower PQR-MSE at
    the demo trim: the order :func:`~pilotcore.stages.cdagger.select_final` hands on by). 0: off, every maneuver
    runs ``iterations``."""
    epsilon_pqr_rps: float = 0.01
    """Stopping threshold on e_pqr, the mean of (dP + dQ + dR) / 3 over the new samples, rad/s: below it the
    learner is not retrained and the iterations end."""
    gain_candidates: tuple[float, ...] = (0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
    """Confidence gains c_g flown side by side each iteration (each > 0); the feasible one with the largest
    Lambda is chosen, the smallest when none is feasible."""
    rate_floor_rps: float = 0.05
    """Floor on |reference rate| in the confidence band ``c_g * max(|ref|, floor)``, rad/s: keeps lambda defined
    where the reference rate is near zero."""
    epochs_per_iteration: int = 20
    """Most retraining epochs per iteration (replaces ``bc.epochs``; BC's early stopping still applies)."""
    learning_rate: float = 5e-4
    """Fine-tuning rate of the warm-started learner (lower than BC's: the BC rate undid the warm start)."""
    stable: StableSet = field(default_factory=StableSet)
    """X_stable (``cdagger.stable``): a candidate gain whose trajectories leave it is not feasible."""
    dagger_beta: float = 0.5
    """Plain DAgger's schedule: the expert flies with probability ``dagger_beta ** (k - 1)`` in iteration k."""
    max_train_windows: int = 0
    """Retraining uses at most this many windows of the aggregate, drawn afresh (seeded) each iteration, so an
    iteration's cost stays flat as the data grow; 0: all of them."""
    seed: int = 0
    """Seeds plain DAgger's expert/learner draws and the draw of ``max_train_windows`` (offset by the iteration)."""

    def validate(self, where: str) -> None:
        if not 0.0 < self.dagger_beta < 1.0:
            raise ConfigError(f"{where}.dagger_beta: must be in (0, 1), got {self.dagger_beta!r}")
        if not 0.0 <= self.stop_completion <= 1.0:
            raise ConfigError(f"{where}.stop_completion: must be in [0, 1] (0: off), got {self.stop_completion!r}")


METHODS = ("cdagger", "dagger")


@dataclass(frozen=True)
class Settings:
    """What the iterations read of the project: the configs they use and the aircraft they fly."""

    cdagger: CDaggerConfig
    """The iterations' own settings (``params.yaml: cdagger``)."""
    bc: BCConfig
    """The retraining's settings (epochs and learning rate replaced by ``cdagger``'s)."""
    ndi: NDIConfig
    """The expert's gains (``params.yaml: ndi``)."""
    evaluate: RolloutConfig
    """Sampling period and termination of every rollout flown (``params.yaml: evaluate``)."""
    fleet: Fleet
    """The source aircraft flies every iteration."""
    airframes: AirframeConfig = field(default_factory=AirframeConfig)
    """The airframes the data-collection rollouts draw per trim and iteration (``params.yaml: airframes``); the
    learner's own evaluation flies the source itself."""


def switching(omega: FloatArray, omega_ref: FloatArray, gain: FloatArray, floor: float) -> FloatArray:
    """lambda per aircraft: 1 when every axis tracks within ``gain * max(|ref|, floor)``, else 0."""
    band = gain[:, None] * np.maximum(np.abs(omega_ref), floor)
    return np.asarray(np.all(np.abs(omega - omega_ref) < band, axis=1), dtype=np.float64)


class MixedController:
    """``lambda pi* + (1 - lambda) pi_NDI`` for a batch whose rows may have different gains.

    ``expert_probability`` None: lambda from the confidence rule (C-DAgger); a number beta: lambda = 0 with
    probability beta at each step, drawn from ``seed`` (plain DAgger).

    The rows of one gain are one candidate. A candidate is infeasible from the moment one of its rows leaves
    X_stable or its flight ends early, and then nothing it flies can be chosen: :meth:`given_up` names its rows,
    and the rollout ends them there. The most cautious gain's rows always fly to the end, since its rollouts are
    the iteration's data when no candidate is feasible (:func:`choose_gain`)."""

    give_up_reason = "given up: its gain left X_stable or ended early on some trim"

    def __init__(self, learner: Any, ndi_config: Any, gains: FloatArray, config: CDaggerConfig,
                 period_s: float, expert_probability: float | None = None, seed: int = 0,
                 give_up: bool = True) -> None:
        self.learner = WindowPolicyController(learner, period_s)
        self.give_up = give_up
        self.expert = NDIPolicy(ndi_config)
        self.gains, self.config = gains, config
        self.candidate = np.unique(gains, return_inverse=True)[1].reshape(-1)
        self.kept = self.candidate[int(np.argmin(gains))] if len(gains) else 0
        self.expert_probability, self.seed = expert_probability, seed
        self.rng = np.random.default_rng(seed)
        self.label_log: list[FloatArray] = []
        self.violated = np.zeros(0, dtype=bool)
        self.ended = np.zeros(0, dtype=bool)

    def reset(self, aircraft: Aircraft) -> None:
        self.learner.reset(aircraft)
        self.expert.reset(aircraft)
        self.violated = np.zeros(aircraft.n, dtype=bool)
        self.ended = np.zeros(aircraft.n, dtype=bool)
        self.rng = np.random.default_rng(self.seed)
        self.label_log = []

    def retire(self, ended: npt.NDArray[np.bool_]) -> None:
        self.ended = ended.copy()
        self.learner.retire(ended)

    def given_up(self) -> npt.NDArray[np.bool_]:
        """The rows of every infeasible candidate but the most cautious gain's (none without ``give_up``)."""
        if not self.give_up:
            return np.zeros(len(self.candidate), dtype=bool)
        infeasible = np.zeros(int(self.candidate.max()) + 1 if len(self.candidate) else 0, dtype=bool)
        np.logical_or.at(infeasible, self.candidate, self.violated | self.ended)
        return np.asarray(infeasible[self.candidate] & (self.candidate != self.kept))

    def __call__(self, aircraft: Aircraft, omega_ref: FloatArray, omega_dot_ref: FloatArray,
                 throttle_ref: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        learner, _ = self.learner(aircraft, omega_ref, omega_dot_ref, throttle_ref, dt_s)
        expert, _ = self.expert(aircraft, omega_ref, omega_dot_ref, throttle_ref, dt_s)
        obs = aircraft.observation()
        if self.expert_probability is None:
            lam = switching(obs[:, [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]], omega_ref, self.gains,
                            self.config.rate_floor_rps)
        else:
            lam = (self.rng.random(aircraft.n) >= self.expert_probability).astype(np.float64)
        self.violated |= self.config.stable.violated(obs)
        self.label_log.append(expert.copy())
        return lam[:, None] * learner + (1.0 - lam[:, None]) * expert, lam


def merit(record: dict[str, Any]) -> tuple[float, float]:
    """What makes one iteration better than another: grid completion first, then the lower PQR-MSE at the demo
    trim."""
    return record["completion_rate"], -record["pqr_mse"]


def stop_reason(history: list[dict[str, Any]], config: CDaggerConfig) -> str:
    """Why a maneuver's iterations end after the last record of ``history`` (the BC policy's first), or ''."""
    last = history[-1]
    if last.get("converged"):
        return f"e_pqr {last['e_pqr_rps']:.3g} rad/s below epsilon_pqr_rps {config.epsilon_pqr_rps:g}"
    earlier = history[1:-1]
    if config.stop_completion > 0.0 and earlier and last["completion_rate"] >= config.stop_completion:
        best = max(earlier, key=merit)
        if merit(last) <= merit(best):
            return (f"stop rule: grid completion {last['completion_rate']:.0%} >= {config.stop_completion:.0%} and "
                    f"no gain on iteration {best['iteration']}")
    if last["iteration"] >= config.iterations:
        return f"cap: {config.iterations} iterations"
    return ""


def e_pqr(tables: list[FloatArray]) -> float:
    """The paper's e_pqr: mean over rollouts and samples of (dP + dQ + dR) / 3 (rad/s)."""
    errors = [np.abs(t[:, [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]] - t[:, ROLLOUT_REFERENCE_RATES]).mean()
              for t in tables if len(t)]
    return float(np.mean(errors)) if errors else float("inf")


COMMAND_SCALE = np.array([1.0, 25.0, 21.5, 30.0])
"""Normalised command -> the control columns' units (throttle, deg), the same for source and target."""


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


def fly_candidates(settings: Settings, learner: Any, reference: FloatArray, maneuver: Any,
                   points: list[tuple[float, float]], gains: tuple[float, ...],
                   expert_probability: float | None = None, seed: int = 0, give_up: bool = True,
                   iteration: int = 0) -> dict[str, Any]:
    """Every gain from every trim in one batch; per gain: Lambda, feasibility, rollouts and labelled tables.
    With ``expert_probability`` (plain DAgger) the gains are ignored but for the batch layout: pass one.

    An infeasible gain's rollouts end where it became infeasible (``give_up``; :class:`MixedController`), so its
    Lambda counts only what it flew until then; every feasible gain and the most cautious one fly as they would
    alone, bit for bit, and so the choice and the data are those of a search that flies every gain to the end.

    With ``settings.airframes.randomise`` each trim flies an airframe drawn for it and ``iteration``, the same for
    every gain (and for C-DAgger and DAgger alike), known to the expert that labels it."""

    config: CDaggerConfig = settings.cdagger
    n = len(points)
    per_row_gain = np.repeat(np.array(gains), n)
    aircraft = make_aircraft("source", settings.fleet)
    drawn = airframes.draw(settings.airframes, settings.fleet.source.as_vector(),
                           [airframe_key(maneuver.id, iteration, p) for p in points])
    aircraft.reset_to([p[0] for p in points] * len(gains), [p[1] for p in points] * len(gains),
                      params=None if drawn is None else np.tile(drawn, (len(gains), 1)))
    mixed = MixedController(learner, settings.ndi, per_row_gain, config, settings.evaluate.sample_dt_s,
                            expert_probability, seed, give_up)
    ids = [f"{maneuver.id}-vt{p[0]:g}-h{p[1]:g}-cg{g:g}" for g in gains for p in points]
    rollouts = fly_reference(aircraft, mixed, reference, maneuver, settings.evaluate, ids)
    every = max(1, round(settings.evaluate.sample_dt_s / aircraft.dt_s))
    result = []
    for c, gain in enumerate(gains):
        chunk = rollouts[c * n : (c + 1) * n]
        lam = float(sum(r.table[:, RolloutIndex.LAMBDA].sum() for r in chunk))
        ok = not mixed.violated[c * n : (c + 1) * n].any() and not any(r.terminated_reason for r in chunk)
        given_up = any(r.terminated_reason.startswith(MixedController.give_up_reason) for r in chunk)
        result.append({"gain": gain, "lambda_sum": lam, "feasible": ok, "given_up": given_up, "rollouts": chunk,
                       "tables": labelled_tables(chunk, mixed.label_log, every, c * n)})
    return {"candidates": result}


def airframe_key(maneuver_id: str, iteration: int, point: tuple[float, float]) -> str:
    """The key of the airframe an iteration's rollouts fly from ``point`` (``params.yaml: airframes``)."""
    return f"iterations/{maneuver_id}/it{iteration}/{point[0]:g}/{point[1]:g}"


def expert_outside_stable(settings: Settings, reference: FloatArray, maneuver: Any,
                          points: list[tuple[float, float]]) -> list[str]:
    """Where the NDI expert itself leaves X_stable flying ``reference`` from ``points``: at such a trim no gain
    can be feasible, and C-DAgger would fall back to the most cautious gain at every iteration."""
    aircraft = make_aircraft("source", settings.fleet)
    aircraft.reset_to([p[0] for p in points], [p[1] for p in points])
    runs = fly_reference(aircraft, NDIPolicy(settings.ndi), reference, maneuver, settings.evaluate,
                         [f"{p[0]:g}/{p[1]:g}" for p in points])
    return [f"{r.rollout_id}: {', '.join(crossed)}" for r in runs
            if (crossed := settings.cdagger.stable.crossed(r.table[:, :N_OBSERVATION_COLUMNS]))]


def evaluate_alone(settings: Settings, model: Any, reference: FloatArray, maneuver: Any,
                   points: list[tuple[float, float]]) -> tuple[dict[str, Any], list[Any]]:
    """The learner alone at 750/15,000 (first point), over ``points`` (the grid), the off-grid trims and the
    perturbed starts (:mod:`pilotcore.evaluate.coverage`): the paper's table, the summary per set, and per trim
    (vt, h, PQR-MSE, completed, off-grid) for the envelope map."""
    sets = fly_sets(make_aircraft("source", settings.fleet),
                    WindowPolicyController(TorchPolicy(model), settings.evaluate.sample_dt_s),
                    reference, maneuver, settings.evaluate, points, points[0])
    record = {**eval_record(sets["grid"][0], maneuver.id, "source", "cdagger", ""), **coverage_record(sets),
              "envelope": [[r.vt_fps, r.h_ft, r.metrics["pqr_mse"], r.completed, name == "off_grid"]
                           for name in ("grid", "off_grid") for r in sets[name]]}
    return record, [r for runs in sets.values() for r in runs]


def run_iteration(settings: Settings, maneuver: Any, model: Any, reference: FloatArray, data: dict[str, FloatArray],
                  k: int, points: list[tuple[float, float]], method: str = "cdagger") -> dict[str, Any]:
    """One pass of Algorithm 1 (or of plain DAgger): data collection, aggregation, e_pqr, retraining (in place
    on ``model``/``data``)."""
    import dataclasses


    config: CDaggerConfig = settings.cdagger
    if method == "cdagger":
        search = fly_candidates(settings, TorchPolicy(model), reference, maneuver, points, config.gain_candidates,
                                iteration=k)
        candidates = search["candidates"]
        best = choose_gain(config.gain_candidates, np.array([c["lambda_sum"] for c in candidates]),
                           np.array([c["feasible"] for c in candidates]))
    else:
        beta = config.dagger_beta ** (k - 1)
        candidates = fly_candidates(settings, TorchPolicy(model), reference, maneuver, points, (1.0,),
                                    expert_probability=beta, seed=config.seed + k, iteration=k)["candidates"]
        candidates[0]["gain"], best = None, 0
    chosen = candidates[best]
    new = {f"{r.rollout_id}-it{k}": t for r, t in zip(chosen["rollouts"], chosen["tables"], strict=True) if len(t)}
    data.update(new)
    error = e_pqr(list(new.values()))
    record: dict[str, Any] = {
        "iteration": k, "method": method, "gain": chosen["gain"], "lambda_sum": chosen["lambda_sum"],
        "lambda_fraction": chosen["lambda_sum"] / max(1, sum(len(t) for t in new.values())),
        "e_pqr_rps": error, "new_samples": int(sum(len(t) for t in new.values())),
        "aggregate_samples": int(sum(len(t) for t in data.values())),
        "search": [{"gain": c["gain"], "lambda_sum": c["lambda_sum"], "feasible": c["feasible"],
                    "given_up": c["given_up"]} for c in candidates],
        "converged": error < config.epsilon_pqr_rps,
    }
    if method == "dagger":
        record["expert_probability"] = config.dagger_beta ** (k - 1)
    if not record["converged"]:
        split = split_rollouts(list(data), settings.bc.seed)
        window = model.arch.window
        train = make_windows(data, split["train"], window)
        validation = make_windows(data, split["validation"], window)
        if 0 < config.max_train_windows < len(train.inputs):
            keep = np.sort(np.random.default_rng(config.seed + k).choice(len(train.inputs), config.max_train_windows,
                                                                          replace=False))
            train = type(train)(train.inputs[keep], train.targets[keep], [train.rollouts[i] for i in keep])
            validation_keep = np.sort(np.random.default_rng(config.seed + 1000 + k).choice(
                len(validation.inputs), min(len(validation.inputs), config.max_train_windows // 3), replace=False))
            validation = type(validation)(validation.inputs[validation_keep], validation.targets[validation_keep],
                                          [validation.rollouts[i] for i in validation_keep])
            record["train_windows_used"] = len(keep)
        bc_config = dataclasses.replace(settings.bc, epochs=config.epochs_per_iteration,
                                        learning_rate=config.learning_rate)
        record["training"] = fit(model, train, validation, bc_config, label=f"{method} {maneuver.id} it{k}")
    return {"record": record, "new": new, "rollouts": chosen["rollouts"]}


