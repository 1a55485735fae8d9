"""Data tier: the data-compatibility check refuses columns that pass every range check but tell another story than
the rest (units, signs, swaps, lags, biases, the time base), in one line naming the column; it refuses no shipped
demonstration and no flight of the synthetic pilot (integration tier).

The corpus is cut from a shipped Split-S and a shipped chandelle, the way such files reach us: one column in
plausible but wrong units or conventions (Klein & Morelli, *Aircraft System Identification*, ch. 10).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow.parquet as pq
import pytest

from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.recording import record
from pilotcore.data import compatibility
from pilotcore.data.demos import Limits, read_demo, validate, write_demo
from pilotcore.data.schema import OBSERVATION_COLUMNS, ObsIndex
from pilotcore.stages.project import ProjectParams, load_params
from pilotcore.units import DEG_PER_RAD, KNOTS_PER_FPS, M_PER_FT

FloatArray = npt.NDArray[np.float64]
REPO = Path(__file__).resolve().parents[1]
DEMOS = {"split_s": "split_s_vt750_h15000.parquet", "chandelle": "chandelle_vt750_h15000.parquet"}
"""The shipped demonstrations (datasets/demos) the corpus is cut from."""
LATE_S = 0.3
"""How late a lagging column reads, s (six samples at 0.05 s; the check allows 0.12 s)."""
RATE_BIAS_RPS = 0.05
"""The bias added to a rate column, rad/s (the check allows 0.02 rad/s)."""
TIME_FACTOR = 2.0
"""The factor a wrong time base is off by."""


@dataclass(frozen=True)
class Wrong:
    """One way a demonstration's column goes wrong, and what its one refusal line must say."""

    name: str
    """The test id."""
    change: Callable[[FloatArray], FloatArray]
    """The corrupted copy of a (K, 18) observation array."""
    columns: tuple[str, ...]
    """The column (both columns, for a swap) the line must name."""
    cause: str
    """A phrase the line must contain (its estimate's likely cause)."""


def _scaled(index: ObsIndex, factor: float) -> Callable[[FloatArray], FloatArray]:
    def change(obs: FloatArray) -> FloatArray:
        out = obs.copy()
        out[:, index] *= factor
        return out
    return change


def _swapped(a: ObsIndex, b: ObsIndex) -> Callable[[FloatArray], FloatArray]:
    def change(obs: FloatArray) -> FloatArray:
        out = obs.copy()
        out[:, [a, b]] = obs[:, [b, a]]
        return out
    return change


def _late(index: ObsIndex, late_s: float) -> Callable[[FloatArray], FloatArray]:
    """The column reads at t what it read at t - late_s (held at its first value before that)."""
    def change(obs: FloatArray) -> FloatArray:
        out = obs.copy()
        t = obs[:, ObsIndex.T_S]
        out[:, index] = np.interp(t - late_s, t, obs[:, index])
        return out
    return change


def _biased(index: ObsIndex, bias: float) -> Callable[[FloatArray], FloatArray]:
    def change(obs: FloatArray) -> FloatArray:
        out = obs.copy()
        out[:, index] += bias
        return out
    return change


RATES = {"p": ObsIndex.P_RPS, "q": ObsIndex.Q_RPS, "r": ObsIndex.R_RPS}
TIME_BASE = Wrong("t_s times 2", _scaled(ObsIndex.T_S, TIME_FACTOR), ("t_s",),
                  f"the time base is off by a factor of {TIME_FACTOR:g}")
WRONGS: list[Wrong] = [
    *(Wrong(f"{n} in deg per s", _scaled(i, DEG_PER_RAD), (f"{n}_rps",), "logged in degrees")
      for n, i in RATES.items()),
    *(Wrong(f"{n} sign flipped", _scaled(i, -1.0), (f"{n}_rps",), "sign flipped") for n, i in RATES.items()),
    Wrong("q and r swapped", _swapped(ObsIndex.Q_RPS, ObsIndex.R_RPS), ("q_rps", "r_rps"), "swapped"),
    Wrong("p and r swapped", _swapped(ObsIndex.P_RPS, ObsIndex.R_RPS), ("p_rps", "r_rps"), "swapped"),
    Wrong("p and q swapped", _swapped(ObsIndex.P_RPS, ObsIndex.Q_RPS), ("p_rps", "q_rps"), "swapped"),
    Wrong("airspeed in knots", _scaled(ObsIndex.VT_FPS, KNOTS_PER_FPS), ("vt_fps",), "knots"),
    Wrong("altitude in metres", _scaled(ObsIndex.H_FT, M_PER_FT), ("h_ft",), "metres"),
    Wrong("north in metres", _scaled(ObsIndex.PN_FT, M_PER_FT), ("pn_ft",), "metres"),
    Wrong("east in metres", _scaled(ObsIndex.PE_FT, M_PER_FT), ("pe_ft",), "metres"),
    Wrong("nz sign flipped", _scaled(ObsIndex.NZ_G, -1.0), ("nz_g",), "sign flipped"),
    *(Wrong(f"{n} late", _late(i, LATE_S), (f"{n}_rps",), "lags the other columns") for n, i in RATES.items()),
    Wrong("nz late", _late(ObsIndex.NZ_G, LATE_S), ("nz_g",), "lags the other columns"),
    *(Wrong(f"{n} bias", _biased(i, RATE_BIAS_RPS), (f"{n}_rps",), "bias +") for n, i in RATES.items()),
    TIME_BASE,
]
RANGE_FIRST = {("split_s", "p in deg per s"): "|p| reaches 37.5 deg/s",
               ("split_s", "q in deg per s"): "|q| reaches 23.8 deg/s",
               ("chandelle", "p in deg per s"): "|p| reaches 37.9 deg/s"}
"""Corpus files the range check refuses before the compatibility check sees them (beyond ``max_rate_rps``, 10)."""


def _file_name(demo: str, wrong: Wrong) -> str:
    return f"{demo}-{wrong.name.replace(' ', '_')}.parquet"


def _observations(path: Path) -> FloatArray:
    """The (K, 18) observations of a demonstration file, read without validating it."""
    table = pq.read_table(path)
    return np.column_stack([table.column(c).to_numpy().astype(np.float64) for c in OBSERVATION_COLUMNS])


def _named(columns: tuple[str, ...]) -> str:
    """How a refusal line names its column(s): ``column q_rps:``, ``columns q_rps and r_rps:``."""
    return f"column {columns[0]}:" if len(columns) == 1 else f"columns {' and '.join(columns)}:"


def _estimates(result: compatibility.Compatibility) -> str:
    return "; ".join(f"{c.column} scale {c.scale:.4g} +- {c.scale_se:.2g} bias {c.bias:+.3g} +- {c.bias_se:.2g} "
                     f"shift {c.time_shift_s:+.3f} s" for check in result.checks for c in check.channels)


@pytest.fixture(scope="module")
def project() -> ProjectParams:
    return load_params(REPO / "params.yaml")


@pytest.fixture(scope="module")
def limits(project: ProjectParams) -> Limits:
    return project.demos.limits()


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory, limits: Limits) -> Path:
    """The folder of every wrong file, one per (demonstration, wrong) pair."""
    folder = tmp_path_factory.mktemp("compatibility-corpus")
    for demo, name in DEMOS.items():
        observations, metadata = read_demo(REPO / "datasets" / "demos" / name, limits)
        for wrong in WRONGS:
            path = folder / _file_name(demo, wrong)
            write_demo(wrong.change(observations), path, path.stem, metadata)
    return folder


PAIRS = [pytest.param(demo, wrong, id=f"{demo}-{wrong.name}") for demo in DEMOS for wrong in WRONGS]
"""Every (demonstration, wrong) pair."""


@pytest.mark.data
@pytest.mark.parametrize(("demo", "wrong"), PAIRS)
def test_compatibility_names_the_wrong_column_in_one_line(corpus: Path, limits: Limits, demo: str,
                                                          wrong: Wrong) -> None:
    """On the observations themselves, whatever the range check says of the file."""
    path = corpus / _file_name(demo, wrong)
    observations = _observations(path)
    result = compatibility.check(observations, limits.compatibility)
    lines = compatibility.problems(str(path), observations, result, limits.compatibility)
    assert len(lines) == 1, f"{lines}\n{_estimates(result)}"
    assert lines[0].startswith(f"{path}: compatibility")
    assert _named(wrong.columns) in lines[0] and wrong.cause in lines[0], f"{lines[0]}\n{_estimates(result)}"


@pytest.mark.data
@pytest.mark.parametrize(("demo", "wrong"), PAIRS)
def test_wrong_file_passes_every_range_check_and_is_refused_in_one_line(corpus: Path, limits: Limits, demo: str,
                                                                        wrong: Wrong) -> None:
    path = corpus / _file_name(demo, wrong)
    unchecked = dataclasses.replace(limits, compatibility=dataclasses.replace(limits.compatibility, enabled=False))
    lines = validate(path, limits)
    if wrong is TIME_BASE:  # the sample-rate check refuses it first, naming t_s
        assert validate(path, unchecked) == lines
        assert len(lines) == 1 and lines[0].startswith(f"{path}: column t_s row 1: wrong sample rate"), lines
        return
    if (demo, wrong.name) in RANGE_FIRST:  # beyond max_rate_rps: the range check refuses it first, naming it
        assert validate(path, unchecked) == lines
        [column] = wrong.columns
        assert len(lines) == 1 and lines[0].startswith(f"{path}: column {column} row ") and "outside" in lines[0]
        return
    assert validate(path, unchecked) == [], "a range check refuses it: not a consistent-looking file"
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"{path}: compatibility") and _named(wrong.columns) in lines[0], lines


@pytest.mark.data
def test_validate_command_refuses_the_whole_corpus_in_one_line_per_file(corpus: Path) -> None:
    files = sorted(corpus.glob("*.parquet"))
    assert len(files) == len(DEMOS) * len(WRONGS)
    done = subprocess.run([sys.executable, "-m", "flows.cli", "demos", "validate", str(corpus), "--params",
                           str(REPO / "params.yaml")], cwd=REPO, capture_output=True, text=True, timeout=300,
                          check=False)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stdout + done.stderr
    lines = done.stderr.splitlines()
    assert sorted(line.split(": ", 1)[0] for line in lines) == [str(f) for f in files], done.stderr
    assert done.stdout == f"0 of {len(files)} files valid\n"


@pytest.mark.data
@pytest.mark.parametrize("profile", [None, "params-t38.yaml"], ids=["params", "params-t38"])
def test_no_shipped_demonstration_is_refused(profile: str | None) -> None:
    limits = load_params(REPO / "params.yaml", profile and REPO / profile).demos.limits()
    files = sorted([*(REPO / "datasets" / "demos").glob("*.parquet"), *(REPO / "datasets" / "demos-t38").glob(
        "*.parquet")])
    assert len(files) == 12, "run `dvc pull datasets.dvc` (make test does)"
    assert limits.compatibility.enabled
    assert [line for path in files for line in validate(path, limits)] == []


@pytest.mark.data
@pytest.mark.parametrize("demo", list(DEMOS))
def test_a_clean_demo_fits_with_unit_scales_and_no_time_shifts(limits: Limits, demo: str) -> None:
    observations, _ = read_demo(REPO / "datasets" / "demos" / DEMOS[demo], limits)
    result = compatibility.check(observations, limits.compatibility)
    channels = [c for check in result.checks for c in check.channels]
    assert [c.column for c in channels] == ["p_rps", "q_rps", "r_rps", "pn_ft", "pe_ft", "h_ft", "nz_g"]
    assert all(abs(c.scale - 1.0) < 0.05 and abs(c.time_shift_s) < 0.05 for c in channels), _estimates(result)


@pytest.mark.data
@pytest.mark.parametrize("demo", list(DEMOS))
def test_q_in_degrees_per_second_fits_a_scale_of_degrees_per_radian(corpus: Path, limits: Limits,
                                                                    demo: str) -> None:
    wrong = next(w for w in WRONGS if w.name == "q in deg per s")
    result = compatibility.check(_observations(corpus / _file_name(demo, wrong)), limits.compatibility)
    q = next(c for c in result.check("rates").channels if c.column == "q_rps")
    assert q.scale == pytest.approx(DEG_PER_RAD, rel=0.02), _estimates(result)


@pytest.mark.data
@pytest.mark.parametrize("demo", list(DEMOS))
@pytest.mark.parametrize("rate", list(RATES))
def test_a_rate_bias_is_estimated(corpus: Path, limits: Limits, demo: str, rate: str) -> None:
    wrong = next(w for w in WRONGS if w.name == f"{rate} bias")
    result = compatibility.check(_observations(corpus / _file_name(demo, wrong)), limits.compatibility)
    channel = next(c for c in result.check("rates").channels if c.column == f"{rate}_rps")
    assert channel.bias == pytest.approx(RATE_BIAS_RPS, abs=0.1 * RATE_BIAS_RPS), _estimates(result)


TRIMS = 20
"""Random trims the synthetic pilot flies."""


@pytest.mark.integration
def test_no_flight_of_the_synthetic_pilot_is_refused(project: ProjectParams, limits: Limits) -> None:
    """20 trims drawn in 600-900 ft/s, 10,000-20,000 ft, Split-S and chandelle in turn, on the target."""
    rng = np.random.default_rng(7)
    vts, hs = rng.uniform(600.0, 900.0, TRIMS), rng.uniform(10_000.0, 20_000.0, TRIMS)
    config, completed, refused = limits.compatibility, 0, []
    for i, (vt, h) in enumerate(zip(vts, hs, strict=True)):
        maneuver = ("split_s", "chandelle")[i % 2]
        flight, _ = record(make_aircraft("target", project.fleet), maneuver, float(vt), float(h),
                           project.demos.pilot, project.demos.seed + i, project.demos.sample_dt_s)
        if not flight.assessment.completed:
            continue
        completed += 1
        where = f"{maneuver} at {vt:.0f} ft/s {h:.0f} ft"
        result = compatibility.check(flight.table, config)
        refused += [f"{line} [{_estimates(result)}]" for line in compatibility.problems(where, flight.table, result,
                                                                                         config)]
    assert completed >= 15, f"{completed} of {TRIMS} flights completed"
    assert refused == [], "\n".join(refused)
