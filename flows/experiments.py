"""Seeds as DVC experiments: one ``dvc exp run --temp`` per seed, each named ``seed-<n>``, and their metrics
read back from the experiments' git refs (what ``dvc exp show`` lists).

Every learning seed of ``params.yaml`` (``bc``, ``cdagger``, ``tl``, ``adapt``) is set to the same value; the
evaluation's seed (``evaluate.seed``) stays, so every seed is judged from the same trims and starts. A seed whose
experiment already exists on the current commit is not run again: an interrupted sweep resumes with the seeds it
had not finished.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from pilotcore.errors import PilotcoreError

SEEDED_SECTIONS = ("bc", "cdagger", "tl", "adapt")
STAGE_METRICS = ("bc", "cdagger", "dagger", "tl", "adapt")
PREFIX = "seed-"


def _git(*args: str, cwd: Path) -> str:
    result = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=False)
    if result.returncode:
        raise PilotcoreError(f"git {' '.join(args)}: {result.stderr.strip() or 'failed'}")
    return result.stdout


def experiment_refs(repo: Path = Path("."), commit: str = "HEAD") -> dict[str, str]:
    """Experiment name -> git ref of every DVC experiment whose baseline is ``commit``."""
    sha = _git("rev-parse", commit, cwd=repo).strip()
    listed = _git("for-each-ref", "--format=%(refname)", f"refs/exps/{sha[:2]}/{sha[2:]}/", cwd=repo)
    return {ref.rsplit("/", 1)[1]: ref for ref in listed.split()}


def latest_seeded_commit(repo: Path = Path("."), depth: int = 100) -> str | None:
    """The newest commit of HEAD's history (``depth`` commits back) with ``seed-<n>`` experiments: the seeds
    stay readable after later commits (documentation, the applied results) until the pipeline is run again."""
    seeded = set()
    for ref in _git("for-each-ref", "--format=%(refname)", "refs/exps/", cwd=repo).split():
        parts = ref.split("/")  # refs/exps/<sha[:2]>/<sha[2:]>/<name>
        if len(parts) == 5 and parts[4].startswith(PREFIX):
            seeded.add(parts[2] + parts[3])
    return next((sha for sha in _git("rev-list", f"--max-count={depth}", "HEAD", cwd=repo).split()
                 if sha in seeded), None)


KERNELS = {"avx2": {"ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "OPENBLAS_CORETYPE": "Haswell"}}
"""Kernel sets another CPU would run: the math libraries (oneDNN for torch's LSTMs and matrix products, MKL,
OpenBLAS for numpy) limited to AVX2, as on a CPU without AVX-512 or AMX. They round differently from this
CPU's own kernels, as another CPU does, so a run with them measures what a change of CPU does to the results."""


def seed_name(seed: int, kernels: str = "") -> str:
    return f"{PREFIX}{seed}" + (f"-{kernels}" if kernels else "")


def run_seeds(seeds: list[int], repo: Path = Path("."), extra: tuple[str, ...] = (),
              kernels: str = "") -> list[dict[str, Any]]:
    """``dvc exp run --temp`` for every seed not yet run on this commit, one after another, its output streamed;
    ``extra``: more ``-S name=value`` settings for every seed. ``kernels`` (a key of :data:`KERNELS`): then the
    first seed again with every stage re-run (``--force``) on those math kernels, as ``seed-<n>-<kernels>``.
    Returns per run its name, whether it ran, and its wall time."""
    if kernels and kernels not in KERNELS:
        raise PilotcoreError(f"--kernels: unknown '{kernels}'; known: {', '.join(KERNELS)}")
    runs = [(seed, "") for seed in seeds] + ([(seeds[0], kernels)] if kernels and seeds else [])
    done = experiment_refs(repo)
    out = []
    for i, (seed, kernel_set) in enumerate(runs, 1):
        env = {**os.environ, **KERNELS.get(kernel_set, {})}
        name = seed_name(seed, kernel_set)
        if name in done:
            print(f"[seeds] {i}/{len(runs)} {name}: already run on this commit, kept", file=sys.stderr, flush=True)
            out.append({"seed": seed, "experiment": name, "ran": False, "wall_s": 0.0})
            continue
        settings = [arg for section in SEEDED_SECTIONS for arg in ("-S", f"{section}.seed={seed}")]
        settings += [arg for value in extra for arg in ("-S", value)]
        print(f"[seeds] {i}/{len(runs)} {name}: dvc exp run --temp", file=sys.stderr, flush=True)
        start = time.perf_counter()
        force = ["--force"] if kernel_set else []
        result = subprocess.run([sys.executable, "-m", "dvc", "exp", "run", "--temp", *force, "--name", name,
                                 *settings], cwd=repo, env=env, check=False)
        wall = time.perf_counter() - start
        if result.returncode:
            raise PilotcoreError(f"seed {seed}: dvc exp run failed (exit {result.returncode}) after {wall:.0f} s; "
                                 "the seeds before it are kept, run again to resume")
        print(f"[seeds] {name}: done in {wall / 60:.1f} min", file=sys.stderr, flush=True)
        out.append({"seed": seed, "experiment": name, "ran": True, "wall_s": wall})
    return out


def seed_metrics(repo: Path = Path("."), seeds: list[int] | None = None,
                 kernels: str = "") -> tuple[str, dict[int, dict[str, Any]]]:
    """The commit the seeds ran on (:func:`latest_seeded_commit`) and seed -> {stage: its metrics JSON} of its
    ``seed-<n>`` experiments (only ``seeds`` when given; one that is missing is an error naming the command that
    makes it)."""
    commit = latest_seeded_commit(repo)
    suffix = f"-{kernels}" if kernels else ""
    refs = {}
    for name, ref in (experiment_refs(repo, commit) if commit else {}).items():
        number = name[len(PREFIX) : len(name) - len(suffix)]
        if name.startswith(PREFIX) and name.endswith(suffix) and number.isdigit():
            refs[int(number)] = ref
    wanted = sorted(refs) if seeds is None else seeds
    missing = [s for s in wanted if s not in refs]
    if missing or not wanted:
        raise PilotcoreError(f"no experiment for seed(s) {missing or 'any'}{suffix} on this commit or its parents; run "
                             "`make seeds` (or `pilot seeds --seeds ...`) first")
    out: dict[int, dict[str, Any]] = {}
    for seed in wanted:
        out[seed] = {}
        for stage in STAGE_METRICS:
            try:
                out[seed][stage] = json.loads(_git("show", f"{refs[seed]}:metrics/{stage}.json", cwd=repo))
            except PilotcoreError:
                continue  # a stage the pipeline does not have
    return commit or "", out
