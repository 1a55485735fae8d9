"""A synthetic, human-like pilot that flies a maneuver definition on any aircraft from its outputs alone.

It stands in for the paper's real pilots (we have no proprietary pilot data): it sees only the 18-column
observation, delayed by a reaction time; decides the body rates it wants from the maneuver's phase (bank
angle or schedule, load factor, pitch hold, level-off, coordinated yaw); moves the stick with rate feedback
scaled by dynamic pressure, as a pilot adapts stick throw to speed; and its hand is a neuromuscular first-order
lag with a small seeded tremor. Tracking is deliberately imperfect (moderate gains, delay): the demonstrations
look flown, not computed.

Its gains were set on JSBSim's F-16. On another aircraft it first feels the airframe out (:func:`familiarise`:
three one-second stick steps from the trim) and, where the aircraft answers the stick clearly less than the
F-16 does, moves the stick more in proportion, sets its throttle from the aircraft's trim throttle, and flies
a pull-through holding the wings and steering the track (a slow pull spends long near the vertical, where a
small bank error turns the aircraft off its heading). On the F-16s it flies exactly as without adaptation.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pilotcore.aircraft.envelope import departure_reason
from pilotcore.aircraft.interface import Aircraft
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.maneuvers import Assessment, Maneuver, Phase, assess, wrap_deg
from pilotcore.maneuvers.reference import PAPER_TRIM
from pilotcore.units import DEG_PER_RAD, G0_FPS2, RAD_PER_DEG

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PilotConfig:
    """The pilot model's parameters (``params.yaml: demos.pilot``)."""

    reaction_delay_s: float = 0.15
    """Reaction time: the pilot acts on the observation this old, s."""
    neuromuscular_lag_s: float = 0.08
    """Time constant of the hand, a first-order lag between the wanted and the actual stick and rudder, s."""
    tremor_std: float = 0.004
    """Standard deviation of the stick tremor, normalised stick units."""
    tremor_correlation_s: float = 0.15
    """Correlation time of the tremor (a first-order autoregressive noise on the three surfaces), s."""
    roll_gain_rps_per_rad: float = 2.0
    """Roll rate wanted per radian of bank error in a bank phase, rad/s per rad."""
    max_roll_rate_rps: float = 2.0
    """Largest roll rate the pilot asks for, rad/s."""
    pitch_attitude_gain: float = 1.0
    """Pitch-attitude rate wanted per radian of pitch error when holding the pitch or levelling off, 1/s."""
    nz_gain: float = 1.0
    """In a load-factor phase, the extra load factor asked for per g of load-factor error."""
    stick_roll: float = 0.15
    """Aileron (normalised) per rad/s of roll-rate error at the reference dynamic pressure."""
    stick_pitch: float = 0.3
    """Elevator (normalised) per rad/s of pitch-rate error at the reference dynamic pressure."""
    stick_pitch_integral: float = 0.1
    """Elevator (normalised) per rad of integrated pitch-rate error (the integral is kept within 0.5 rad)."""
    stick_yaw: float = 0.6
    """Rudder (normalised) per rad/s of yaw-rate error at the reference dynamic pressure."""
    stick_sideslip: float = 2.0
    """Rudder (normalised) per rad of sideslip, which the pilot flies out."""
    reference_qbar_psf: float = 370.0
    """Dynamic pressure the stick gains are set for (750 ft/s at 15,000 ft), lbf/ft²; the gains are scaled by
    qbar_ref / qbar (kept within 0.3 to 4)."""
    throttle_rate_per_s: float = 0.8
    """Fastest throttle movement, fraction of full throttle per s."""
    hold_bank_below_pitch_deg: float = 85.0
    """Through a pull (a phase without a bank target) on an aircraft slow in pitch, the pilot holds the wings
    where the last phase put them, or the other way up once the nose has passed the vertical, while |theta| is
    below this many deg (near the vertical the bank angle loses its meaning)."""
    hold_roll_gain_rps_per_rad: float = 6.0
    """Roll rate wanted per radian of bank error while holding the wings, rad/s per rad (a precise task: tighter
    than a roll-in)."""
    sluggish_ratio: float = 1.25
    """An axis whose response per unit stick is below the reference's divided by this gets more stick in
    proportion; a slow pitch response also makes the pilot hold the wings and steer the track through a pull."""
    overdrive: float = 1.15
    """On an axis that gets more stick, a little more than the response ratio asks for (a pilot new to a sluggish
    aircraft moves the stick further than needed rather than less)."""
    track_gain: float = 1.0
    """Bank offset (deg) per degree the track has wandered while holding the wings through a pull-through."""
    adapt: bool = True
    """Learn the airframe before the maneuver (:func:`familiarise`) and set the stick gains, the throttle settings
    and the pull technique from it; off: the gains above as they are (tuned on JSBSim's F-16)."""
    reference_airframe: tuple[float, float, float, float] = (2.93, 3.42, 0.06, 0.403)
    """What :func:`familiarise` measures on the aircraft the gains were tuned on (JSBSim's F-16 with its FBW
    overridden, at :data:`~pilotcore.maneuvers.reference.PAPER_TRIM`, 750 ft/s and 15,000 ft): roll, pitch and
    yaw rate per unit stick (rad/s) and the trim throttle."""


@dataclass
class _Memory:
    """What the pilot carries from one control period to the next."""

    phase: int = 0
    """Index of the phase being flown in the maneuver's ``phases``."""
    phase_start_s: float = 0.0
    """Time the pilot saw the phase begin, s."""
    psi0: float = 0.0
    """Heading at the start of the maneuver, rad; heading changes are measured from it."""
    theta_hold: float = 0.0
    """Pitch attitude at the entry of the phase, rad: what a ``hold_pitch`` phase holds."""
    bank_hold: float = 0.0
    """Bank angle the last bank phase aimed for, deg: the wings held through a pull."""
    level_since_s: float | None = None
    """Since when the aircraft has been wings level and in level flight, s (None: it is not)."""
    integral_q: float = 0.0
    """Integrated pitch-rate error, rad (kept within 0.5 rad)."""
    stick: FloatArray = field(default_factory=lambda: np.zeros(4))
    """Where the hand is: throttle, elevator, aileron, rudder, normalised."""
    tremor: FloatArray = field(default_factory=lambda: np.zeros(3))
    """The tremor now on the elevator, aileron and rudder, normalised."""
    log: list[tuple[float, str]] = field(default_factory=list)
    """(time s, phase name) of every phase entered, in order."""


def _qbar_psf(vt_fps: float, h_ft: float) -> float:
    tfac = max(1.0 - 0.703e-5 * h_ft, 0.2)
    return float(0.5 * 2.377e-3 * tfac**4.14 * vt_fps * vt_fps)


@dataclass(frozen=True)
class Airframe:
    """What a pilot learns of an aircraft at a trim by flying it for a few seconds before the maneuver."""

    roll_rps_per_stick: float
    """Roll rate over the last 0.3 s of a one-second step of the aileron, per unit of stick, rad/s."""
    pitch_rps_per_stick: float
    """Pitch rate over the last 0.3 s of a one-second step of the elevator, per unit of stick, rad/s."""
    yaw_rps_per_stick: float
    """Yaw rate over the last 0.3 s of a one-second step of the rudder, per unit of stick, rad/s."""
    trim_throttle: float
    """Throttle (0 to 1) the aircraft trims at."""
    qbar_psf: float
    """Dynamic pressure at the trim the responses were measured at, lbf/ft²."""


PROBE_STICK = 0.05
PROBE_S = 1.0


def familiarise(aircraft: Aircraft, vt_fps: float, h_ft: float, control_dt_s: float = 0.05) -> Airframe:
    """Three short flights from the trim, one small stick step each (right roll, nose up, right yaw), as a pilot
    feels out an unfamiliar aircraft: the rate each gives per unit stick, averaged over the last 0.3 s of
    ``PROBE_S``. The aircraft is left trimmed at (vt, h) for the maneuver."""
    responses = []
    for axis, rate in ((2, ObsIndex.P_RPS), (1, ObsIndex.Q_RPS), (3, ObsIndex.R_RPS)):
        aircraft.reset_to(vt_fps, h_ft)
        command = aircraft.trim_commands[0].copy()
        command[axis] -= PROBE_STICK  # the book's signs: negative aileron rolls right, negative elevator pulls
        sub = max(1, round(control_dt_s / aircraft.dt_s))
        seen = []
        for _ in range(round(PROBE_S / (sub * aircraft.dt_s))):
            aircraft.step(command[None, :], n_steps=sub)
            seen.append(aircraft.observation()[0, rate])
        responses.append(float(np.mean(seen[-max(1, round(0.3 / (sub * aircraft.dt_s))):])) / PROBE_STICK)
    aircraft.reset_to(vt_fps, h_ft)
    roll, pitch, yaw = responses
    return Airframe(roll, pitch, yaw, trim_throttle=float(aircraft.trim_commands[0, 0]),
                    qbar_psf=_qbar_psf(vt_fps, h_ft))


def _throttle(phase_throttle: float, reference_trim: float, trim: float) -> float:
    """A phase's throttle (set for the reference aircraft) for an aircraft that trims at ``trim``: below the
    reference trim in proportion to it, above it in proportion to the margin left to full throttle."""
    if phase_throttle <= reference_trim:
        scaled = trim * phase_throttle / reference_trim
    else:
        scaled = trim + (phase_throttle - reference_trim) * (1.0 - trim) / (1.0 - reference_trim)
    return max(phase_throttle, scaled)  # never less power than the reference aircraft's setting


def stick_gains(config: PilotConfig, airframe: Airframe | None) -> tuple[FloatArray, bool]:
    """Stick gain factors (roll, pitch, yaw) for ``airframe`` and whether to steer the track through a pull.

    The reference responses are scaled to the trim's dynamic pressure (they grow with it); an axis that answers
    less than the reference by more than ``sluggish_ratio`` gets more stick in proportion (the same loop gain as
    on the reference aircraft), one that answers about as well or better keeps the reference gains, so the
    F-16s are flown exactly as without adaptation."""
    if airframe is None:
        return np.ones(3), False
    reference = np.asarray(config.reference_airframe[:3]) * airframe.qbar_psf / _qbar_psf(*PAPER_TRIM)
    measured = np.array([airframe.roll_rps_per_stick, airframe.pitch_rps_per_stick, airframe.yaw_rps_per_stick])
    ratio = reference / np.maximum(measured, 1e-3)
    boosted = np.minimum(ratio * config.overdrive, 8.0)
    return np.where(ratio > config.sluggish_ratio, boosted, 1.0), bool(ratio[1] > config.sluggish_ratio)


class SyntheticPilot:
    """Flies one maneuver; call :meth:`act` once per control period with the latest observation."""

    def __init__(self, maneuver: Maneuver, config: PilotConfig, trim_commands: FloatArray, dt_s: float,
                 seed: int, airframe: Airframe | None = None) -> None:
        self.maneuver, self.config, self.dt_s = maneuver, config, dt_s
        self.airframe = airframe
        self.gains, self.steer_pull = stick_gains(config, airframe)
        self.trim = np.asarray(trim_commands, dtype=np.float64).copy()
        self.rng = np.random.default_rng(seed)
        self.memory = _Memory(stick=self.trim.copy())
        self.delay: deque[FloatArray] = deque(maxlen=max(1, round(config.reaction_delay_s / dt_s) + 1))
        self.done = False

    @property
    def phase(self) -> Phase:
        return self.maneuver.phases[self.memory.phase]

    def _enter_phase(self, k: int, seen: FloatArray) -> None:
        self.memory.phase = k
        self.memory.phase_start_s = float(seen[ObsIndex.T_S])
        self.memory.theta_hold = float(seen[ObsIndex.THETA_RAD])
        if k > 0 and self.maneuver.phases[k - 1].roll == "bank":
            self.memory.bank_hold = self.maneuver.phases[k - 1].bank_target_deg(0.0)
        self.memory.level_since_s = None
        self.memory.log.append((self.memory.phase_start_s, self.maneuver.phases[k].name))

    def _phase_over(self, seen: FloatArray, heading_change_deg: float) -> bool:
        phase, t = self.phase, float(seen[ObsIndex.T_S])
        elapsed = t - self.memory.phase_start_s
        if elapsed < phase.min_duration_s:
            return False
        if elapsed >= phase.max_duration_s:
            return True
        bank = float(wrap_deg(seen[ObsIndex.PHI_RAD] * DEG_PER_RAD))
        theta = seen[ObsIndex.THETA_RAD] * DEG_PER_RAD
        if phase.exit_bank_within_deg is not None:
            target = phase.bank_target_deg(heading_change_deg)
            if abs(float(wrap_deg(bank - target))) < phase.exit_bank_within_deg:
                return True
        if phase.exit_heading_change_deg is not None and heading_change_deg >= phase.exit_heading_change_deg:
            return True
        if phase.exit_upright_climbing and abs(bank) < 60.0 and theta >= 0.0 and heading_change_deg > 120.0:
            return True
        if phase.exit_level_s is not None:
            if abs(bank) < 10.0 and abs(theta - seen[ObsIndex.ALPHA_RAD] * DEG_PER_RAD) < 5.0:
                if self.memory.level_since_s is None:
                    self.memory.level_since_s = t
                return t - self.memory.level_since_s >= phase.exit_level_s
            self.memory.level_since_s = None
        return False

    def _rate_targets(self, seen: FloatArray, heading_change_deg: float) -> tuple[float, float, float]:
        cfg, phase = self.config, self.phase
        phi, theta = seen[ObsIndex.PHI_RAD], seen[ObsIndex.THETA_RAD]
        vt, r = max(seen[ObsIndex.VT_FPS], 100.0), seen[ObsIndex.R_RPS]
        if phase.roll == "bank":
            error = float(wrap_deg(phase.bank_target_deg(heading_change_deg) - phi * DEG_PER_RAD)) * RAD_PER_DEG
            p_cmd = float(np.clip(cfg.roll_gain_rps_per_rad * error, -cfg.max_roll_rate_rps, cfg.max_roll_rate_rps))
        elif self.steer_pull and abs(theta) < cfg.hold_bank_below_pitch_deg * RAD_PER_DEG:
            # keep the pull in a vertical plane: the wings where the last phase put them (inverted, for a
            # pull-through) until the nose passes the vertical, then level the other way up; a tilted pull plane
            # rolls the aircraft further off (phi' = p + (q sin(phi) + r cos(phi)) tan(theta))
            inverted = abs(float(wrap_deg(self.memory.bank_hold - phi * DEG_PER_RAD))) < 90.0
            # steer the pull plane back onto the entry track (inverted) or its reverse (upright):
            # heading' = q sin(phi) / cos(theta), so a bank offset turns the track
            turned_deg = (seen[ObsIndex.PSI_RAD] - self.memory.psi0) * DEG_PER_RAD
            track = float(wrap_deg(turned_deg - (0.0 if inverted else 180.0)))
            offset = float(np.clip(cfg.track_gain * track, -30.0, 30.0))
            hold = self.memory.bank_hold + offset if inverted else self.memory.bank_hold + 180.0 - offset
            error = float(wrap_deg(hold - phi * DEG_PER_RAD)) * RAD_PER_DEG
            p_cmd = float(np.clip(cfg.hold_roll_gain_rps_per_rad * error, -cfg.max_roll_rate_rps,
                                  cfg.max_roll_rate_rps))
        else:
            p_cmd = 0.0
        cos_phi = math.cos(phi)
        if phase.pitch == "nz":
            nz_error = phase.nz_g - seen[ObsIndex.NZ_G]
            q_cmd = G0_FPS2 * (phase.nz_g - math.cos(theta) * cos_phi + cfg.nz_gain * nz_error) / vt
        else:
            theta_target = self.memory.theta_hold if phase.pitch == "hold_pitch" else seen[ObsIndex.ALPHA_RAD]
            theta_dot = cfg.pitch_attitude_gain * (theta_target - theta)
            q_cmd = (theta_dot + r * math.sin(phi)) / math.copysign(max(abs(cos_phi), 0.3), cos_phi)
        r_cmd = G0_FPS2 * math.sin(phi) * math.cos(theta) / vt  # coordinated turn
        return p_cmd, q_cmd, r_cmd

    def act(self, observation: FloatArray) -> FloatArray:
        """Normalised commands (throttle, elevator, aileron, rudder) for the next control period."""
        self.delay.append(np.array(observation, dtype=np.float64))
        seen = self.delay[0]  # what the pilot has perceived by now
        if not self.memory.log:
            self.memory.psi0 = float(seen[ObsIndex.PSI_RAD])
            self._enter_phase(0, seen)
        heading_change = abs(float(seen[ObsIndex.PSI_RAD]) - self.memory.psi0) * DEG_PER_RAD
        while not self.done and self._phase_over(seen, heading_change):
            if self.memory.phase + 1 == len(self.maneuver.phases):
                self.done = True
            else:
                self._enter_phase(self.memory.phase + 1, seen)
        cfg = self.config
        p_cmd, q_cmd, r_cmd = self._rate_targets(seen, heading_change)
        scale = float(np.clip(cfg.reference_qbar_psf / _qbar_psf(seen[ObsIndex.VT_FPS], seen[ObsIndex.H_FT]),
                              0.3, 4.0))
        roll, pitch, yaw = scale * self.gains
        q_error = q_cmd - seen[ObsIndex.Q_RPS]
        self.memory.integral_q = float(np.clip(self.memory.integral_q + q_error * self.dt_s, -0.5, 0.5))
        wanted = np.empty(4)
        throttle = self.memory.stick[0]
        step = cfg.throttle_rate_per_s * self.dt_s
        goal = self.phase.throttle if self.airframe is None else _throttle(
            self.phase.throttle, cfg.reference_airframe[3], self.airframe.trim_throttle)
        wanted[0] = throttle + np.clip(goal - throttle, -step, step)
        # Positive elevator is nose down and positive aileron rolls left (the book's signs); positive rudder
        # yaws left, and sideslip is flown out with the rudder.
        pitch_stick = cfg.stick_pitch * q_error + cfg.stick_pitch_integral * self.memory.integral_q
        wanted[1] = self.trim[1] - pitch * pitch_stick
        wanted[2] = self.trim[2] - roll * cfg.stick_roll * (p_cmd - seen[ObsIndex.P_RPS])
        wanted[3] = self.trim[3] - yaw * (cfg.stick_yaw * (r_cmd - seen[ObsIndex.R_RPS])
                                          + cfg.stick_sideslip * seen[ObsIndex.BETA_RAD])
        a = math.exp(-self.dt_s / cfg.tremor_correlation_s)
        shock = math.sqrt(1 - a * a) * cfg.tremor_std * self.rng.standard_normal(3)
        self.memory.tremor = a * self.memory.tremor + shock
        wanted[1:] += self.memory.tremor
        lag = 1.0 - math.exp(-self.dt_s / cfg.neuromuscular_lag_s)
        stick = self.memory.stick
        stick[1:] += lag * (wanted[1:] - stick[1:])
        stick[0] = wanted[0]
        return np.clip(stick, [0.0, -1.0, -1.0, -1.0], 1.0)


@dataclass(frozen=True)
class Flight:
    table: FloatArray
    """(K, 18) observations with the commands applied from each row to the next."""
    assessment: Assessment
    """The maneuver's completion criterion applied to ``table``."""
    phases: tuple[tuple[float, str], ...]
    """(time s, phase name) of every phase the pilot entered, in order."""
    departed: str
    """Why the aircraft left controlled flight (:func:`departure_reason`); empty when it did not."""


def fly(aircraft: Aircraft, maneuver: Maneuver, vt_fps: float, h_ft: float, config: PilotConfig, seed: int,
        control_dt_s: float = 0.05, max_duration_s: float = 90.0) -> Flight:
    """Trim ``aircraft`` at (vt, h) and let the synthetic pilot fly ``maneuver``; one aircraft."""
    airframe = familiarise(aircraft, vt_fps, h_ft, control_dt_s) if config.adapt else None
    obs = aircraft.reset_to(vt_fps, h_ft)[0]
    sub = max(1, round(control_dt_s / aircraft.dt_s))
    pilot = SyntheticPilot(maneuver, config, aircraft.trim_commands[0], sub * aircraft.dt_s, seed, airframe)
    rows, departed = [], ""
    for _ in range(round(max_duration_s / (sub * aircraft.dt_s))):
        command = pilot.act(obs)
        aircraft.hold(command[None, :])
        rows.append(aircraft.observation()[0])  # the state now, and the command applied from now on
        if pilot.done:
            break
        aircraft.step(command[None, :], n_steps=sub)
        obs = aircraft.observation()[0]
        departed = departure_reason(obs)
        if departed:
            break
    table = np.array(rows).reshape(-1, N_OBSERVATION_COLUMNS)
    return Flight(table, assess(maneuver, table), tuple(pilot.memory.log), departed)
