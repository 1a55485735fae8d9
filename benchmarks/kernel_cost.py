"""What the portable math kernels cost against this CPU's native ones, measured in one run: each benchmark in a
fresh process with ``PILOT_KERNELS=native``, then with the portable default, one after the other.

    python benchmarks/kernel_cost.py            # after dvc repro (bench cdagger and adapt read its outputs)

Rows: behaviour-cloning training windows/s of the paper-sized policy (float32 and bfloat16 native, float32
portable: the portable mode has no bfloat16) and of the quick profile's; one C-DAgger iteration of the quick
profile (``pilot bench cdagger``: gain search, evaluation, retraining); residual TD3's environment steps/s with
params.yaml's levers (``pilot bench adapt``, last row). The whole pipeline's wall time is measured apart (two
``make pipeline`` runs; docs/reproducibility.md).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

PILOT = str(Path(sys.executable).parent / "pilot")


def _run(mode: str, *args: str) -> dict[str, Any]:
    env = {**os.environ, "PILOT_KERNELS": mode}
    print(f"[kernel cost] {mode}: pilot {' '.join(args)}", file=sys.stderr, flush=True)
    done = subprocess.run([PILOT, *args, "--json"], env=env, capture_output=True, text=True, check=False)
    if done.returncode:
        sys.exit(f"pilot {' '.join(args)} ({mode}) failed: {done.stderr.strip().splitlines()[-1:]}")
    return dict(json.loads(done.stdout))


def main() -> None:
    rows: list[tuple[str, float, float, str]] = []
    for label, extra in (("paper-sized policy", ()), ("quick-profile policy", ("--quick",))):
        native = _run("native", "bench", "bc", "--seconds", "4", *extra)
        portable = _run("portable", "bench", "bc", "--seconds", "4", *extra)
        base = native["float32"]["train_windows_per_s"]
        rows.append((f"BC training, {label}, float32 (windows/s)", base,
                     portable["float32"]["train_windows_per_s"], "higher is faster"))
        if native.get("bfloat16_autocast"):
            rows.append((f"BC training, {label}: native bfloat16 vs portable float32 (windows/s)",
                         native["bfloat16_autocast"]["train_windows_per_s"],
                         portable["float32"]["train_windows_per_s"], "higher is faster"))
    native = _run("native", "bench", "cdagger", "--maneuver", "chandelle")
    portable = _run("portable", "bench", "cdagger", "--maneuver", "chandelle")
    rows.append(("one C-DAgger iteration, quick profile, Chandelle (s)", native["after"]["iteration_s"],
                 portable["after"]["iteration_s"], "lower is faster"))
    native = _run("native", "bench", "adapt", "--timesteps", "4000", "--only", "7")
    portable = _run("portable", "bench", "adapt", "--timesteps", "4000", "--only", "7")
    rows.append(("residual TD3, params.yaml's levers (env steps/s)", native["rows"][-1]["steps_per_s"],
                 portable["rows"][-1]["steps_per_s"], "higher is faster"))
    print("| measurement | native | portable | portable / native |\n|---|---|---|---|")
    for name, a, b, note in rows:
        print(f"| {name} | {a:,.4g} | {b:,.4g} | {b / a:.2f} ({note}) |")


if __name__ == "__main__":
    main()
