"""C-DAgger past a run's last iteration: how a maneuver's learner goes on with more iterations of the same budget.

    .venv/bin/python benchmarks/cdagger_more_iterations.py RUN --maneuver split_s --iterations 8 [--json OUT]

``RUN`` is a folder holding a pipeline run's files: its ``params.yaml`` (with the profile and seed it ran with, as
in a ``dvc exp run --temp`` workspace or after ``dvc exp apply <experiment>``), ``models/bc``, ``data/sweep``,
``data/references``, ``data/cdagger`` and ``models/cdagger``. The stage's own iterations are found there by their
input hashes and read back (not re-run); the iterations after them run with the same parameters and code and are
written beside them. Per iteration: the gain chosen, the learner alone at 750/15,000 (PQR-MSE) and its completion
over the grid, the off-grid trims and the perturbed starts, and its wall time. It writes into ``RUN`` as the stage
does (the new iterations; the selected one copied to ``models/cdagger/<maneuver>``): give it a copy.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from pilotcore.learn.cdagger import METHODS
from pilotcore.stages.cdagger import CDaggerInputs, Iterations, run_maneuver
from pilotcore.stages.project import load_params


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="A folder with a pipeline run's files.")
    parser.add_argument("--maneuver", default="split_s")
    parser.add_argument("--iterations", type=int, required=True, help="Iterations in all (the run's and more).")
    parser.add_argument("--method", default="cdagger", choices=METHODS)
    parser.add_argument("--json", type=Path, help="Also write the rows here.")
    args = parser.parse_args()
    run: Path = args.run
    needed = ["params.yaml", "models/bc", "data/sweep", "data/references"]
    missing = [name for name in needed if not (run / name).exists()]
    if missing:
        print(f"error: {run}: no {', '.join(missing)} (a pipeline run's folder is needed)", file=sys.stderr)
        return 2
    os.environ.setdefault("PILOT_TORCH_THREADS", "1")  # as each maneuver's worker in the pipeline
    project = load_params(run / "params.yaml")
    stage = "models/cdagger" if args.method == "cdagger" else "models/dagger"
    data = "data/cdagger" if args.method == "cdagger" else "data/dagger"
    rows: list[dict[str, Any]] = []

    def step(iterations: Iterations, k: int, key: str) -> dict[str, Any]:
        start = time.perf_counter()
        resumed = iterations.finished(k, key)
        record = iterations.step(k, key)
        row = {"iteration": k, "ran": not resumed, "wall_s": round(time.perf_counter() - start, 1),
               "gain": record.get("gain"), "lambda_fraction": record.get("lambda_fraction"),
               "pqr_mse": record["pqr_mse"], "grid": record["completion_rate"],
               "off_grid": record.get("off_grid_completion_rate"), "perturbed": record.get("perturbed_completion_rate")}
        rows.append(row)
        how = f"ran in {row['wall_s']:.0f} s" if row["ran"] else "found in the run's files"
        print(f"iteration {k} ({how}): gain "
              f"{row['gain']}, PQR-MSE {row['pqr_mse']:.4f}, completion: grid {row['grid']:.0%}, off-grid "
              f"{(row['off_grid'] or 0):.0%}, perturbed {(row['perturbed'] or 0):.0%}", flush=True)
        return record

    inputs = CDaggerInputs(run / "models" / "bc", run / "data" / "sweep", run / "data" / "references", run / data,
                           run / stage, method=args.method)
    final = run_maneuver(project, args.maneuver, inputs, iterations=args.iterations, run_step=step).final
    print(f"selected: iteration {final['iteration']} (grid {final['completion_rate']:.0%}, PQR-MSE "
          f"{final['pqr_mse']:.4f})")
    if args.json:
        args.json.write_text(json.dumps({"run": str(run), "maneuver": args.maneuver, "method": args.method,
                                         "rows": rows, "selected": final["iteration"]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
