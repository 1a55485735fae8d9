"""Seeds as DVC experiments: one ``dvc exp run --temp`` per seed, each named ``seed-<n>``, and their metrics
read back from the experiments' git refs (what ``dvc exp show`` lists).

Every learning seed of ``params.yaml`` (``bc``, ``cdagger``, ``tl``, ``adapt``) is set to the same value; the
evaluation's seed (``evaluate.seed``) stays, so every seed is judged from the same trims and starts. A seed whose
experiment already exists on the current commit is not run again: an interrupted sweep resumes with the seeds it
had not finished.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import platform
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import psutil

from pilotcore import kernels
from pilotcore.data.io import atomic_path, write_json
from pilotcore.errors import PilotcoreError
from pilotcore.stages import seeds as seeds_stage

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


KERNELS = {
    "native": {kernels.MODE_VARIABLE: "native"},
    "avx2": {kernels.MODE_VARIABLE: "native", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2",
             "OPENBLAS_CORETYPE": "Haswell"},
}
"""Kernel sets other than the portable default, for a run that measures what they move: ``native``, this CPU's
own fastest kernels; ``avx2``, native kernels limited to AVX2 (oneDNN, MKL, OpenBLAS), as on a CPU without AVX-512
or AMX. Both round differently from the portable kernels, as another CPU's native kernels do."""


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


PIPELINE_INPUTS = ("params.yaml", "dvc.yaml", "datasets.dvc", "pilotcore", "flows")
"""What a seed's experiment depends on: two commits equal here run the same pipeline (docs may differ)."""


def _seeded_commits(repo: Path, depth: int = 100) -> list[str]:
    """Commits of HEAD's history (newest first, ``depth`` back) that have ``seed-<n>`` experiments."""
    seeded = {"".join(ref.split("/")[2:4]) for ref in _git("for-each-ref", "--format=%(refname)", "refs/exps/",
                                                          cwd=repo).split()
              if len(ref.split("/")) == 5 and ref.split("/")[4].startswith(PREFIX)}
    return [sha for sha in _git("rev-list", f"--max-count={depth}", "HEAD", cwd=repo).split() if sha in seeded]


def _same_pipeline(repo: Path, a: str, b: str) -> bool:
    return subprocess.run(["git", "diff", "--quiet", a, b, "--", *PIPELINE_INPUTS], cwd=repo,
                          check=False).returncode == 0


def seed_metrics(repo: Path = Path("."), seeds: list[int] | None = None,
                 kernels: str = "") -> tuple[str, dict[int, dict[str, Any]]]:
    """The newest commit of HEAD's history that the seeds ran on and seed -> {stage: its metrics JSON} of its
    ``seed-<n>`` experiments (only ``seeds`` when given; one that is missing is an error naming the command that
    makes it). A seed run on an older commit that runs the same pipeline (equal :data:`PIPELINE_INPUTS`; a commit
    of documentation between the seeds) counts as run on the newest."""
    commits = _seeded_commits(repo)
    commit = commits[0] if commits else None
    suffix = f"-{kernels}" if kernels else ""
    refs: dict[int, str] = {}
    for older in (c for c in commits if commit and _same_pipeline(repo, commit, c)):
        for name, ref in experiment_refs(repo, older).items():
            number = name[len(PREFIX) : len(name) - len(suffix)]
            if name.startswith(PREFIX) and name.endswith(suffix) and number.isdigit():
                refs.setdefault(int(number), ref)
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


def seeds_payload(wanted: list[int], commit: str, runs: dict[int, dict[str, Any]], ran: list[dict[str, Any]],
                  kernel_set: str = "", repo: Path = Path(".")) -> dict[str, Any]:
    """``reports/seeds.json`` of ``pilot seeds`` (:func:`pilotcore.stages.seeds.payload`): the seeds, the commit
    and the runs of :func:`seed_metrics` and :func:`run_seeds`, today's date and this machine, and (``kernel_set``,
    a key of :data:`KERNELS`) the first seed's experiment on those kernels. ``reports/seeds.md`` and the README's
    block are generated from it alone (:func:`pilotcore.stages.seeds.write_report`)."""
    other = seed_metrics(repo, wanted[:1], kernel_set)[1] if kernel_set else None
    return seeds_stage.payload(wanted, commit, runs, ran, date=datetime.date.today().isoformat(),
                               machine=kernels.describe(), kernels=kernel_set, other=other)


STAGE_LINE = re.compile(r"^\s*(running stage|stage) '([^':]+)'", re.IGNORECASE)
"""DVC's announcement of a stage: ``Running stage 'bc':`` or ``Stage 'trim' didn't change, skipping``."""


def machine() -> dict[str, Any]:
    """What ran it: the CPU model, its cores, the memory, the OS and Python (for a run's record)."""
    return {"cpu": kernels.cpu_model(), "cores": os.cpu_count() or 1,
            "memory_gib": round(psutil.virtual_memory().total / 2**30, 1),
            "system": f"{platform.system()} {platform.release()}", "python": platform.python_version()}


class PeakMemory:
    """The peak of the summed resident memory of a process and all its children, sampled every ``every_s``."""

    def __init__(self, pid: int, every_s: float = 1.0) -> None:
        self.pid, self.every_s, self.peak_bytes = pid, every_s, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        try:
            root = psutil.Process(self.pid)
        except psutil.NoSuchProcess:
            return
        while not self._stop.is_set():
            total = 0
            with contextlib.suppress(psutil.Error):
                for proc in [root, *root.children(recursive=True)]:
                    with contextlib.suppress(psutil.Error):
                        total += proc.memory_info().rss
            self.peak_bytes = max(self.peak_bytes, total)
            self._stop.wait(self.every_s)

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        return self.peak_bytes


def stage_times(events: list[tuple[float, str, bool]], end: float) -> list[dict[str, Any]]:
    """Per stage in the order DVC ran them: whether it ran (False: unchanged, taken from the cache) and its wall
    time, from the moments DVC announced each stage (``events``: (time, stage, ran)) to the next or ``end``."""
    rows = []
    for i, (at, stage, ran) in enumerate(events):
        until = events[i + 1][0] if i + 1 < len(events) else end
        rows.append({"stage": stage, "ran": ran, "wall_s": round(until - at, 1)})
    return rows


def run_profile(overlay: Path, seed: int, out: Path, settings: list[str], repo: Path = Path("."),
                command: str = "") -> dict[str, Any]:
    """The pipeline on a profile (``settings``: its ``-S key=value`` options, :func:`flows.cli` ``profile``) with
    every learning seed set to ``seed``, as the temporary DVC experiment ``<profile>-seed-<seed>``; its output
    streamed, each stage's wall time and the peak memory of the whole process tree measured. Its tables
    (``reports/results.md``) and metrics are copied from the experiment into ``out`` with ``run.md``/``run.json``:
    the command, the machine, the commit, the wall time, the peak memory and the per-stage times."""
    name = f"{overlay.stem.removeprefix('params-')}-seed-{seed}"
    seeded = [arg for section in SEEDED_SECTIONS for arg in ("-S", f"{section}.seed={seed}")]
    argv = [sys.executable, "-m", "dvc", "exp", "run", "--temp", "--name", name, *settings, *seeded]
    commit = _git("rev-parse", "HEAD", cwd=repo).strip()
    print(f"[profile] {name}: dvc exp run --temp on {commit[:7]}", file=sys.stderr, flush=True)
    started_at, start = time.strftime("%Y-%m-%d %H:%M:%S %Z"), time.perf_counter()
    process = subprocess.Popen(argv, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    memory = PeakMemory(process.pid)
    events: list[tuple[float, str, bool]] = []
    assert process.stdout is not None
    for line in process.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        found = STAGE_LINE.search(line)
        if found:
            stage, ran = found.group(2), found.group(1).lower() == "running stage"
            if not events or events[-1][1] != stage:
                events.append((time.perf_counter(), stage, ran))
    code = process.wait()
    end = time.perf_counter()
    peak = memory.stop()
    wall = end - start
    if code:
        raise PilotcoreError(f"{name}: dvc exp run failed (exit {code}) after {wall / 60:.1f} min; nothing written "
                             f"to {out} (the stages it finished are in DVC's run cache: run it again to resume)")
    record = {"profile": str(overlay), "seed": seed, "experiment": name, "commit": commit,
              "command": command or " ".join(["dvc", "exp", "run", "--temp", "--name", name, *settings, *seeded]),
              "started": started_at, "wall_s": round(wall, 1), "peak_memory_gib": round(peak / 2**30, 2),
              "machine": machine(), "kernels": kernels.describe(),
              "torch_threads": os.environ.get("PILOT_TORCH_THREADS", ""),
              "stages": stage_times(events, end)}
    write_run(record, out, repo)
    print(f"[profile] {name}: done in {wall / 60:.1f} min, peak memory {peak / 2**30:.2f} GiB; {out}",
          file=sys.stderr, flush=True)
    return record


def write_run(record: dict[str, Any], out: Path, repo: Path = Path(".")) -> None:
    """The experiment's tables and metrics (from its git ref on the commit it ran on) and the run's record
    into ``out``: ``results.md``, ``metrics/``, ``run.json``, ``run.md``."""
    name, commit = record["experiment"], record["commit"]
    ref = experiment_refs(repo, commit).get(name)
    if ref is None:
        raise PilotcoreError(f"{name}: no experiment of that name on {commit[:7]} (`dvc exp show` lists them)")
    record["experiment_ref"] = ref
    record["stages"] = [{**row, "wall_s": row["wall_s"] if row["ran"] else 0.0} for row in record["stages"]]
    for stage in STAGE_METRICS:
        with contextlib.suppress(PilotcoreError):
            text = _git("show", f"{ref}:metrics/{stage}.json", cwd=repo)
            with atomic_path(out / "metrics" / f"{stage}.json") as tmp:
                tmp.write_text(text)
    with atomic_path(out / "results.md") as tmp:
        tmp.write_text(_git("show", f"{ref}:reports/results.md", cwd=repo))
    write_json(record, out / "run.json")
    with atomic_path(out / "run.md") as tmp:
        tmp.write_text(run_markdown(record))


def run_markdown(record: dict[str, Any]) -> str:
    """A run's record as a page: command, machine, wall time, peak memory, per-stage times."""
    m = record["machine"]
    lines = [f"# {record['experiment']}", "",
             f"- command: `{record['command']}`",
             f"- profile: `{record['profile']}`, learning seed {record['seed']} (`bc`, `cdagger`, `tl`, `adapt`)",
             f"- commit: `{record['commit'][:12]}`; DVC experiment `{record['experiment_ref']}`",
             f"- machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, {m['system']}, Python {m['python']}",
             f"- started {record['started']}; wall time {record['wall_s'] / 60:.1f} min ({record['wall_s']:.0f} s); "
             + (f"peak memory {record['peak_memory_gib']:.2f} GiB (resident, the whole process tree)"
                if record.get("peak_memory_gib") is not None else "peak memory not measured"),
             *([f"- {record['note']}"] if record.get("note") else []), "",
             "| stage | ran | wall time |", "|---|---|---|"]
    for row in record["stages"]:
        lines.append(f"| {row['stage']} | {'yes' if row['ran'] else 'no (unchanged, from the cache)'} | "
                     f"{row['wall_s'] / 60:.1f} min |")
    lines += ["", "Tables: [results.md](results.md); metrics: [metrics/](metrics/).", ""]
    return "\n".join(lines)
