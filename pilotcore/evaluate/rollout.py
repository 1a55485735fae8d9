"""Closed-loop rollouts against a P, Q, R reference, batched, and the paper's tracking metrics.

A controller flies N aircraft from their trims along one reference (a demonstration's P, Q, R and throttle on
the control grid). Each aircraft is terminated, with its reason, when any P/Q/R deviation exceeds the limit
or it departs; its samples up to then are kept. Metrics are the paper's: P-, Q-, R-MSE in rad^2/s^2 over the
flown samples and PQR-MSE, their mean (the paper's table: Split-S BC 0.2402, 0.1555, 0.0663 -> 0.1540).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft.envelope import departed, departure_reason
from pilotcore.aircraft.interface import Aircraft
from pilotcore.control.ndi import NDIController
from pilotcore.data.schema import (
    N_OBSERVATION_COLUMNS,
    N_ROLLOUT_COLUMNS,
    REFERENCE_COLUMNS,
    REFERENCE_RATE_DERIVATIVES,
    REFERENCE_RATES,
    ROLLOUT_REFERENCE_RATES,
    ObsIndex,
    ReferenceIndex,
)
from pilotcore.maneuvers import MARGINS, Assessment, Maneuver, assess, margins

FloatArray = npt.NDArray[np.float64]
ROLLOUT_EXTRA_COLUMNS: tuple[str, ...] = REFERENCE_COLUMNS
"""The columns a rollout table adds after the observation columns (:class:`~pilotcore.data.schema.RolloutIndex`)."""
_RATE_COLUMNS = [ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS]


@dataclass(frozen=True)
class RolloutConfig:
    """``params.yaml: evaluate``: sampling of recorded rollouts and the termination threshold."""

    sample_dt_s: float = 0.05
    """Period of the recorded rollout rows (and of the learned policies' control), s."""
    pqr_deviation_limit_rps: float = 1.0
    """A rollout is terminated when |P - P_ref|, |Q - Q_ref| or |R - R_ref| exceeds this, rad/s."""
    envelope_vt_fps: tuple[float, float] = (600.0, 900.0)
    """Airspeed range (low, high) of the envelope a pilot model is judged over (the paper's), ft/s."""
    envelope_h_ft: tuple[float, float] = (10000.0, 20000.0)
    """Altitude range (low, high) of that envelope, ft: off-grid trims are drawn inside it."""
    off_grid_trims: int = 8
    """Seeded random trims inside the envelope, flown beside the grid by every evaluation; none is trained on."""
    perturbed_starts: int = 8
    """Starts at the demo trim with a seeded random perturbation of alpha, bank and the body rates (source only)."""
    seed: int = 2027
    """Seeds the off-grid trims and the perturbations: fixed, so every stage and every training seed is judged
    from the same starts."""


class Controller(Protocol):
    """What :func:`fly_reference` flies with. It may also have ``retire(ended)``, told after every step which rows'
    flights are over (it need not compute their commands any more), and ``given_up()``, the rows whose flight it no
    longer needs (they end there, with ``give_up_reason``)."""

    def reset(self, aircraft: Aircraft) -> None: ...

    def __call__(self, aircraft: Aircraft, omega_ref: FloatArray, omega_dot_ref: FloatArray,
                 throttle_ref: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Normalised commands (N, 4) and lambda (N,): 1 where the learner flew, 0 where the expert did."""
        ...


@dataclass(frozen=True)
class Rollout:
    """One aircraft's flight along a reference: its table, how it ended and the paper's metrics."""

    rollout_id: str
    """Names the rollout (maneuver and trim) in files and reports."""
    vt_fps: float
    """Airspeed of the trim it started from, ft/s."""
    h_ft: float
    """Altitude of the trim it started from, ft."""
    table: FloatArray
    """(K, 22): the 18 observation columns, then p_ref, q_ref, r_ref, lambda
    (:class:`~pilotcore.data.schema.RolloutIndex`)."""
    terminated_reason: str
    """Why and when it was terminated (a departure or a P/Q/R deviation); empty when it flew to the end."""
    completed: bool
    """It was not terminated and its flight meets the maneuver's criterion."""
    completion_reasons: tuple[str, ...]
    """The criterion's failed tests (``no samples`` when nothing was recorded); empty when they all passed."""
    metrics: dict[str, float] = field(default_factory=dict)
    """:func:`tracking_metrics` of the table: P-, Q-, R- and PQR-MSE, rad^2/s^2."""
    assessment: Assessment | None = None
    """The criterion's quantities (heading change, exit bank, ...) of what was flown, also when it failed."""
    margins: dict[str, float] = field(default_factory=dict)
    """:func:`pilotcore.maneuvers.margins` of the flight: how far inside each test it ended."""

    @property
    def duration_s(self) -> float:
        return float(self.table[-1, ObsIndex.T_S] - self.table[0, ObsIndex.T_S]) if len(self.table) else 0.0

    def describe(self, who: str) -> str:
        """One line for a reviewer: who flew, the trim, the outcome and its reasons, the PQR-MSE."""
        why = self.terminated_reason or "; ".join(self.completion_reasons)
        outcome = "completed" if self.completed else f"not completed: {why}"
        mse = self.metrics.get("pqr_mse")
        tracking = f", PQR-MSE {mse:.3g} rad^2/s^2" if mse is not None else ""
        return f"{who}, trim {self.vt_fps:g} ft/s {self.h_ft:g} ft, {self.duration_s:.1f} s: {outcome}{tracking}"


def tracking_metrics(table: FloatArray) -> dict[str, float]:
    """P-, Q-, R- and PQR-MSE (rad^2/s^2) of a rollout table."""
    if not len(table):
        return {"p_mse": float("nan"), "q_mse": float("nan"), "r_mse": float("nan"), "pqr_mse": float("nan")}
    error = table[:, _RATE_COLUMNS] - table[:, ROLLOUT_REFERENCE_RATES]
    mse = np.mean(error**2, axis=0)
    return {"p_mse": float(mse[0]), "q_mse": float(mse[1]), "r_mse": float(mse[2]), "pqr_mse": float(mse.mean())}


def on_step(reference: FloatArray, dt_s: float) -> FloatArray:
    """``reference`` (rows: t, P, Q, R, throttle, P_dot, Q_dot, R_dot) linearly resampled to the aircraft's step
    ``dt_s`` (JSBSim steps at 1/120 s, the references are on the source's 0.01 s); unchanged when they agree."""
    t = reference[:, ReferenceIndex.T_S]
    if len(t) < 2 or abs((t[-1] - t[0]) / (len(t) - 1) - dt_s) < 1e-9:
        return reference
    times = t[0] + np.arange(int(np.floor((t[-1] - t[0]) / dt_s + 1e-9)) + 1) * dt_s
    return np.column_stack([times, *[np.interp(times, t, reference[:, j]) for j in range(1, reference.shape[1])]])


def fly_reference(aircraft: Aircraft, controller: Controller, reference: FloatArray, maneuver: Maneuver,
                  config: RolloutConfig, rollout_ids: list[str]) -> list[Rollout]:
    """Fly every (already reset) aircraft of the batch along ``reference`` (resampled to ``aircraft.dt_s``)."""
    n, dt = aircraft.n, aircraft.dt_s
    reference = on_step(reference, dt)
    every = max(1, round(config.sample_dt_s / dt))
    controller.reset(aircraft)
    samples: list[FloatArray] = []  # (n, 22) per sample step; aircraft i's table is the first counts[i] of them
    counts = np.zeros(n, dtype=int)
    reasons = [""] * n
    alive = np.ones(n, dtype=bool)
    held = aircraft.trim_commands
    fault = getattr(aircraft, "fault", lambda row: "")  # a black box whose call failed says why (an FMU's)
    retire = getattr(controller, "retire", lambda ended: None)
    given_up = getattr(controller, "given_up", lambda: np.zeros(n, dtype=bool))
    give_up_reason = getattr(controller, "give_up_reason", "given up")
    for k in range(reference.shape[0]):
        omega_ref = np.repeat(reference[k : k + 1, REFERENCE_RATES], n, axis=0)
        omega_dot_ref = np.repeat(reference[k : k + 1, REFERENCE_RATE_DERIVATIVES], n, axis=0)
        throttle_ref = np.full(n, reference[k, ReferenceIndex.THROTTLE_REF])
        commands, lam = controller(aircraft, omega_ref, omega_dot_ref, throttle_ref, dt)
        commands = np.where(alive[:, None], commands, held)
        held = commands
        aircraft.hold(commands)
        obs = aircraft.observation()
        deviation = np.abs(obs[:, _RATE_COLUMNS] - omega_ref).max(axis=1)
        ending = alive & (departed(obs) | (deviation > config.pqr_deviation_limit_rps))
        for i in np.flatnonzero(ending).tolist():
            reason = fault(i) or departure_reason(obs[i]) or (
                f"terminated: P/Q/R deviation {deviation[i]:.2f} rad/s > {config.pqr_deviation_limit_rps:g}")
            reasons[i] = f"{reason} at t={obs[i, ObsIndex.T_S]:.2f} s"
        alive &= ~ending
        retire(~alive)
        dropped = alive & given_up()
        if dropped.any():
            for i in np.flatnonzero(dropped).tolist():
                reasons[i] = f"{give_up_reason} at t={obs[i, ObsIndex.T_S]:.2f} s"
            alive &= ~dropped
            retire(~alive)
        if k % every == 0:
            samples.append(np.hstack([obs, omega_ref, lam[:, None]]))
            counts += alive
        if not alive.any():
            break
        aircraft.step(commands)
    stacked = np.stack(samples) if samples else np.zeros((0, n, N_ROLLOUT_COLUMNS))
    trims = aircraft.observation()
    out = []
    for i in range(n):
        table = stacked[: counts[i], i].copy()
        verdict = assess(maneuver, table[:, :N_OBSERVATION_COLUMNS]) if len(table) > 1 else None
        completed = bool(verdict and verdict.completed and not reasons[i])
        why = tuple(verdict.reasons) if verdict else ("no samples",)
        out.append(Rollout(rollout_ids[i],
                           float(table[0, ObsIndex.VT_FPS]) if len(table) else float(trims[i, ObsIndex.VT_FPS]),
                           float(table[0, ObsIndex.H_FT]) if len(table) else float(trims[i, ObsIndex.H_FT]),
                           table, reasons[i], completed, why, tracking_metrics(table), verdict,
                           margins(maneuver.criterion, verdict) if verdict else {}))
    return out


class NDIPolicy:
    """The NDI expert as a :class:`Controller` (source aircraft only: it reads the model's full state)."""

    def __init__(self, config: Any) -> None:
        self.config = config
        self._factory = NDIController
        self.controller: Any = None

    def reset(self, aircraft: Aircraft) -> None:
        if not hasattr(aircraft, "param_matrix"):
            raise TypeError(f"the NDI expert needs the source model's state; {aircraft.name} is a black box")
        self.controller = self._factory(self.config, aircraft.n)

    def __call__(self, aircraft: Aircraft, omega_ref: FloatArray, omega_dot_ref: FloatArray,
                 throttle_ref: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        source: Any = aircraft
        commands = self.controller.commands(source.state, source.param_matrix, omega_ref, omega_dot_ref,
                                            throttle_ref, dt_s)
        return commands, np.zeros(aircraft.n)


class WindowPolicy(Protocol):
    window_rows: int

    def __call__(self, observations: FloatArray) -> FloatArray:
        """(N, window_rows, 18) observation windows -> (N, 4) normalised commands."""
        ...


class WindowPolicyController:
    """Any learned policy as a :class:`Controller`: it sees only the aircraft's 18-column outputs.

    The policy acts every ``period_s`` (the sample period of its training data) and the command is held in
    between. History before the start is the trim observation repeated. Rows whose flight has ended
    (:meth:`retire`) are no longer run through a policy that can run a subset of its batch (a ``rows`` method
    giving each row the bits the whole batch gives it); their command is held. Other policies run the whole batch.
    """

    def __init__(self, policy: WindowPolicy, period_s: float) -> None:
        self.policy, self.period_s = policy, period_s
        self.history = np.zeros((0, 0, N_OBSERVATION_COLUMNS))
        self.held = np.zeros((0, 4))
        self.needed = np.ones(0, dtype=bool)
        self.step = 0

    def reset(self, aircraft: Aircraft) -> None:
        first = aircraft.observation()
        self.history = np.repeat(first[:, None, :], self.policy.window_rows, axis=1)
        self.held = aircraft.trim_commands
        self.needed = np.ones(aircraft.n, dtype=bool)
        self.step = 0

    def retire(self, ended: npt.NDArray[np.bool_]) -> None:
        """``ended``: per row, its flight is over and its commands are no longer used."""
        self.needed = ~ended

    def reset_rows(self, aircraft: Aircraft, rows: Any) -> None:
        """Start the given rows afresh (after the aircraft reset those instances), the others flying on; the
        policy's timing stays the batch's, so call this between two of its periods."""
        first = aircraft.observation()[rows]
        self.history[rows] = first[:, None, :]
        self.held[rows] = aircraft.trim_commands[rows]

    def __call__(self, aircraft: Aircraft, omega_ref: FloatArray, omega_dot_ref: FloatArray,
                 throttle_ref: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        every = max(1, round(self.period_s / dt_s))
        if self.step % every == 0:
            obs = aircraft.observation()
            # The previous row gets the command that was applied from it on (what the aircraft reports now),
            # as every row of the training data carries its own command.
            self.history[:, -1, ObsIndex.THROTTLE :] = obs[:, ObsIndex.THROTTLE :]
            self.history = np.concatenate([self.history[:, 1:], obs[:, None, :]], axis=1)
            subset = getattr(self.policy, "rows", None)
            if subset is None or self.needed.all():
                self.held = np.clip(self.policy(self.history), [0.0, -1.0, -1.0, -1.0], 1.0)
            elif self.needed.any():
                rows = np.flatnonzero(self.needed)
                held = self.held.copy()
                held[rows] = np.clip(subset(self.history, rows), [0.0, -1.0, -1.0, -1.0], 1.0)
                self.held = held
        self.step += 1
        return self.held, np.ones(aircraft.n)


def evaluate_points(aircraft: Aircraft, controller: Controller, reference: FloatArray, maneuver: Maneuver,
                    config: RolloutConfig, points: list[tuple[float, float]]) -> list[Rollout]:
    """Reset ``aircraft`` to every (vt, h) point and fly the reference from all of them at once."""
    vt = np.array([p[0] for p in points])
    h = np.array([p[1] for p in points])
    aircraft.reset_to(vt, h)
    ids = [f"{maneuver.id}-vt{v:g}-h{a:g}" for v, a in points]
    return fly_reference(aircraft, controller, reference, maneuver, config, ids)



def fly_point(aircraft: Aircraft, controller: Controller, reference: FloatArray, maneuver: Maneuver,
              config: RolloutConfig, point: tuple[float, float]) -> Rollout:
    """One rollout of ``controller`` from the trim ``point``: :func:`evaluate_points` for a single point."""
    return evaluate_points(aircraft, controller, reference, maneuver, config, [point])[0]

def envelope_summary(rollouts: list[Rollout]) -> dict[str, Any]:
    """Completion rate, the PQR-MSE median and max, and the smallest margin of each test of the criterion over
    a set of rollouts (every stage's envelope summary)."""
    pqr = np.array([r.metrics["pqr_mse"] for r in rollouts if len(r.table)])
    return {"completion_rate": float(np.mean([r.completed for r in rollouts])) if rollouts else 0.0,
            "pqr_mse_median": float(np.median(pqr)) if pqr.size else float("nan"),
            "pqr_mse_max": float(np.max(pqr)) if pqr.size else float("nan"),
            "margin_min": {name: min((r.margins.get(name, float("nan")) for r in rollouts), default=float("nan"))
                           for name in MARGINS}}


def eval_record(rollout: Rollout, maneuver: str, aircraft: str, policy: str, recording: str) -> dict[str, Any]:
    """The ``pilot eval --json`` object for one rollout."""
    a = rollout.assessment
    flown = {} if a is None else {k: v for k, v in asdict(a).items() if k not in ("completed", "reasons")}
    return {"maneuver": maneuver, "aircraft": aircraft, "policy": policy, "vt_fps": rollout.vt_fps,
            "h_ft": rollout.h_ft, **rollout.metrics, "completed": rollout.completed,
            "terminated_reason": rollout.terminated_reason or None,
            "completion_reasons": list(rollout.completion_reasons), "duration_s": rollout.duration_s,
            "flown": flown, "margins": dict(rollout.margins), "recording": recording}
