"""Throughput of the source model against JSBSim's f16 (and, given one, an FMU target), in the same process.

Each source batch size is stepped one call per step from Python, as an environment steps it, with RK4 at
``dt_s`` and the actuators on; JSBSim is stepped the way a target backend would (four command writes and
twelve state reads per step through property nodes). Best of three repeats of at least ``min_seconds``.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pilotcore.aircraft.fmu_backend import FmuAircraft, FmuParams
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, TargetParams
from pilotcore.aircraft.params import AircraftParams
from pilotcore.aircraft.source import SourceAircraft, normalise_controls
from pilotcore.aircraft.trim import TrimResult, trim
from pilotcore.errors import ConfigError
from pilotcore.maneuvers.reference import PAPER_TRIM

JSBSIM_STATE_PROPERTIES = (
    "velocities/vt-fps",
    "aero/alpha-rad",
    "aero/beta-rad",
    "attitude/phi-rad",
    "attitude/theta-rad",
    "attitude/psi-rad",
    "velocities/p-rad_sec",
    "velocities/q-rad_sec",
    "velocities/r-rad_sec",
    "position/h-sl-ft",
    "position/from-start-neu-n-ft",
    "accelerations/Nz",
)
JSBSIM_COMMAND_PROPERTIES = (
    "fcs/throttle-cmd-norm",
    "fcs/elevator-cmd-norm",
    "fcs/aileron-cmd-norm",
    "fcs/rudder-cmd-norm",
)


def _best_rate(run_steps: Callable[[int], None], steps_per_call: int, min_seconds: float) -> float:
    """Best calls-per-second over three repeats, each at least ``min_seconds`` long."""
    run_steps(max(1, steps_per_call // 10))  # warm caches and the JIT dispatch
    best = 0.0
    for _ in range(3):
        calls, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < min_seconds:
            run_steps(steps_per_call)
            calls += steps_per_call
        best = max(best, calls / elapsed)
    return best


def _replicated_trim(base: TrimResult, n: int) -> TrimResult:
    return TrimResult(
        states=np.repeat(base.states, n, axis=0),
        controls=np.repeat(base.controls, n, axis=0),
        converged=np.repeat(base.converged, n),
        residual=np.repeat(base.residual, n),
        reasons=base.reasons * n,
        params=np.repeat(base.params, n, axis=0),
    )


def bench_source(
    params: AircraftParams, batch_sizes: Sequence[int], min_seconds: float, dt_s: float = 0.01
) -> list[dict[str, Any]]:
    """Aircraft-steps per second of the source model for each batch size (with peak RSS so far)."""
    base = trim(params, *PAPER_TRIM)
    base.require_all()
    rows = []
    for n in sorted(batch_sizes):
        aircraft = SourceAircraft(params, dt_s)
        aircraft.reset(_replicated_trim(base, n))
        commands = normalise_controls(np.repeat(base.controls, n, axis=0), aircraft.param_matrix)

        def run_steps(k: int, aircraft: SourceAircraft = aircraft, commands: np.ndarray = commands) -> None:
            for _ in range(k):
                aircraft.step(commands)

        calls_per_s = _best_rate(run_steps, max(1, 20_000 // n), min_seconds)
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        rows.append({"n": n, "aircraft_steps_per_s": calls_per_s * n, "peak_rss_mb": peak_mb})
    return rows


def new_jsbsim(model: str, vt_fps: float, h_ft: float) -> Any:
    """A quiet, trimmed JSBSim instance of ``model`` with surface commands (``fcs/fbw-override=1``)."""
    os.environ.setdefault("JSBSIM_DEBUG", "0")
    import jsbsim

    fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir())
    fdm.load_model(model)
    fdm["ic/h-sl-ft"] = h_ft
    fdm["ic/vt-fps"] = vt_fps
    fdm["ic/terrain-elevation-ft"] = -1000.0
    if model == "f16":
        fdm["fcs/fbw-override"] = 1
    fdm["propulsion/set-running"] = -1
    fdm.run_ic()
    fdm["simulation/do_simple_trim"] = 1
    return fdm


def bench_jsbsim(model: str, min_seconds: float) -> dict[str, Any]:
    """Steps per second of one JSBSim instance with backend-style I/O per step."""
    fdm = new_jsbsim(model, *PAPER_TRIM)
    pm = fdm.get_property_manager()
    reads = [pm.get_node(p) for p in JSBSIM_STATE_PROPERTIES]
    writes = [pm.get_node(p) for p in JSBSIM_COMMAND_PROPERTIES]
    held = [node.get_double_value() for node in writes]

    def run_steps(k: int) -> None:
        for _ in range(k):
            for node, value in zip(writes, held, strict=True):
                node.set_double_value(value)
            fdm.run()
            for node in reads:
                node.get_double_value()

    rate = _best_rate(run_steps, 2_000, min_seconds)
    return {"model": model, "n": 1, "aircraft_steps_per_s": rate, "dt_s": fdm.get_delta_t()}


def _interface_rate(aircraft: Any, n: int, min_seconds: float) -> float:
    """Aircraft-steps/s of ``n`` instances of a backend through pilotcore's interface (``step`` then
    ``observation``, one call each per step) from the paper's trim."""
    aircraft.reset_to(np.full(n, PAPER_TRIM[0]), np.full(n, PAPER_TRIM[1]))
    commands = aircraft.trim_commands

    def run_steps(k: int) -> None:
        for _ in range(k):
            aircraft.step(commands)
            aircraft.observation()

    return _best_rate(run_steps, max(1, 500 // n), min_seconds) * n


def bench_jsbsim_interface(model: str, batch_sizes: Sequence[int], min_seconds: float) -> list[dict[str, Any]]:
    """JSBSim through pilotcore's target interface (JSBSimAircraft.step, one call per step), per batch size."""
    return [{"model": model, "n": n,
             "aircraft_steps_per_s": _interface_rate(JSBSimAircraft(TargetParams(model=model)), n, min_seconds)}
            for n in batch_sizes]


def bench_fmu_interface(fmu: str, batch_sizes: Sequence[int], min_seconds: float) -> list[dict[str, Any]]:
    """An FMU target through pilotcore's interface (FmuAircraft.step, one call per step), per batch size."""
    rows = []
    for n in batch_sizes:
        aircraft = FmuAircraft(FmuParams.from_mapping({"model": f"fmu:{fmu}"}, "--fmu"))
        rows.append({"fmu": fmu, "n": n, "dt_s": aircraft.dt_s,
                     "aircraft_steps_per_s": _interface_rate(aircraft, n, min_seconds)})
        aircraft.close()
    return rows


_COLD_START = (
    "import time; t0 = time.perf_counter(); import numpy as np; "
    "from pilotcore.aircraft import f16; from pilotcore.aircraft.params import AircraftParams; "
    "x = np.zeros((1, 16)); x[0, 0] = 500.0; u = np.zeros((1, 4)); "
    "p = f16.params_matrix(AircraftParams().as_vector(), 1); "
    "f16.step_serial(x, u, p, 0.01, 1, f16.new_work(1), np.zeros(1)); "
    "f16.step_parallel(x, u, p, 0.01, 1, f16.new_work(1), np.zeros(1)); "
    "print(time.perf_counter() - t0)"
)


def process_start_seconds() -> dict[str, float]:
    """Wall time of two fresh processes that import the model and take one step (JIT cache warm after one)."""
    times = []
    for _ in range(2):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", _COLD_START], check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return {"first_process_s": times[0], "second_process_s": times[1]}


def bench_sim(
    params: AircraftParams, batch_sizes: Sequence[int], min_seconds: float, models: Sequence[str] = ("f16",),
    fmu: str = "",
) -> dict[str, Any]:
    """The ``pilot bench sim --json`` object; with ``fmu``, that FMU through :class:`FmuAircraft` at N = 1 and 16
    beside JSBSim through :class:`JSBSimAircraft` and the source, all in this run."""
    start = process_start_seconds()
    source = bench_source(params, batch_sizes, min_seconds)
    jsb = [bench_jsbsim(model, min_seconds) for model in models]
    interface = bench_jsbsim_interface(models[0], (1, 16), min_seconds)
    reference = jsb[0]["aircraft_steps_per_s"]
    single = next((r for r in source if r["n"] == 1), None)
    return {
        "source": source,
        "jsbsim": jsb,
        "jsbsim_interface": interface,
        "fmu_interface": bench_fmu_interface(fmu, (1, 16), min_seconds) if fmu else [],
        "best_ratio_vs_jsbsim": max(r["aircraft_steps_per_s"] for r in source) / reference,
        "n1_ratio_vs_jsbsim": None if single is None else single["aircraft_steps_per_s"] / reference,
        "process_start": start,
        "cpu_count": os.cpu_count(),
    }



@dataclass(frozen=True)
class BenchConfig:
    """``pilot bench sim`` settings."""

    batch_sizes: tuple[int, ...] = (1, 64, 1024, 4096, 16384)
    """Numbers of source aircraft stepped together, one measurement each."""
    min_seconds: float = 1.0
    """Measure each size for at least this many seconds (best of three repeats)."""

    def validate(self, where: str) -> None:
        for i, n in enumerate(self.batch_sizes):
            if n < 1:
                raise ConfigError(f"{where}.batch_sizes[{i}]: must be >= 1, got {n}")
        if self.min_seconds <= 0.0:
            raise ConfigError(f"{where}.min_seconds: must be > 0, got {self.min_seconds!r}")
