"""Residual TD3 over seeds: how often TL + TD3 completes each maneuver on the updated target, and its spread.

    .venv/bin/python benchmarks/adapt_seeds.py [--seeds 0,1,2] [--maneuvers split_s,chandelle] [--json OUT]
        [--set eval_every=1000 ...]

Reads the pipeline's outputs (``models/tl``, ``data/references``) and ``params.yaml``; per seed and maneuver it
trains the stage's TL + TD3 (``adapt.seed`` = the seed; TD3 from scratch is left out) and flies the kept
actor through the evaluator on the updated target at the demo trim, beside TL on the nominal target.
``--set name=value`` overrides an ``adapt`` field (YAML value) for a what-if over the same seeds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import yaml

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.evaluate.rollout import WindowPolicyController, fly_point
from pilotcore.learn import residual
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.transfer import load_transferred
from pilotcore.learn.vecenv import ManeuverTrackingVecEnv
from pilotcore.maneuvers.reference import load_reference, reference_path
from pilotcore.stages.project import load_params


def one(project: Any, maneuver_id: str, seed: int) -> dict[str, Any]:
    measured = residual.measured_c_rl(project.fleet, project.adapt, project.sweep.demo_vt_fps,
                                      project.sweep.demo_h_ft)
    config = residual.replace_env(dataclasses.replace(project.adapt, seed=seed), c_rl=measured["c_rl"])
    maneuver = maneuvers.get(maneuver_id)
    reference = load_reference(reference_path(Path("data/references"), project.sweep.demo_trim, maneuver_id))
    point = (project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
    base = TorchPolicy(load_transferred(Path("models/tl") / maneuver_id)[0])

    def plane() -> Any:
        return make_aircraft(config.aircraft, project.fleet)

    def fly(controller: Any, aircraft: Any) -> Any:
        return fly_point(aircraft, controller, reference, maneuver, project.evaluate, point)

    def score(actor: Any) -> dict[str, Any]:
        run = fly(residual.ResidualController(base, actor, reference, config.env), plane())
        return {"pqr_mse": run.metrics["pqr_mse"], "completed": run.completed}

    _, curves, seconds = residual.train(
        lambda n, s, sync: ManeuverTrackingVecEnv(plane, reference, [point], base, config.env, n, s, sync), config,
        f"seed {seed} {maneuver_id}", score=score)
    kept = residual.kept_evaluation(curves["evaluations"], scored=True)
    nominal = fly(WindowPolicyController(base, project.evaluate.sample_dt_s), make_aircraft("target", project.fleet))
    tl = fly(WindowPolicyController(base, project.evaluate.sample_dt_s), plane())
    return {"maneuver": maneuver_id, "seed": seed, "kept_actor_of_step": kept["timesteps"],
            "tl_td3_pqr_mse": kept["pqr_mse"], "tl_td3_completed": kept["completed"],
            "tl_pqr_mse": tl.metrics["pqr_mse"], "tl_completed": tl.completed,
            "tl_nominal_pqr_mse": nominal.metrics["pqr_mse"], "ratio": kept["pqr_mse"] / nominal.metrics["pqr_mse"],
            "train_seconds": seconds}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--maneuvers", default="split_s,chandelle")
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--json", dest="out", default=None)
    parser.add_argument("--set", dest="changes", action="append", default=[], metavar="NAME=VALUE")
    args = parser.parse_args()
    project = load_params(Path(args.params))
    changes = {name: yaml.safe_load(value) for name, value in (c.split("=", 1) for c in args.changes)}
    if changes:
        project = dataclasses.replace(project, adapt=dataclasses.replace(project.adapt, **changes))
        project.adapt.validate("--set")
    rows = [one(project, m, int(seed)) for m in args.maneuvers.split(",") for seed in args.seeds.split(",")]
    summary = {}
    for m in args.maneuvers.split(","):
        mine = [r for r in rows if r["maneuver"] == m]
        ratios = [r["ratio"] for r in mine]
        summary[m] = {"seeds": len(mine), "tl_td3_completed": sum(r["tl_td3_completed"] for r in mine),
                      "tl_completed": sum(r["tl_completed"] for r in mine), "ratio_min": min(ratios),
                      "ratio_median": statistics.median(ratios), "ratio_max": max(ratios),
                      "within_1_5x_and_completed": sum(r["tl_td3_completed"] and r["ratio"] <= 1.5 for r in mine)}
    print(f"{'maneuver':>10} {'seed':>4} {'kept':>6} {'TL PQR':>9} {'TL+TD3 PQR':>10} {'x nominal':>9} completed")
    for r in rows:
        print(f"{r['maneuver']:>10} {r['seed']:>4} {r['kept_actor_of_step']:>6} {r['tl_pqr_mse']:>9.2e} "
              f"{r['tl_td3_pqr_mse']:>10.2e} {r['ratio']:>9.2f} {'yes' if r['tl_td3_completed'] else 'no'}")
    for m, s in summary.items():
        print(f"{m}: TL+TD3 completes in {s['tl_td3_completed']} of {s['seeds']} seeds (TL: {s['tl_completed']}); "
              f"x nominal {s['ratio_min']:.2f} / {s['ratio_median']:.2f} / {s['ratio_max']:.2f} (min / median / "
              f"max); within 1.5x and completed: {s['within_1_5x_and_completed']}")
    if args.out:
        Path(args.out).write_text(json.dumps({"rows": rows, "summary": summary}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
