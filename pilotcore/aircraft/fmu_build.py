"""Build the Stevens & Lewis F-16 as a compiled FMI 2.0 Co-Simulation FMU, offline, with the machine's C compiler.

The source FMU lives in ``infra/fmu/f16``: ``modelDescription.xml`` and ``sources/f16_model.c`` (the model of
:mod:`pilotcore.aircraft.f16` in C, operation for operation, plus the FMI 2.0 functions). Nothing generated is
kept there: at build time this module writes two C headers into the build folder,

- ``f16_tables.h``: the aerodynamic and engine tables of :mod:`pilotcore.aircraft.tables` and the unit constants
  of :mod:`pilotcore.units`, each double written by ``repr`` (the shortest text that reads back to the same bits),
  so the C model cannot drift from the Python one;
- ``f16_variables.h``: value references, names, causalities and start values of ``modelDescription.xml``, so
  the C code and the model description cannot disagree,

compiles ``binaries/<platform>/pilotcore_f16.so`` with ``gcc -shared -fPIC -O2 -ffp-contract=off -std=c99`` (no
fast-math: the flights equal the Python model's to rounding) against the FMI 2.0 headers that ship with fmpy,
and zips model description, sources and binary into the ``.fmu``.
"""

from __future__ import annotations

import importlib.util
import shutil
import struct
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from pilotcore import units
from pilotcore.aircraft import tables
from pilotcore.aircraft.params import N_DESIGN_PARAMS, AircraftParams, ParamIndex
from pilotcore.data.io import atomic_path
from pilotcore.errors import PilotcoreError

MODEL_IDENTIFIER = "pilotcore_f16"
"""The FMU's ``modelIdentifier``: the name of its shared library and of its C functions' prefix."""
SOURCE_DIR = Path(__file__).resolve().parents[2] / "infra" / "fmu" / "f16"
"""The source FMU: ``modelDescription.xml`` and ``sources/``."""
DEFAULT_FMU_PATH = Path("build") / "fmu" / "f16.fmu"
"""Where the repository keeps the built FMU (relative to the repository root; not committed)."""

C_FLAGS = ("-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fno-fast-math", "-std=c99", "-Wall", "-Wextra")
"""Compiler flags: no fused multiply-add and no fast-math, so every operation rounds as numba's does."""

_TABLES: dict[str, tuple[npt.NDArray[np.float64], tuple[int, ...]]] = {
    "F16_DAMP": (tables.DAMP_TABLE, (9, 12)),
    "F16_CX": (tables.CX_TABLE, (5, 12)),
    "F16_CZ": (tables.CZ_TABLE, (12,)),
    "F16_CM": (tables.CM_TABLE, (5, 12)),
    "F16_CL": (tables.CL_TABLE, (7, 12)),
    "F16_CN": (tables.CN_TABLE, (7, 12)),
    "F16_DLDA": (tables.DLDA_TABLE, (7, 12)),
    "F16_DLDR": (tables.DLDR_TABLE, (7, 12)),
    "F16_DNDA": (tables.DNDA_TABLE, (7, 12)),
    "F16_DNDR": (tables.DNDR_TABLE, (7, 12)),
    "F16_IDLE_THRUST": (tables.IDLE_THRUST_TABLE, (6, 6)),
    "F16_MIL_THRUST": (tables.MIL_THRUST_TABLE, (6, 6)),
    "F16_MAX_THRUST": (tables.MAX_THRUST_TABLE, (6, 6)),
}
"""C name -> (table, the shape the C model's clamped cells index into)."""

_CAUSALITIES = ("parameter", "input", "output")
"""The causalities the C model knows, in the order of its ``F16_PARAMETER``, ``F16_INPUT``, ``F16_OUTPUT``."""


@dataclass(frozen=True)
class Variable:
    """One scalar variable of ``modelDescription.xml``."""

    name: str
    """Variable name, as a host sets or gets it."""
    value_reference: int
    """FMI value reference (an index into the C instance's array of reals)."""
    causality: str
    """``parameter``, ``input`` or ``output``."""
    start: float | None
    """Start value (None for outputs)."""


def read_variables(model_description: Path) -> list[Variable]:
    """The Real scalar variables of a model description, checked for what the C model relies on.

    Raises :class:`PilotcoreError` naming the file when the value references are not ``0 .. n-1`` in order, a
    variable is not Real, a causality is unknown, or a parameter or input has no start value.
    """
    root = ET.parse(model_description).getroot()
    found: list[Variable] = []
    for i, element in enumerate(root.iter("ScalarVariable")):
        name = element.get("name", "")
        real = element.find("Real")
        causality = element.get("causality", "local")
        start = None if real is None or real.get("start") is None else float(real.get("start", ""))
        problem = ""
        if real is None:
            problem = "is not a Real variable"
        elif element.get("valueReference") != str(i):
            problem = f"has valueReference {element.get('valueReference')}, expected {i} (its position)"
        elif causality not in _CAUSALITIES:
            problem = f"has causality '{causality}', expected one of {', '.join(_CAUSALITIES)}"
        elif causality != "output" and start is None:
            problem = "has no start value"
        if problem:
            raise PilotcoreError(f"{model_description}: variable '{name}' {problem}")
        found.append(Variable(name, i, causality, start))
    return found


def check_parameter_starts(variables: list[Variable], model_description: Path) -> None:
    """Every design parameter must start at the default of :class:`AircraftParams` (the same F-16 by default)."""
    defaults = AircraftParams()
    starts = {v.name: v.start for v in variables}
    for index in list(ParamIndex)[:N_DESIGN_PARAMS]:
        name = index.name.lower()
        expected = float(getattr(defaults, name))
        if name not in starts:
            raise PilotcoreError(f"{model_description}: parameter '{name}' is missing")
        if starts[name] != expected:
            raise PilotcoreError(
                f"{model_description}: parameter '{name}' starts at {starts[name]!r}, AircraftParams has {expected!r}"
            )


def _c_double(value: float) -> str:
    if not np.isfinite(value):
        raise PilotcoreError(f"cannot write the non-finite value {value!r} into the FMU's C header")
    text = repr(float(value))
    return text if any(c in text for c in ".en") else text + ".0"


def _c_array(name: str, table: npt.NDArray[np.float64]) -> str:
    dims = "".join(f"[{n}]" for n in table.shape)
    if table.ndim == 1:
        body = ", ".join(_c_double(v) for v in table)
        return f"static const double {name}{dims} = {{{body}}};"
    rows = ",\n".join("    {" + ", ".join(_c_double(v) for v in row) + "}" for row in table)
    return f"static const double {name}{dims} = {{\n{rows}\n}};"


def tables_header() -> str:
    """``f16_tables.h``: the tables of :mod:`pilotcore.aircraft.tables` and the unit constants, as exact doubles."""
    parts = [
        "/* Generated by pilotcore.aircraft.fmu_build from pilotcore/aircraft/tables.py and pilotcore/units.py;",
        "   do not edit. Every double is written by Python's repr, which reads back to the same bits. */",
        "#ifndef F16_TABLES_H",
        "#define F16_TABLES_H",
        "",
        f"#define F16_DEG_PER_RAD {_c_double(units.DEG_PER_RAD)}",
        f"#define F16_RAD_PER_DEG {_c_double(units.RAD_PER_DEG)}",
        f"#define F16_N_ALPHA {tables.CZ_TABLE.size}",
        f"#define F16_N_THRUST_ALT {tables.MIL_THRUST_TABLE.shape[1]}",
        "",
    ]
    for name, (table, shape) in _TABLES.items():
        if table.shape != shape:
            raise PilotcoreError(f"pilotcore.aircraft.tables: {name} has shape {table.shape}, the C model indexes "
                                 f"{shape}")
        parts += [_c_array(name, table), ""]
    parts.append("#endif")
    return "\n".join(parts) + "\n"


def variables_header(variables: list[Variable], guid: str) -> str:
    """``f16_variables.h``: the GUID and, by value reference, the variables' macros, names, causalities, starts."""
    n = len(variables)
    lines = [
        "/* Generated by pilotcore.aircraft.fmu_build from modelDescription.xml; do not edit. */",
        "#ifndef F16_VARIABLES_H",
        "#define F16_VARIABLES_H",
        "",
        f'#define F16_GUID "{guid}"',
        f"#define F16_N_VARIABLES {n}",
        "enum { " + ", ".join(f"F16_{c.upper()} = {i}" for i, c in enumerate(_CAUSALITIES)) + " };",
        "",
    ]
    lines += [f"#define F16_VR_{v.name.upper()} {v.value_reference}" for v in variables]
    names = ",\n".join(f'    "{v.name}"' for v in variables)
    causalities = ", ".join(f"F16_{v.causality.upper()}" for v in variables)
    starts = ",\n".join(f"    {_c_double(0.0 if v.start is None else v.start)}  /* {v.name} */" for v in variables)
    lines += [
        "",
        f"static const char *const f16_variable_names[{n}] = {{\n{names}\n}};",
        f"static const int f16_causality[{n}] = {{{causalities}}};",
        f"static const double f16_start[{n}] = {{\n{starts}\n}};",
        "",
        "#endif",
    ]
    return "\n".join(lines) + "\n"


def fmi_include_dir() -> Path:
    """The folder of the FMI 2.0 C headers (``fmi2Functions.h`` ...) that ship with fmpy."""
    spec = importlib.util.find_spec("fmpy")
    if spec is None or not spec.submodule_search_locations:
        raise PilotcoreError("fmpy is not installed: its FMI 2.0 C headers are needed to compile the FMU")
    include = Path(next(iter(spec.submodule_search_locations))) / "c-code"
    if not (include / "fmi2Functions.h").is_file():
        raise PilotcoreError(f"{include}: fmpy's FMI 2.0 headers (fmi2Functions.h) are missing")
    return include


def platform_folder() -> tuple[str, str]:
    """FMI 2.0 binary folder and shared-library suffix of this machine (``linux64``, ``.so``)."""
    bits = struct.calcsize("P") * 8
    if sys.platform.startswith("linux"):
        return f"linux{bits}", ".so"
    if sys.platform == "darwin":
        return f"darwin{bits}", ".dylib"
    raise PilotcoreError(f"building the F-16 FMU is supported on Linux and macOS, not on {sys.platform}")


def compile_binary(build_dir: Path, sources: list[str], library: Path, compiler: str = "gcc") -> None:
    """Compile ``sources`` (names in ``build_dir``) into the shared ``library``.

    Runs in ``build_dir`` with relative names so the binary does not record the temporary folder. Raises
    :class:`PilotcoreError` with one line naming the compiler and its first error line.
    """
    executable = shutil.which(compiler)
    if executable is None:
        raise PilotcoreError(f"{compiler}: C compiler not found on PATH (needed to build the F-16 FMU)")
    command = [executable, *C_FLAGS, f"-I{fmi_include_dir()}", "-o", str(library), *sources, "-lm"]
    done = subprocess.run(command, cwd=build_dir, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        lines = [line.strip() for line in (done.stderr or done.stdout).splitlines() if line.strip()]
        first = next((line for line in lines if "error" in line.lower()), lines[0] if lines else "no output")
        raise PilotcoreError(f"{compiler} failed to compile the F-16 FMU (exit {done.returncode}): {first}")


def _zip(folder: Path, target: Path) -> None:
    """Zip ``folder`` into ``target`` with fixed timestamps and sorted names (same inputs, same archive)."""
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(p for p in folder.rglob("*") if p.is_file()):
            info = zipfile.ZipInfo(path.relative_to(folder).as_posix(), date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, path.read_bytes())


def assemble_source_fmu(fmu_dir: Path, source_dir: Path = SOURCE_DIR) -> list[str]:
    """Lay out the FMU's tree in ``fmu_dir`` (model description, sources, generated headers); the C file names."""
    model_description = source_dir / "modelDescription.xml"
    variables = read_variables(model_description)
    check_parameter_starts(variables, model_description)
    root = ET.parse(model_description).getroot()
    guid = root.get("guid", "")
    co_simulation = root.find("CoSimulation")
    identifier = None if co_simulation is None else co_simulation.get("modelIdentifier")
    if identifier != MODEL_IDENTIFIER:
        raise PilotcoreError(f"{model_description}: CoSimulation modelIdentifier is {identifier!r}, the library is "
                             f"built as {MODEL_IDENTIFIER!r}")
    sources = fmu_dir / "sources"
    sources.mkdir(parents=True)
    shutil.copy2(model_description, fmu_dir / "modelDescription.xml")
    c_files = sorted(p.name for p in (source_dir / "sources").glob("*.c"))
    for path in sorted((source_dir / "sources").iterdir()):
        if path.suffix in (".c", ".h"):
            shutil.copy2(path, sources / path.name)
    (sources / "f16_tables.h").write_text(tables_header())
    (sources / "f16_variables.h").write_text(variables_header(variables, guid))
    return c_files


def build_f16_fmu(out: Path, compiler: str = "gcc", source_dir: Path = SOURCE_DIR) -> Path:
    """Build the compiled Co-Simulation FMU at ``out`` (e.g. ``build/fmu/f16.fmu``) and return ``out``.

    :param out: the ``.fmu`` to write; written atomically (a temporary file beside it, then renamed), so a reader
        never sees half an FMU and a failed build leaves the previous one in place.
    :param compiler: the C compiler to call (gcc or a compatible one such as clang).
    :param source_dir: the source FMU (``modelDescription.xml`` and ``sources/``).
    """
    folder, suffix = platform_folder()
    with tempfile.TemporaryDirectory(prefix="pilotcore-fmu-") as tmp:
        fmu_dir = Path(tmp) / "fmu"
        c_files = assemble_source_fmu(fmu_dir, source_dir)
        binaries = fmu_dir / "binaries" / folder
        binaries.mkdir(parents=True)
        library = (binaries / f"{MODEL_IDENTIFIER}{suffix}").resolve()
        compile_binary(fmu_dir / "sources", c_files, library, compiler)
        with atomic_path(out) as staging:
            _zip(fmu_dir, staging)
            staging.chmod(0o644)  # a build product others read (the temporary file is created owner-only)
    return out
