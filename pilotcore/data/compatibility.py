"""The data-compatibility check of a demonstration (flight-path reconstruction): do its columns tell one story?

A column in plausible but wrong units or conventions (deg/s logged as rad/s, knots as ft/s, metres as feet, a
sign flipped, two rates swapped, a channel late by a few samples) passes every range check; it does not pass the
kinematics that tie the columns together (Klein & Morelli, *Aircraft System Identification*, ch. 10;
Jategaonkar, *Flight Vehicle System Identification*, ch. 10). Three checks, each a linear least-squares fit of
what the measured columns imply against what another set of columns measures:

- ``rates``: the Euler-angle rates from P, Q, R (the Euler kinematic equations, Stevens & Lewis ch. 1) against
  the differentiated attitudes;
  a scale factor and a bias per rate channel;
- ``velocity``: the north, east and climb rates from airspeed, alpha, beta and the attitudes (body to NED,
  no wind) against the differentiated positions and altitude; a scale factor and a bias per axis
  (a bias is a steady wind);
- ``load_factor``: the normal load factor from the body-axis velocity's rate, the rates and gravity against the
  ``nz_g`` column; a scale factor and a bias.

Each channel also gets a time shift: the shift of that one column, scanned over ``max_shift_scan_s`` and refined
between samples, that best fits. Standard errors count the residual's correlation in time (an effective number
of independent samples from its lag-1 autocorrelation). Attitude rates are not fitted where the Euler angles are
near their singularity (|cos theta| small), where phi and psi jump.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pilotcore.data.schema import ObsIndex
from pilotcore.units import DEG_PER_RAD, G0_FPS2, KNOTS_PER_FPS, M_PER_FT

FloatArray = npt.NDArray[np.float64]
_COARSE = 4
"""A time-shift scan tries every fourth shift first, then the shifts around the best of those."""



@dataclass(frozen=True)
class CompatibilityConfig:
    """When a demonstration's columns are refused as inconsistent with each other (``demos.compatibility``)."""

    enabled: bool = True
    """Run the check on every demonstration read (``pilot demos validate``, the references stage, ...)."""
    scale_tolerance: float = 0.1
    """Largest |scale factor - 1| of a channel (fraction)."""
    max_rate_bias_rps: float = 0.02
    """Largest |bias| of a P, Q or R channel, rad/s."""
    max_wind_fps: float = 150.0
    """Largest |bias| of the north or east rate, ft/s: a steady wind (the check assumes none is logged)."""
    max_climb_bias_fps: float = 20.0
    """Largest |bias| of the climb rate, ft/s."""
    max_load_factor_bias_g: float = 0.2
    """Largest |bias| of ``nz_g``, g."""
    max_time_shift_s: float = 0.12
    """Largest |time shift| of a channel against the others, s."""
    max_shift_scan_s: float = 1.0
    """The time shifts tried, +- this, s."""
    max_residual_ratio: float = 0.3
    """Largest RMS of a check's residual over the RMS of what it fits (fraction)."""
    min_cos_theta: float = 0.3
    """Attitude rates are fitted only where |cos theta| is at least this (away from the Euler singularity)."""
    smoothing_samples: int = 3
    """Samples of the moving average applied before differentiating (1: none)."""


@dataclass(frozen=True)
class Channel:
    """One fitted channel: the column reads ``scale`` x what the other columns imply, + ``bias`` (for a position
    column, its rate reads so)."""

    column: str
    """The demonstration column the channel stands for (``q_rps``, ``pn_ft``, ...)."""
    scale: float
    """The fitted scale factor (1: consistent)."""
    scale_se: float
    """Its standard error."""
    bias: float
    """The fitted bias: rad/s for a rate, ft/s for a position's rate (a steady wind on north and east), g for the
    load factor."""
    bias_se: float
    """Its standard error."""
    time_shift_s: float
    """The shift of the column that fits best (positive: the column lags the others), s."""


@dataclass(frozen=True)
class Check:
    """One check's fit."""

    name: str
    """``rates``, ``velocity`` or ``load_factor``."""
    channels: tuple[Channel, ...]
    """The fitted channels."""
    residual_rms: float
    """RMS of the fit's residual, in the fitted quantity's unit (rad/s, ft/s, g)."""
    signal_rms: float
    """RMS of the fitted quantity (its mean removed), the same unit."""
    samples: int
    """Rows fitted."""
    residual: FloatArray
    """The residual per fitted row (for a plot)."""
    t_s: FloatArray
    """The time of each residual row, s."""
    parts: tuple[str, ...] = ()
    """The names of the equal parts the residual rows stack (``phi_dot``, ``theta_dot``, ``psi_dot`` ...)."""

    @property
    def residual_ratio(self) -> float:
        """``residual_rms / signal_rms``."""
        return self.residual_rms / self.signal_rms if self.signal_rms > 0 else 0.0


@dataclass(frozen=True)
class Compatibility:
    """Every check of one demonstration."""

    checks: tuple[Check, ...]
    """``rates``, ``velocity``, ``load_factor``."""
    dt_s: float
    """The sample period, s."""
    notes: tuple[str, ...] = field(default=())
    """What could not be checked and why."""

    def check(self, name: str) -> Check:
        """The check called ``name``."""
        return next(c for c in self.checks if c.name == name)


def _smooth(x: FloatArray, samples: int) -> FloatArray:
    if samples <= 1:
        return x
    kernel = np.ones(samples) / samples
    padded = np.pad(x, (samples // 2, samples - 1 - samples // 2), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def _rate(x: FloatArray, t: FloatArray, samples: int) -> FloatArray:
    return np.gradient(_smooth(x, samples), t)


def _shifted(x: FloatArray, t: FloatArray, shift_s: float) -> FloatArray:
    """``x`` as it would read ``shift_s`` earlier (a lagging column moved back into line)."""
    return np.interp(t + shift_s, t, x)


def _fit(design: FloatArray, target: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Least squares: parameters, their standard errors (with the residual's correlation counted), residual."""
    params = np.asarray(np.linalg.lstsq(design, target, rcond=None)[0], dtype=np.float64)
    residual = target - design @ params
    n, k = design.shape
    rho = float(np.corrcoef(residual[:-1], residual[1:])[0, 1]) if n > 2 and np.std(residual) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    n_eff = max(n * (1.0 - rho) / (1.0 + rho), k + 1.0)
    sigma2 = float(residual @ residual) / max(n - k, 1)
    try:
        covariance = sigma2 * np.linalg.inv(design.T @ design) * (n / n_eff)  # correlated residuals: fewer samples
        se: FloatArray = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    except np.linalg.LinAlgError:
        se = np.full(k, np.inf, dtype=np.float64)
    return params, se, residual


def _rss(design: FloatArray, target: FloatArray) -> float:
    """The residual sum of squares of the least-squares fit (what a time-shift scan compares)."""
    params = np.linalg.lstsq(design, target, rcond=None)[0]
    residual = target - design @ params
    return float(residual @ residual)


def _best_shift(fit_at: Callable[[float], float], shifts: FloatArray) -> float:
    """The shift of least residual: every fourth shift first, then each shift around the best of those, refined
    between samples by a parabola through its neighbours."""
    coarse = shifts[:: _COARSE]
    best = int(np.argmin([fit_at(s) for s in coarse])) * _COARSE
    near = np.arange(max(best - _COARSE, 0), min(best + _COARSE, len(shifts) - 1) + 1)
    rss = np.full(len(shifts), np.inf)
    rss[near] = [fit_at(shifts[i]) for i in near]
    i = int(np.argmin(rss))
    if 0 < i < len(shifts) - 1:
        a, b, c = rss[i - 1], rss[i], rss[i + 1]
        curvature = a - 2.0 * b + c
        if np.isfinite(curvature) and curvature > 0:
            return float(shifts[i] + 0.5 * (a - c) / curvature * (shifts[1] - shifts[0]))
    return float(shifts[i])


def _euler_factors(obs: FloatArray) -> FloatArray:
    """Per row, what Q and R are multiplied by in phi_dot, theta_dot and psi_dot (the Euler kinematic equations:
    phi_dot = P + tan(theta) (Q sin(phi) + R cos(phi)), theta_dot = Q cos(phi) - R sin(phi),
    psi_dot = (Q sin(phi) + R cos(phi)) / cos(theta))."""
    phi, theta = obs[:, ObsIndex.PHI_RAD], obs[:, ObsIndex.THETA_RAD]
    s, c, t, sec = np.sin(phi), np.cos(phi), np.tan(theta), 1.0 / np.cos(theta)
    return np.column_stack([s * t, c * t, c, -s, s * sec, c * sec])


def _euler_design(factors: FloatArray, rates: FloatArray) -> FloatArray:
    """The rows of phi_dot, theta_dot, psi_dot, linear in (k_p, b_p, k_q, b_q, k_r, b_r)."""
    p, q, r = rates.T
    st, ct, c, ms, ssec, csec = factors.T
    zero, one = np.zeros_like(p), np.ones_like(p)
    phi_rows = np.column_stack([p, one, st * q, st, ct * r, ct])
    theta_rows = np.column_stack([zero, zero, c * q, c, ms * r, ms])
    psi_rows = np.column_stack([zero, zero, ssec * q, ssec, csec * r, csec])
    return np.vstack([phi_rows, theta_rows, psi_rows])


_RATE_COLUMNS = (("p_rps", ObsIndex.P_RPS), ("q_rps", ObsIndex.Q_RPS), ("r_rps", ObsIndex.R_RPS))


def _inner(n: int, config: CompatibilityConfig) -> npt.NDArray[np.bool_]:
    """The rows away from both ends, where smoothing and differences see whole neighbourhoods."""
    edge = config.smoothing_samples + 2
    rows = np.zeros(n, dtype=bool)
    rows[edge : n - edge] = True
    return rows


def _rates_check(obs: FloatArray, config: CompatibilityConfig, shifts: FloatArray) -> Check:
    t = obs[:, ObsIndex.T_S]
    keep = np.abs(np.cos(obs[:, ObsIndex.THETA_RAD])) >= config.min_cos_theta
    keep = (np.convolve(keep.astype(float), np.ones(5), mode="same") >= 5.0) & _inner(len(t), config)  # and jumps
    attitude_rates = [_rate(np.unwrap(obs[:, i]), t, config.smoothing_samples)
                      for i in (ObsIndex.PHI_RAD, ObsIndex.THETA_RAD, ObsIndex.PSI_RAD)]
    target = np.concatenate([x[keep] for x in attitude_rates])
    raw = obs[:, [i for _, i in _RATE_COLUMNS]]

    factors = _euler_factors(obs[keep])

    def fit(rates: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return _fit(_euler_design(factors, rates[keep]), target)

    def rss(channel: int, shift_s: float) -> float:  # one channel moved by shift_s
        moved = raw.copy()
        moved[:, channel] = _shifted(raw[:, channel], t, shift_s)
        return _rss(_euler_design(factors, moved[keep]), target)

    lags = [_best_shift(functools.partial(rss, j), shifts) for j in range(3)]
    params, se, residual = fit(raw)
    channels = []
    for j, (name, _) in enumerate(_RATE_COLUMNS):  # true = k column + b, so column = true / k - b / k
        k, b, k_se, b_se = params[2 * j], params[2 * j + 1], se[2 * j], se[2 * j + 1]
        channels.append(Channel(name, float(1.0 / k), float(k_se / k ** 2), float(-b / k), float(abs(b_se / k)),
                                lags[j]))
    return Check("rates", tuple(channels), float(np.sqrt(np.mean(residual ** 2))), float(np.std(target)),
                 int(keep.sum()), residual, np.tile(t[keep], 3), ("phi_dot rad/s", "theta_dot rad/s", "psi_dot rad/s"))


def _body_velocity(obs: FloatArray) -> FloatArray:
    vt, alpha, beta = obs[:, ObsIndex.VT_FPS], obs[:, ObsIndex.ALPHA_RAD], obs[:, ObsIndex.BETA_RAD]
    return np.column_stack([vt * np.cos(alpha) * np.cos(beta), vt * np.sin(beta), vt * np.sin(alpha) * np.cos(beta)])


def _earth_rates(obs: FloatArray) -> FloatArray:
    """North, east and climb rates (ft/s) from airspeed, alpha, beta and the attitudes, no wind."""
    u, v, w = _body_velocity(obs).T
    phi, theta, psi = obs[:, ObsIndex.PHI_RAD], obs[:, ObsIndex.THETA_RAD], obs[:, ObsIndex.PSI_RAD]
    sf, cf, st, ct, sp, cp = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta), np.sin(psi), np.cos(psi)
    north = u * ct * cp + v * (sf * st * cp - cf * sp) + w * (cf * st * cp + sf * sp)
    east = u * ct * sp + v * (sf * st * sp + cf * cp) + w * (cf * st * sp - sf * cp)
    climb = u * st - v * sf * ct - w * cf * ct
    return np.column_stack([north, east, climb])


_POSITION_COLUMNS = (("pn_ft", ObsIndex.PN_FT), ("pe_ft", ObsIndex.PE_FT), ("h_ft", ObsIndex.H_FT))


def _channel_fit(t: FloatArray, measured: FloatArray, implied: FloatArray, shifts: FloatArray, column: str,
                 config: CompatibilityConfig) -> tuple[Channel, FloatArray, FloatArray]:
    """``d(measured)/dt = scale * implied + bias`` for one column, with its time shift; the residual and the
    measured rate on the inner rows."""
    rows, samples = _inner(len(t), config), config.smoothing_samples
    design = np.column_stack([implied, np.ones_like(implied)])[rows]
    lag = _best_shift(lambda s: _rss(design, _rate(_shifted(measured, t, s), t, samples)[rows]), shifts)
    rate = _rate(measured, t, samples)[rows]
    params, se, residual = _fit(design, rate)
    return Channel(column, float(params[0]), float(se[0]), float(params[1]), float(se[1]), lag), residual, rate


def _velocity_check(obs: FloatArray, config: CompatibilityConfig, shifts: FloatArray) -> Check:
    t = obs[:, ObsIndex.T_S]
    implied = _earth_rates(obs)
    fits = [_channel_fit(t, obs[:, i], implied[:, j], shifts, name, config)
            for j, (name, i) in enumerate(_POSITION_COLUMNS)]
    residual = np.concatenate([f[1] for f in fits])
    measured = np.concatenate([f[2] - f[2].mean() for f in fits])
    inner = t[_inner(len(t), config)]
    return Check("velocity", tuple(f[0] for f in fits), float(np.sqrt(np.mean(residual ** 2))),
                 float(np.sqrt(np.mean(measured ** 2))), len(inner), residual, np.tile(inner, 3),
                 ("north rate ft/s", "east rate ft/s", "climb rate ft/s"))


def _load_factor_check(obs: FloatArray, config: CompatibilityConfig, shifts: FloatArray) -> Check:
    """nz = -(w_dot - q u + p v - g cos(theta) cos(phi)) / g: the body z specific force, positive up, in g."""
    t = obs[:, ObsIndex.T_S]
    u, v, w = _body_velocity(obs).T
    p, q = obs[:, ObsIndex.P_RPS], obs[:, ObsIndex.Q_RPS]
    gravity = G0_FPS2 * np.cos(obs[:, ObsIndex.THETA_RAD]) * np.cos(obs[:, ObsIndex.PHI_RAD])
    implied = -(_rate(w, t, config.smoothing_samples) - q * u + p * v - gravity) / G0_FPS2
    nz = _smooth(obs[:, ObsIndex.NZ_G], config.smoothing_samples)
    rows = _inner(len(t), config)
    design = np.column_stack([implied, np.ones_like(implied)])[rows]
    lag = _best_shift(lambda s: _rss(design, _shifted(nz, t, s)[rows]), shifts)
    params, se, residual = _fit(design, nz[rows])
    channel = Channel("nz_g", float(params[0]), float(se[0]), float(params[1]), float(se[1]), lag)
    return Check("load_factor", (channel,), float(np.sqrt(np.mean(residual ** 2))), float(np.std(nz[rows])),
                 int(rows.sum()), residual, t[rows], ("nz g",))


def check(observations: FloatArray, config: CompatibilityConfig = CompatibilityConfig()) -> Compatibility:
    """Every check of a demonstration's (K, 18) observations (time increasing, evenly sampled)."""
    t = observations[:, ObsIndex.T_S]
    dt = float(np.median(np.diff(t)))
    steps = round(config.max_shift_scan_s / dt)
    shifts = np.arange(-steps, steps + 1, dtype=np.float64) * dt
    return Compatibility((_rates_check(observations, config, shifts), _velocity_check(observations, config, shifts),
                          _load_factor_check(observations, config, shifts)), dt)


_BIAS_LIMITS = {"p_rps": "max_rate_bias_rps", "q_rps": "max_rate_bias_rps", "r_rps": "max_rate_bias_rps",
                "pn_ft": "max_wind_fps", "pe_ft": "max_wind_fps", "h_ft": "max_climb_bias_fps",
                "nz_g": "max_load_factor_bias_g"}
"""The :class:`CompatibilityConfig` field that bounds each channel's bias."""
_BIAS_UNITS = {"p_rps": "rad/s", "q_rps": "rad/s", "r_rps": "rad/s", "pn_ft": "ft/s", "pe_ft": "ft/s",
               "h_ft": "ft/s", "nz_g": "g"}
"""The unit of each channel's bias."""
_KNOWN_FACTORS = ((DEG_PER_RAD, "logged in degrees where radians are expected?"),
                  (1.0 / DEG_PER_RAD, "logged in radians where degrees are expected?"),
                  (-1.0, "sign flipped?"),
                  (M_PER_FT, "logged in metres where feet are expected?"))
"""Scale factors with a likely cause."""


def _hint(scale: float, factors: tuple[tuple[float, str], ...] = _KNOWN_FACTORS) -> str:
    for factor, why in factors:
        if abs(scale / factor - 1.0) < 0.1:
            return f" ({why})"
    return ""


def _off(channel: Channel, config: CompatibilityConfig) -> bool:
    """The channel's scale is beyond the tolerance, and beyond its own uncertainty."""
    deviation = abs(channel.scale - 1.0)
    return deviation > config.scale_tolerance and deviation > 3.0 * channel.scale_se


def _shared(factors: list[float], config: CompatibilityConfig) -> float | None:
    """The factor every one of ``factors`` shares (within 5 %), when it is off; None otherwise."""
    factor = float(np.median(factors))
    if factor <= 0 or abs(factor - 1.0) <= config.scale_tolerance:
        return None
    return factor if all(abs(f / factor - 1.0) < 0.05 for f in factors) else None


def _channel_problem(head: str, name: str, c: Channel, config: CompatibilityConfig) -> str | None:
    if _off(c, config):
        return (f"{head} ({name}): column {c.column}: reads {c.scale:.4g} +- {c.scale_se:.2g} times what the other "
                f"columns imply (1 +- {config.scale_tolerance:g} expected)" + _hint(c.scale))
    if abs(c.time_shift_s) > config.max_time_shift_s:
        return (f"{head} ({name}): column {c.column}: {'lags' if c.time_shift_s > 0 else 'leads'} the other columns "
                f"by {abs(c.time_shift_s):.2f} s (at most {config.max_time_shift_s:g} s)")
    limit = getattr(config, _BIAS_LIMITS[c.column])
    if abs(c.bias) > limit and abs(c.bias) > 3.0 * c.bias_se:
        return (f"{head} ({name}): column {c.column}: bias {c.bias:+.3g} +- {c.bias_se:.2g} {_BIAS_UNITS[c.column]} "
                f"(at most {limit:g})")
    return None


def _swapped(observations: FloatArray, config: CompatibilityConfig, result: Check) -> str | None:
    """The pair of rate columns whose exchange makes the rates check fit (no channel off, half the residual)."""
    for a, b in ((0, 1), (1, 2), (0, 2)):
        swapped = observations.copy()
        i, j = _RATE_COLUMNS[a][1], _RATE_COLUMNS[b][1]
        swapped[:, [i, j]] = swapped[:, [j, i]]
        again = _rates_check(swapped, config, np.zeros(1))
        if again.residual_ratio < 0.5 * result.residual_ratio and not any(_off(c, config) for c in again.channels):
            return f"{_RATE_COLUMNS[a][0]} and {_RATE_COLUMNS[b][0]}"
    return None


def _residual_problem(head: str, result: Check, config: CompatibilityConfig) -> list[str]:
    if result.residual_ratio <= config.max_residual_ratio:
        return []
    columns = ", ".join(c.column for c in result.channels)
    return [f"{head} ({result.name}): columns {columns} do not fit the other columns: residual "
            f"{result.residual_ratio:.0%} of the signal (at most {config.max_residual_ratio:.0%})"]


def problems(where: str, observations: FloatArray, result: Compatibility, config: CompatibilityConfig) -> list[str]:
    """One line per inconsistency of ``result`` (the check of ``observations``), each naming the check, the
    column and the estimate; empty when the columns tell one story. A wrong time base, swapped rates and
    airspeed in other units are named as such; the load factor is not judged once P, Q or the airspeed is wrong
    (it is reconstructed from them)."""
    rates, velocity, load = result.check("rates"), result.check("velocity"), result.check("load_factor")
    head = f"{where}: compatibility"
    base = _shared([1.0 / c.scale for c in rates.channels] + [c.scale for c in velocity.channels], config)
    if base is not None:
        return [f"{head}: column t_s: attitudes and positions change {base:.3g}x as fast as the rates and airspeed "
                f"say: the time base is off by a factor of {1.0 / base:.3g}"]
    lines = [line for c in rates.channels if (line := _channel_problem(head, "rates", c, config))]
    lines += [] if lines else _residual_problem(head, rates, config)
    if lines:
        pair = _swapped(observations, config, rates)
        lines = [f"{head} (rates): columns {pair}: swapped (exchanged, they fit the attitudes' rates)"] if pair \
            else lines
    airspeed = _shared([c.scale for c in velocity.channels], config)
    if airspeed is not None:
        lines.append(f"{head} (velocity): column vt_fps: reads {1.0 / airspeed:.3g} times what the positions and "
                     "altitude imply" + _hint(1.0 / airspeed, ((KNOTS_PER_FPS, "logged in knots where ft/s is "
                                                                 "expected?"),
                                                                (M_PER_FT, "logged in m/s where ft/s is expected?"))))
    else:
        found = [line for c in velocity.channels if (line := _channel_problem(head, "velocity", c, config))]
        lines += found or _residual_problem(head, velocity, config)
    if not any(column in line for line in lines for column in ("p_rps", "q_rps", "vt_fps")):
        found = [line for c in load.channels if (line := _channel_problem(head, "load_factor", c, config))]
        lines += found or _residual_problem(head, load, config)
    return lines


_RESIDUAL_UNITS = {"rates": "rad/s", "velocity": "ft/s", "load_factor": "g"}
"""The unit of each check's residual."""


def markdown(results: dict[str, Compatibility], refused: dict[str, list[str]]) -> str:
    """The compatibility table of every file (``results`` by file name, ``refused``: each file's problem lines):
    per check its residual, per channel its scale, bias and time shift with their standard errors."""
    lines = ["| file | check | residual RMS | residual / signal | column | scale | bias | time shift s |",
             "|---|---|---|---|---|---|---|---|"]
    for name, result in results.items():
        for c in result.checks:
            for i, ch in enumerate(c.channels):
                head = (f"| {name} | {c.name} | {c.residual_rms:.3g} {_RESIDUAL_UNITS[c.name]} | "
                        f"{c.residual_ratio:.2%} |") if i == 0 else "| | | | |"
                lines.append(f"{head} {ch.column} | {ch.scale:.4f} ± {ch.scale_se:.2g} | "
                             f"{ch.bias:+.3g} ± {ch.bias_se:.2g} {_BIAS_UNITS[ch.column]} | {ch.time_shift_s:+.3f} |")
    verdicts = [f"- {name}: " + ("; ".join(line.split(": compatibility", 1)[-1].lstrip(" :") for line in refused[name])
                                 if refused.get(name) else "consistent") for name in results]
    return "\n".join([*lines, "", *verdicts, ""])
