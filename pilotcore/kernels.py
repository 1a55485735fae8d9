"""Portable math: the math libraries held to one code path on every x86-64 CPU with AVX2 and FMA, Intel or AMD.

Every learned number (the policy weights, C-DAgger's choices, TD3's actor) depends on how the math libraries round,
and by default each library picks its kernels from the CPU it finds: oneMKL by vendor (its AVX-512 paths on Intel,
its AVX2 ones on AMD), torch's own kernels, oneDNN's and numpy's by instruction set. So a fresh clone on another
CPU computed other weights from behaviour cloning on. In the portable mode (the default) :data:`PORTABLE_ENV` is
put into the environment when pilotcore is first imported, before torch or numpy load; :func:`hold_torch`
then holds torch to the settings it reads at run time (fixed thread counts come from ``params.yaml``). What each
setting changes, measured: ``docs/reproducibility.md``.

``PILOT_KERNELS=native`` is the opt-out: every library on this CPU's own fastest kernels, as before, and results
that hold for this CPU type only.
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path
from typing import Any

from pilotcore.errors import ConfigError, PilotcoreError

MODE_VARIABLE = "PILOT_KERNELS"
"""Environment variable choosing the math kernels: ``portable`` (the default) or ``native``."""
MODES = ("portable", "native")

PORTABLE_ENV: dict[str, str] = {
    # oneMKL's conditional numerical reproducibility: COMPATIBLE is the one branch Intel documents as giving the
    # same results on Intel and non-Intel CPUs (the AVX2 branch is Intel-only). torch's Linear layers, TD3's MLPs.
    "MKL_CBWR": "COMPATIBLE",
    "MKL_DYNAMIC": "FALSE",
    # torch's own vector kernels (elementwise, reductions, Adam): AVX2 on every CPU, not AVX-512 where present.
    "ATEN_CPU_CAPABILITY": "avx2",
    # oneDNN, torch's LSTMs forward and backward: AVX2 code on every CPU.
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    # numpy's SIMD loops: exp, log1p and arctan round differently in their AVX-512 versions (measured).
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    # OpenBLAS (numpy's matrix products) on its Haswell kernels, whatever CPU it detects.
    "OPENBLAS_CORETYPE": "Haswell",
}
"""The portable settings: variable -> value, each read by its library when it loads."""


def mode() -> str:
    """``portable`` or ``native`` from :data:`MODE_VARIABLE` (unset: portable); anything else is an error."""
    text = os.environ.get(MODE_VARIABLE, "").strip().lower() or "portable"
    if text not in MODES:
        raise ConfigError(f"{MODE_VARIABLE}: expected one of {', '.join(MODES)}, got '{text}'")
    return text


def portable() -> bool:
    return mode() == "portable"


def apply() -> None:
    """Put :data:`PORTABLE_ENV` into the environment (the portable mode) so that the libraries, and every process
    started from this one (DVC stages, Prefect workers), read it when they load; values the user set are replaced,
    since a different one would break the guarantee. In the native mode the portable values a portable parent
    process left in the environment are taken out again (other values of those variables are the user's and stay).
    An invalid mode changes nothing here (:func:`mode` names the error where it is read)."""
    text = os.environ.get(MODE_VARIABLE, "").strip().lower() or "portable"
    if text == "portable":
        os.environ.update(PORTABLE_ENV)
    elif text == "native":
        for name, value in PORTABLE_ENV.items():
            if os.environ.get(name) == value:
                del os.environ[name]


def hold_torch(torch: Any) -> None:
    """What torch reads at run time rather than from the environment. Called by the modules that import torch."""
    if portable() and torch.backends.cpu.get_cpu_capability() not in ("AVX2", "DEFAULT"):
        raise PilotcoreError(f"portable kernels: torch was loaded before pilotcore (its kernels are "
                             f"{torch.backends.cpu.get_cpu_capability()}); import pilotcore first, or set "
                             f"{MODE_VARIABLE}=native")


def bfloat16_allowed() -> bool:
    """bfloat16 autocast only with native kernels: oneDNN's bfloat16 LSTM needs AVX-512 or AMX, and its rounding
    is the CPU's own; the portable mode trains in float32 (cost: ``pilot bench bc``)."""
    return not portable()


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; the platform's processor string elsewhere)."""
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def settings() -> dict[str, Any]:
    """The kernel settings of this process, the same on every machine that runs the same mode: the mode and the
    variables pilotcore sets (for stage metrics, whose bytes must not depend on the machine)."""
    current = mode()
    return {"mode": current, "env": {name: os.environ.get(name, "") for name in PORTABLE_ENV}
            if current == "portable" else {}}


def describe(threads: int | None = None) -> dict[str, Any]:
    """:func:`settings` plus what this machine is and what the libraries took: the CPU model, its core count,
    torch's kernel level and thread count (where torch is loaded), numpy's enabled AVX-512 dispatch (for run
    records, never for stage outputs)."""
    out: dict[str, Any] = {**settings(), "cpu": cpu_model(), "cores": os.cpu_count() or 1}
    torch = sys.modules.get("torch")
    if torch is not None:
        out["torch_capability"] = torch.backends.cpu.get_cpu_capability()
        out["torch_threads"] = torch.get_num_threads() if threads is None else threads
    numpy = sys.modules.get("numpy")
    if numpy is not None:
        from numpy._core._multiarray_umath import __cpu_features__

        out["numpy_avx512"] = bool(__cpu_features__.get("X86_V4", False))
    return out
