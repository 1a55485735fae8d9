"""The target aircraft: JSBSim (PyPI ``jsbsim``) driven only through its inputs and outputs.

A batch of N independent ``FGFDMExec`` instances behind the same interface as the source: reset to trims,
step normalised commands, observe the 18-column table. Default model ``f16`` with ``fcs/fbw-override=1``, so
the inputs are surface commands like the source's. JSBSim's own documentation lists the properties used.

Design parameters are changed without touching JSBSim's shipped files. Mass properties (empty weight, inertia,
CG) the way a designer would: the model's XML is copied into a cache folder with its ``mass_balance`` edited,
and JSBSim loads that copy. Control-surface authority and actuator lag in the backend, between the normalised
command and the model's own command properties, so they apply to any model: an authority below 1 is a smaller
surface (or gearing) — less deflection per unit command and less travel — and a lag is a slower actuator in
series with the model's own. Each instance may carry its own design parameters (one JSBSim model for all), so
one batch can fly the target and its changed versions side by side, each row exactly as if it flew alone.

A trimmed instance can start perturbed (:meth:`JSBSimAircraft.perturb_instances`, drawn by :func:`perturbation`):
its initial condition moved off the trim and re-initialised without trimming again, as the source's
``pilotcore.evaluate.perturb.perturb_start`` moves the source's state.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.errors import ConfigError, TrimError
from pilotcore.settings import from_mapping

FloatArray = npt.NDArray[np.float64]

# Normalised command -> JSBSim property and the sign that maps our convention (the book's) onto JSBSim's:
# positive aileron rolls left in the book and right in JSBSim.
_COMMANDS = (
    ("fcs/throttle-cmd-norm", 1.0),
    ("fcs/elevator-cmd-norm", 1.0),
    ("fcs/aileron-cmd-norm", -1.0),
    ("fcs/rudder-cmd-norm", 1.0),
)
_STATE_PROPERTIES = (
    (ObsIndex.VT_FPS, "velocities/vt-fps"),
    (ObsIndex.ALPHA_RAD, "aero/alpha-rad"),
    (ObsIndex.BETA_RAD, "aero/beta-rad"),
    (ObsIndex.PHI_RAD, "attitude/phi-rad"),
    (ObsIndex.THETA_RAD, "attitude/theta-rad"),
    (ObsIndex.PSI_RAD, "attitude/psi-rad"),
    (ObsIndex.P_RPS, "velocities/p-rad_sec"),
    (ObsIndex.Q_RPS, "velocities/q-rad_sec"),
    (ObsIndex.R_RPS, "velocities/r-rad_sec"),
    (ObsIndex.PN_FT, "position/from-start-neu-n-ft"),
    (ObsIndex.PE_FT, "position/from-start-neu-e-ft"),
    (ObsIndex.H_FT, "position/h-sl-ft"),
    (ObsIndex.NZ_G, "accelerations/Nz"),
)
SURFACE_LIMITS_DEG = (25.0, 21.5, 30.0)
"""Degrees that a normalised command of 1 stands for in the control columns (the f16's travel: 0.436,
0.375 and 0.524 rad), so that source and target tables read alike."""
_SIGNS = np.array([sign for _, sign in _COMMANDS])
_TRIM_TABS = (("fcs/pitch-trim-cmd-norm", 1), ("fcs/roll-trim-cmd-norm", 2), ("fcs/yaw-trim-cmd-norm", 3))
_RATE_ICS = ("ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec")

PERTURB_ALPHA_DEG, PERTURB_PHI_DEG, PERTURB_RATES_RPS = 2.0, 10.0, 0.1
"""Uniform half-widths of a perturbed start: angle of attack, bank, each body rate. The values of
``pilotcore.evaluate.perturb`` (ALPHA_DEG, PHI_DEG, RATES_RPS), restated because the aircraft layer sits below
the evaluation layer and must not import it (the import-linter contract in ``pyproject.toml``)."""


@dataclass(frozen=True)
class TargetParams:
    """A JSBSim aircraft and its design-parameter changes (``params.yaml: aircraft.target``)."""

    model: str = "f16"
    """A model shipped with PyPI jsbsim (f16, f15, T38, A4, ...)."""
    fbw_override: bool = True
    """f16 only: route stick to surfaces (surface commands like the source's) instead of the FBW laws."""
    empty_weight_lbf: float = 0.0
    """0 keeps the model's own; otherwise the new ``mass_balance/emptywt``, lbf."""
    ixx_slugft2: float = 0.0
    """Roll inertia of the empty aircraft, ``mass_balance/ixx``, slug·ft² (0 keeps the model's)."""
    iyy_slugft2: float = 0.0
    """Pitch inertia of the empty aircraft, ``mass_balance/iyy``, slug·ft² (0 keeps the model's)."""
    izz_slugft2: float = 0.0
    """Yaw inertia of the empty aircraft, ``mass_balance/izz``, slug·ft² (0 keeps the model's)."""
    ixz_slugft2: float = 0.0
    """Product of inertia of the empty aircraft, ``mass_balance/ixz``, slug·ft², in the sign convention of the
    model's XML (0 keeps the model's)."""
    cg_aft_in: float = 0.0
    """The empty aircraft's CG moved aft by this many inches (in; negative: forward) from the model's."""
    elevator_authority: float = 1.0
    """Fraction of the model's elevator deflection per unit normalised command (1 keeps the model's): the
    model is commanded ``authority x command``, so both the gain and the travel shrink."""
    aileron_authority: float = 1.0
    """Fraction of the model's aileron deflection per unit normalised command (1 keeps the model's)."""
    rudder_authority: float = 1.0
    """Fraction of the model's rudder deflection per unit normalised command (1 keeps the model's)."""
    actuator_lag_s: float = 0.0
    """Time constant of a first-order lag on the three surface commands, in series with the model's own
    actuators, s (0: none)."""

    def validate(self, where: str) -> None:
        for name in ("empty_weight_lbf", "ixx_slugft2", "iyy_slugft2", "izz_slugft2", "actuator_lag_s"):
            if getattr(self, name) < 0.0:
                raise ConfigError(f"{where}.{name}: must be > 0 (or 0 to keep the model's), got {getattr(self, name)}")
        for name in ("elevator_authority", "aileron_authority", "rudder_authority"):
            if not 0.1 <= getattr(self, name) <= 2.0:
                raise ConfigError(f"{where}.{name}: must be in [0.1, 2] (1 keeps the model's), got "
                                  f"{getattr(self, name)}")
        if abs(self.cg_aft_in) > 24.0:
            raise ConfigError(f"{where}.cg_aft_in: must be within +-24 in of the model's CG, got {self.cg_aft_in}")
        if not (jsbsim_root() / "aircraft" / self.model / f"{self.model}.xml").exists():
            raise ConfigError(f"{where}.model: no JSBSim model '{self.model}' in the installed jsbsim")

    @property
    def changes_mass(self) -> bool:
        return any(getattr(self, n) != 0.0 for n in ("empty_weight_lbf", "ixx_slugft2", "iyy_slugft2",
                                                      "izz_slugft2", "ixz_slugft2", "cg_aft_in"))

    @property
    def authority(self) -> FloatArray:
        """Per command (throttle, elevator, aileron, rudder): the factor from our command to the model's."""
        return np.array([1.0, self.elevator_authority, self.aileron_authority, self.rudder_authority])

    def content_hash(self) -> str:
        """Of the parameters that shape the edited XML copy (the backend-side ones leave it alone)."""
        backend = ("elevator_authority", "aileron_authority", "rudder_authority", "actuator_lag_s")
        payload = json.dumps({k: v for k, v in self.__dict__.items() if k not in backend}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    @classmethod
    def from_mapping(cls, mapping: Any, where: str) -> TargetParams:
        return from_mapping(cls, mapping, where)


def jsbsim_root() -> Path:
    os.environ.setdefault("JSBSIM_DEBUG", "0")
    import jsbsim

    return Path(jsbsim.get_default_root_dir())


def _cache_dir() -> Path:
    return Path(os.environ.get("PILOTCORE_CACHE", Path.home() / ".cache" / "pilotcore")) / "jsbsim"


def _modified_aircraft_path(params: TargetParams) -> Path:
    """A copy of the model folder with its mass_balance edited; returns the folder holding ``aircraft``."""
    target = _cache_dir() / params.content_hash()
    model_dir = target / "aircraft" / params.model
    xml_path = model_dir / f"{params.model}.xml"
    if xml_path.exists():
        return target
    staging = target.with_name(target.name + f".tmp-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(jsbsim_root() / "aircraft" / params.model, staging / "aircraft" / params.model)
    tree = ET.parse(staging / "aircraft" / params.model / f"{params.model}.xml")
    mass = tree.getroot().find("mass_balance")
    if mass is None:
        raise ConfigError(f"jsbsim model {params.model}: no mass_balance section to edit")
    for tag, value in (("emptywt", params.empty_weight_lbf), ("ixx", params.ixx_slugft2),
                       ("iyy", params.iyy_slugft2), ("izz", params.izz_slugft2), ("ixz", params.ixz_slugft2)):
        node = mass.find(tag)
        if value != 0.0 and node is not None:
            node.text = f" {value!r} "
    if params.cg_aft_in != 0.0:
        cg = mass.find("location[@name='CG']")
        x = cg.find("x") if cg is not None and cg.get("unit", "IN") == "IN" else None
        if x is None or not x.text:
            raise ConfigError(f"jsbsim model {params.model}: no CG location in inches to move")
        x.text = f" {float(x.text) + params.cg_aft_in!r} "  # JSBSim's structural x axis points aft
    tree.write(staging / "aircraft" / params.model / f"{params.model}.xml")
    try:
        os.replace(staging, target)  # atomic: another process may have won the race, which is fine
    except OSError:
        shutil.rmtree(staging, ignore_errors=True)
    return target


MASS_TAGS = ("emptywt", "ixx", "iyy", "izz", "ixz")


def model_mass_balance(model: str) -> dict[str, float]:
    """The shipped model's empty weight (lbf) and empty-aircraft inertias (slug ft^2), by XML tag."""
    mass = ET.parse(jsbsim_root() / "aircraft" / model / f"{model}.xml").getroot().find("mass_balance")
    values = {tag: float(node.text) for tag in MASS_TAGS
              if mass is not None and (node := mass.find(tag)) is not None and node.text}
    values.setdefault("ixz", 0.0)  # JSBSim's default where a model (T38) leaves the product of inertia out
    if set(values) != set(MASS_TAGS):
        raise ConfigError(f"jsbsim model {model}: mass_balance lacks {sorted(set(MASS_TAGS) - set(values))}")
    return values


def gross_weight_lbf(params: TargetParams, vt_fps: float = 750.0, h_ft: float = 15000.0) -> float:
    """The aircraft's weight with its fuel and payload as trimmed (``inertia/weight-lbs``)."""
    return float(new_fdm(params, vt_fps, h_ft)["inertia/weight-lbs"])


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """JSBSim's C++ code prints to the process's stdout and stderr even with JSBSIM_DEBUG=0 (a model's notes, a
    failed trim's diagnosis); silenced at the file-descriptor level, so a refusal stays one line."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with open(os.devnull, "w") as null:
        try:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)


def new_fdm(params: TargetParams, vt_fps: float, h_ft: float) -> Any:
    """A quiet, trimmed JSBSim instance with fuel frozen and trim tabs folded into the commands."""
    os.environ.setdefault("JSBSIM_DEBUG", "0")
    import jsbsim

    with _quiet():
        fdm = jsbsim.FGFDMExec(str(jsbsim_root()))
        if params.changes_mass:
            fdm.set_aircraft_path(str(_modified_aircraft_path(params) / "aircraft"))
        fdm.load_model(params.model)
    manager = fdm.get_property_manager()
    missing = [prop for prop, _ in _COMMANDS if not manager.hasNode(prop)]
    if missing:
        raise ConfigError(f"jsbsim:{params.model}: no {', '.join(missing)} (pilotcore flies aircraft with a "
                          "throttle, an elevator, ailerons and a rudder)")
    fdm["ic/h-sl-ft"] = h_ft
    fdm["ic/vt-fps"] = vt_fps
    fdm["ic/psi-true-deg"] = 0.0
    fdm["ic/gamma-deg"] = 0.0
    fdm["ic/terrain-elevation-ft"] = min(0.0, h_ft - 5000.0)  # trimming on the ground fails
    if params.model == "f16":
        fdm["fcs/fbw-override"] = 1 if params.fbw_override else 0
    fdm["propulsion/set-running"] = -1
    with _quiet():
        fdm.run_ic()
        try:
            fdm["simulation/do_simple_trim"] = 1
        except jsbsim.TrimFailureError as exc:
            raise TrimError(f"jsbsim:{params.model}: cannot trim at vt={vt_fps:g} ft/s h={h_ft:g} ft ({exc})") from exc
    fdm["propulsion/fuel_freeze"] = 1
    for tab, command in _TRIM_TABS:  # both in JSBSim's own sign convention
        prop = _COMMANDS[command][0]
        fdm[prop] = fdm[prop] + fdm[tab]
        fdm[tab] = 0.0
    return fdm


def perturbation(seed: int, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The increments of ``n`` perturbed starts drawn from ``seed``, in the order and from the generator that
    ``pilotcore.evaluate.perturb.perturb_start`` draws them for the source, so a seed moves both alike.

    :return: ``alpha_rad`` (n,) within +-2 deg, ``phi_rad`` (n,) within +-10 deg, ``pqr_rps`` (n, 3) within
        +-0.1 rad/s each — the arguments of :meth:`JSBSimAircraft.perturb_instances`.
    """
    rng = np.random.default_rng(seed)
    alpha_rad = np.radians(rng.uniform(-PERTURB_ALPHA_DEG, PERTURB_ALPHA_DEG, n))
    phi_rad = np.radians(rng.uniform(-PERTURB_PHI_DEG, PERTURB_PHI_DEG, n))
    pqr_rps = rng.uniform(-PERTURB_RATES_RPS, PERTURB_RATES_RPS, (n, 3))
    return alpha_rad, phi_rad, pqr_rps


class JSBSimAircraft:
    """N independent JSBSim instances of one target; the same interface as :class:`SourceAircraft`.

    :param params: which model and which design-parameter changes; every instance's unless :meth:`reset_to` or
        :meth:`reset_instances` gives an instance its own (same ``model`` and ``fbw_override``).
    :param dt_s: JSBSim's integration step (the model's default is 1/120 s).
    """

    def __init__(self, params: TargetParams, dt_s: float = 1.0 / 120.0) -> None:
        self.params = params
        self.name = f"jsbsim:{params.model}"
        self.dt_s = float(dt_s)
        self.t_s = 0.0
        self._fdms: list[Any] = []
        self._commands = np.zeros((0, 4))
        self._model_commands = np.zeros((0, 4))
        """What the model is commanded now (our sign convention): authority x our command, lagged."""
        self._writes: list[list[Any]] = []
        self._reads: list[list[Any]] = []
        self._psi = np.zeros(0)
        self._started_s = np.zeros(0)
        """Batch time at which each instance was last trimmed (its time column counts from there)."""
        self._row_params: list[TargetParams] = []
        self._authority = np.zeros((0, 4))
        """Per instance, its :attr:`TargetParams.authority`: our command x this = the model's."""
        self._lag_s = np.zeros(0)
        """Per instance, its actuator lag's time constant, s (0: none)."""
        self._as_trimmed = np.zeros(0, dtype=bool)
        """Per instance: trimmed and neither stepped nor perturbed since (what :meth:`perturb_instances` needs)."""

    @property
    def n(self) -> int:
        return len(self._fdms)

    @property
    def row_params(self) -> list[TargetParams]:
        """Each instance's design parameters (a copy of the list; ``self.params`` where none were given)."""
        return list(self._row_params)

    def reset_to(self, vt_fps: npt.ArrayLike, h_ft: npt.ArrayLike,
                 params: Sequence[TargetParams] | None = None) -> FloatArray:
        """Build and trim one instance per point (wings level); returns the first observation.

        :param params: one :class:`TargetParams` per point, with this aircraft's ``model`` and ``fbw_override``
            (None: ``self.params`` for every point).
        """
        vt, h = np.broadcast_arrays(np.atleast_1d(np.asarray(vt_fps, float)), np.atleast_1d(np.asarray(h_ft, float)))
        n = len(vt)
        row_params = self._params_per_row(params, n)
        self._fdms = [None] * n
        self._writes, self._reads = [[]] * n, [[]] * n
        self._model_commands, self._psi = np.zeros((n, 4)), np.zeros(n)
        self.t_s, self._started_s = 0.0, np.zeros(n)
        self._row_params, self._authority, self._lag_s = [self.params] * n, np.zeros((n, 4)), np.zeros(n)
        self._as_trimmed = np.zeros(n, dtype=bool)
        self._build(range(n), vt, h, row_params)
        self._commands = self._model_commands / self._authority
        return self.observation()

    def reset_instances(self, rows: npt.ArrayLike, vt_fps: npt.ArrayLike, h_ft: npt.ArrayLike,
                        params: Sequence[TargetParams] | None = None) -> None:
        """Build and trim the instances ``rows`` afresh at the points given (the others fly on); their time
        column starts again at 0 and their held command is the new trim's.

        :param params: one :class:`TargetParams` per row, with this aircraft's ``model`` and ``fbw_override``
            (None: ``self.params`` for every row).
        """
        index = np.atleast_1d(np.asarray(rows, dtype=int))
        vt, h = np.broadcast_arrays(np.atleast_1d(np.asarray(vt_fps, float)), np.atleast_1d(np.asarray(h_ft, float)))
        self._build(index, np.broadcast_to(vt, index.shape), np.broadcast_to(h, index.shape),
                    self._params_per_row(params, len(index)))
        self._started_s[index] = self.t_s
        self._commands[index] = self._model_commands[index] / self._authority[index]

    def _params_per_row(self, params: Sequence[TargetParams] | None, n: int) -> list[TargetParams]:
        """``params`` checked against this aircraft: one per row, one JSBSim model for all."""
        if params is None:
            return [self.params] * n
        rows = list(params)
        if len(rows) != n:
            raise ValueError(f"params must hold one TargetParams per instance ({n}), got {len(rows)}")
        for p in rows:
            if (p.model, p.fbw_override) != (self.params.model, self.params.fbw_override):
                raise ConfigError(f"{self.name}: every instance flies model={self.params.model} fbw_override="
                                  f"{self.params.fbw_override}, got model={p.model} fbw_override={p.fbw_override}")
        return rows

    def _build(self, rows: Any, vt: FloatArray, h: FloatArray, params: list[TargetParams]) -> None:
        for i, v, a, p in zip(rows, vt, h, params, strict=True):
            fdm = new_fdm(p, float(v), float(a))
            fdm.set_dt(self.dt_s)
            manager = fdm.get_property_manager()
            self._fdms[i] = fdm
            self._writes[i] = [manager.get_node(prop) for prop, _ in _COMMANDS]
            self._reads[i] = [manager.get_node(prop) for _, prop in _STATE_PROPERTIES]
            self._model_commands[i] = np.array([node.get_double_value() for node in self._writes[i]]) * _SIGNS
            self._row_params[i], self._authority[i], self._lag_s[i] = p, p.authority, p.actuator_lag_s
            self._as_trimmed[i] = True
            self._unwrap_psi_from(i)

    def _unwrap_psi_from(self, i: int) -> None:
        """Start instance ``i``'s heading unwrap at its heading now, in [-pi, pi)."""
        psi = self._reads[i][5].get_double_value()
        self._psi[i] = (psi + np.pi) % (2.0 * np.pi) - np.pi

    def perturb_instances(self, rows: npt.ArrayLike, alpha_rad: npt.ArrayLike, phi_rad: npt.ArrayLike,
                          pqr_rps: npt.ArrayLike) -> None:
        """Start the trimmed instances ``rows`` perturbed: their initial condition is the trim's plus the
        increments, re-initialised without trimming again (call after :meth:`reset_to` or
        :meth:`reset_instances`, before :meth:`step`). Airspeed, altitude, pitch attitude, heading and the
        commands stay the trim's, as on the source, whose ``perturb_start`` adds to alpha with theta held (so
        the flight path tilts down by about the alpha increment); the time column stays 0.

        :param rows: the instances (k,), each trimmed and neither stepped nor perturbed since.
        :param alpha_rad: angle-of-attack increments (k,), rad.
        :param phi_rad: bank-angle increments (k,), rad.
        :param pqr_rps: body-rate increments P, Q, R (k, 3), rad/s (see :func:`perturbation`).
        """
        index = np.atleast_1d(np.asarray(rows, dtype=int))
        if not self._as_trimmed[index].all():
            raise ValueError(f"perturb_instances: rows {index[~self._as_trimmed[index]].tolist()} have been "
                             "stepped or perturbed since their trim (reset them first)")
        alpha = np.broadcast_to(np.asarray(alpha_rad, float), index.shape)
        phi = np.broadcast_to(np.asarray(phi_rad, float), index.shape)
        pqr = np.broadcast_to(np.asarray(pqr_rps, float), (*index.shape, 3))
        for i, d_alpha, d_phi, d_pqr in zip(index, alpha, phi, pqr, strict=True):
            self._perturb(int(i), float(d_alpha), float(d_phi), d_pqr)

    def _perturb(self, i: int, d_alpha_rad: float, d_phi_rad: float, d_pqr_rps: FloatArray) -> None:
        fdm, reads = self._fdms[i], self._reads[i]
        trimmed = {column: node.get_double_value() for (column, _), node in zip(_STATE_PROPERTIES, reads, strict=True)}
        # do_simple_trim leaves the IC as it was given (alpha and theta 0), so the trimmed state is copied in, in
        # an order where each setter keeps what the earlier ones set: altitude before airspeed (which it would
        # rescale were a Mach or calibrated airspeed the last speed set); ic/alpha-rad holds the (level) flight
        # path and turns theta; ic/theta-rad and ic/phi-rad then hold the body velocity, so alpha stays and
        # theta is the trim's, as the source's perturb_start adds to alpha with theta held.
        fdm["ic/h-sl-ft"] = trimmed[ObsIndex.H_FT]
        fdm["ic/vt-fps"] = trimmed[ObsIndex.VT_FPS]
        fdm["ic/psi-true-rad"] = trimmed[ObsIndex.PSI_RAD]
        fdm["ic/alpha-rad"] = trimmed[ObsIndex.ALPHA_RAD] + d_alpha_rad
        fdm["ic/theta-rad"] = trimmed[ObsIndex.THETA_RAD]
        fdm["ic/phi-rad"] = trimmed[ObsIndex.PHI_RAD] + d_phi_rad
        for prop, column, increment in zip(_RATE_ICS, (ObsIndex.P_RPS, ObsIndex.Q_RPS, ObsIndex.R_RPS), d_pqr_rps,
                                           strict=True):
            fdm[prop] = trimmed[column] + float(increment)
        with _quiet():
            fdm.run_ic()
        self._as_trimmed[i] = False
        self._unwrap_psi_from(i)

    @property
    def trim_commands(self) -> FloatArray:
        """Normalised commands that hold the trims (after :meth:`reset_to`)."""
        return self._commands.copy()

    def hold(self, commands: FloatArray) -> None:
        self._commands = np.array(commands, dtype=np.float64).reshape(self.n, 4)

    def step(self, commands: FloatArray, n_steps: int = 1) -> None:
        """Hold the normalised ``commands`` (N, 4) for ``n_steps`` JSBSim steps, each instance through its own
        authority and actuator lag."""
        if commands.shape != (self.n, 4):
            raise ValueError(f"commands must have shape {(self.n, 4)}, got {commands.shape}")
        self.hold(commands)
        wanted = np.clip(commands, [0.0, -1.0, -1.0, -1.0], 1.0) * self._authority * _SIGNS
        lagged = self._lag_s > 0.0
        self._step_straight(np.flatnonzero(~lagged), wanted[~lagged], n_steps)
        if lagged.any():
            self._step_lagged(np.flatnonzero(lagged), wanted[lagged], n_steps)
        self._as_trimmed[:] = False
        self.t_s += self.dt_s * n_steps

    def _step_straight(self, rows: npt.NDArray[np.intp], wanted: FloatArray, n_steps: int) -> None:
        """The instances ``rows`` without a lag: the model commanded ``wanted`` for all ``n_steps``."""
        for i, row in zip(rows, wanted, strict=True):
            for node, value in zip(self._writes[i], row, strict=True):
                node.set_double_value(float(value))
            for _ in range(n_steps):
                self._fdms[i].run()
        self._model_commands[rows] = wanted * _SIGNS

    def _step_lagged(self, rows: npt.NDArray[np.intp], wanted: FloatArray, n_steps: int) -> None:
        """Each JSBSim step moves the surface commands of the instances ``rows`` by the exact discrete
        first-order lag towards ``wanted`` (the throttle goes straight through), each with its own time constant."""
        # One scalar exp per instance, as for a batch of one, so a mixed batch rounds like separate aircraft.
        gain = np.array([1.0 - np.exp(-self.dt_s / lag_s) for lag_s in self._lag_s[rows].tolist()])[:, None]
        lagged = self._model_commands[rows] * _SIGNS
        for _ in range(n_steps):
            lagged[:, 0] = wanted[:, 0]
            lagged[:, 1:] += gain * (wanted[:, 1:] - lagged[:, 1:])
            for i, row in zip(rows, lagged, strict=True):
                for node, value in zip(self._writes[i], row, strict=True):
                    node.set_double_value(float(value))
                self._fdms[i].run()
        self._model_commands[rows] = lagged * _SIGNS

    def observation(self) -> FloatArray:
        obs = np.empty((self.n, N_OBSERVATION_COLUMNS))
        obs[:, ObsIndex.T_S] = self.t_s - self._started_s
        for i, reads in enumerate(self._reads):
            for (column, _), node in zip(_STATE_PROPERTIES, reads, strict=True):
                obs[i, column] = node.get_double_value()
        # JSBSim wraps heading to [0, 2 pi); unwrap against the last observation, as the source integrates it.
        self._psi = self._psi + (obs[:, ObsIndex.PSI_RAD] - self._psi + np.pi) % (2.0 * np.pi) - np.pi
        obs[:, ObsIndex.PSI_RAD] = self._psi
        clipped = np.clip(self._commands, [0.0, -1.0, -1.0, -1.0], 1.0)
        obs[:, ObsIndex.THROTTLE] = clipped[:, 0]
        obs[:, ObsIndex.ELEVATOR_DEG :] = clipped[:, 1:] * SURFACE_LIMITS_DEG
        return obs


def heavier(params: Any, fraction: float, gross_weight_lbf: float, base: dict[str, float]) -> Any:
    """``params`` (a TargetParams) made heavier by ``fraction`` of ``gross_weight_lbf``, on the empty weight,
    with the empty-aircraft inertias (``base``: the model's own) scaled by ``1 + fraction``."""
    import dataclasses

    if fraction == 0.0:
        return params
    scale = 1.0 + fraction
    return dataclasses.replace(params, empty_weight_lbf=base["emptywt"] + fraction * gross_weight_lbf,
                               ixx_slugft2=base["ixx"] * scale, iyy_slugft2=base["iyy"] * scale,
                               izz_slugft2=base["izz"] * scale, ixz_slugft2=base["ixz"] * scale)
