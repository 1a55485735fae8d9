"""Portable math kernels: every entry point runs with them, the opt-out is named, and a small pipeline gives the
same bytes whatever instruction sets the machine offers beyond the portable level."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from conftest import BIN, TINY_PROFILE, project_copy, run_cmd

from pilotcore import kernels

HAS_AVX512 = "avx512f" in (Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else "")
OTHER_CPU = {"NUMBA_CPU_NAME": "haswell", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "PILOT_WORKERS": "2"}
"""What one machine can vary toward another CPU under the portable mode: numba compiling for a CPU without
AVX-512, MKL told it has AVX2 at most, and the maneuvers in two processes instead of one."""


def _pilot(*args: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / "pilot"), *args], capture_output=True, text=True, check=False,
                          env={**os.environ, **env})


@pytest.mark.unit
def test_this_test_process_runs_on_the_portable_kernels() -> None:
    assert kernels.portable()
    assert all(os.environ[name] == value for name, value in kernels.PORTABLE_ENV.items())
    assert torch.backends.cpu.get_cpu_capability() in ("AVX2", "DEFAULT")
    from numpy._core._multiarray_umath import __cpu_features__

    assert not __cpu_features__["X86_V4"]


@pytest.mark.unit
def test_a_pilot_process_takes_the_portable_settings_even_when_its_parent_did_not() -> None:
    """The stage commands of dvc.yaml are ``pilot`` commands: started from an environment without the settings
    (or with conflicting ones), the process still runs on the portable kernels, and says so."""
    bare = {k: v for k, v in os.environ.items() if k not in kernels.PORTABLE_ENV}
    done = subprocess.run([str(BIN / "pilot"), "kernels", "--json"], capture_output=True, text=True, check=False,
                          env={**bare, "ONEDNN_MAX_CPU_ISA": "AVX512_CORE_AMX", "MKL_CBWR": "AUTO"})
    assert done.returncode == 0, done.stderr
    described = json.loads(done.stdout)
    assert described["mode"] == "portable" and described["env"] == kernels.PORTABLE_ENV
    assert described["torch_capability"] in ("AVX2", "DEFAULT") and described["numpy_avx512"] is False
    assert described["cpu"] and described["torch_threads"] >= 1


@pytest.mark.unit
def test_native_kernels_are_an_opt_out_and_a_typo_is_one_line() -> None:
    native = _pilot("kernels", "--json", PILOT_KERNELS="native")
    assert native.returncode == 0 and json.loads(native.stdout)["mode"] == "native"
    if HAS_AVX512:
        assert json.loads(native.stdout)["torch_capability"] == "AVX512"
    bad = _pilot("kernels", PILOT_KERNELS="fast")
    assert bad.returncode == 2 and "PILOT_KERNELS: expected one of portable, native, got 'fast'" in bad.stderr
    assert "Traceback" not in bad.stderr


_FIT = """
import hashlib, numpy as np, torch
from pilotcore.learn import bc
from pilotcore.learn.policy import N_FEATURES, CompositeLSTMPolicy, PolicyArchitecture
arch = PolicyArchitecture(window=20, encoder_hidden=32, encoder_layers=1, decoder_hidden=16, head_hidden=(32,))
rng = np.random.default_rng(0)
w = bc.Windows(rng.random((512, 20, N_FEATURES)), rng.random((512, 4)), [])
torch.manual_seed(0)
model = CompositeLSTMPolicy(arch, np.zeros(N_FEATURES), np.ones(N_FEATURES))
bc.fit(model, w, bc.Windows(w.inputs[:128], w.targets[:128], []),
       bc.BCConfig(architecture=arch, epochs=2, batch_size=64, threads=1))
print(hashlib.sha256(b"".join(v.numpy().tobytes() for v in model.state_dict().values())).hexdigest())
"""


def _fit_hash(**env: str) -> str:
    done = subprocess.run([sys.executable, "-c", _FIT], capture_output=True, text=True, check=False,
                          env={**os.environ, **env})
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip()


@pytest.mark.integration
def test_behaviour_cloning_gives_one_answer_under_the_portable_kernels_and_another_natively() -> None:
    """The check can fail: on a CPU with AVX-512 the native kernels train other weights than the portable ones
    (what a change of CPU did), while the portable weights stay put when the machine looks like another CPU."""
    portable = _fit_hash()
    assert _fit_hash(**OTHER_CPU) == portable
    if HAS_AVX512:
        assert _fit_hash(PILOT_KERNELS="native") != portable


def _outputs(lock: Path) -> dict[str, str]:
    """Every output of dvc.lock: path -> its hash (md5 of a file, of a directory's listing)."""
    stages = yaml.safe_load(lock.read_text())["stages"]
    return {out["path"]: out["md5"] for stage in stages.values() for out in stage.get("outs", [])}


@pytest.mark.system
def test_a_small_pipeline_gives_the_same_bytes_when_the_machine_looks_like_another_cpu(
        prefect_harness, repo_root: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The whole DVC pipeline on a tiny profile, twice: once as it runs here, once with every stage forced to run
    again on what this machine can change toward another CPU (:data:`OTHER_CPU`); every output in dvc.lock,
    models, metrics and Rerun recordings included, has the same hash."""
    from prefect.settings import PREFECT_API_URL

    project = project_copy(repo_root, tmp_path)
    raw = yaml.safe_load((project / "params.yaml").read_text())
    for section, values in TINY_PROFILE.items():
        raw[section] = {**raw[section], **values}
    (project / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "PILOT_WORKERS": "1",
           "PREFECT_API_URL": str(PREFECT_API_URL.value())}
    run_cmd([str(BIN / "dvc"), "pull", "-q", "datasets.dvc"], project)
    results = []
    for extra, force in (({}, []), (OTHER_CPU, ["--force"])):
        done = subprocess.run([str(BIN / "dvc"), "repro", *force], cwd=project, env={**env, **extra},
                              capture_output=True, text=True, timeout=1200)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
        results.append(_outputs(project / "dvc.lock"))
    assert any(path.endswith(".rrd") or path.startswith("recordings") for path in results[0])
    assert results[0] == results[1], {k: (v, results[1].get(k)) for k, v in results[0].items()
                                      if results[1].get(k) != v}
