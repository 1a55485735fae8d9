"""Residual TD3's levers for adaptation that generalises, each added in turn, over seeds, judged on test starts.

    .venv/bin/python benchmarks/adapt_levers.py --maneuver split_s [--seeds 0,1,2] [--levers 0,1,2,3,4]
        [--json reports/adapt-levers/split_s.json] [--set name=value ...]

Reads the pipeline's ``models/tl`` and ``data/references`` and ``params.yaml``. Per lever (cumulative: each row
adds one lever to the row above; row 0 is the training as the adapt stage had it before these levers) and seed it
trains the stage's TL + TD3 (``adapt.seed`` = the seed) and flies the kept actor from the test starts
(:mod:`pilotcore.learn.starts`) and along the change sizes. Each finished (lever, seed) is appended to the JSON
file at once, and a rerun skips it, so an interrupted run goes on where it stopped. ``--set`` overrides an
``adapt`` field of every row (YAML value; ``env.<name>`` for the environment's).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from pilotcore.data.io import write_json
from pilotcore.learn import residual
from pilotcore.stages import adapt
from pilotcore.stages.project import ProjectParams, load_params

BEFORE: dict[str, Any] = {"restart": "eval", "env.observation": "paper", "env.reward": "paper", "gamma": 0.99,
                          "train_change": (), "train_vt_fps": (0.0, 0.0), "train_h_ft": (0.0, 0.0),
                          "perturbed_fraction": 0.0, "c_rl_rule": "slope", "c_rl_per_size": False,
                          "validation_starts": 0, "validation_on_updated": False, "timesteps": 20000, "n_step": 1}
LEVERS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("as before (restarts every eval_every / n_envs, the paper's observation and reward, the updated target at "
     "the demo trim only, C_RL 1.6 x D, selected on the demo trim)", BEFORE),
    ("+ whole episodes (restart together at the reference's length)", {"restart": "whole"}),
    ("+ completion-aligned observation and reward, gamma 0.995", {"env.observation": None, "env.reward": None,
                                                                  "gamma": None}),
    ("+ trained over the change sizes and the trim box, a quarter perturbed; C_RL by the shortfall rule",
     {"train_change": None, "train_vt_fps": None, "train_h_ft": None, "perturbed_fraction": None,
      "c_rl_rule": None, "c_rl_per_size": None}),
    ("+ selected on 8 validation starts of the training sizes", {"validation_starts": 8}),
    ("+ 40,000 steps instead of 20,000", {"timesteps": None}),
    ("+ 10-step returns", {"n_step": None}),
    ("+ selected on 12 validation starts, two in three on the updated target (= params.yaml but "
     "adapt.maneuver_timesteps)",
     {"validation_starts": None, "validation_on_updated": None}),
)
"""Each lever as the ``adapt`` fields it sets; None takes ``params.yaml``'s value."""
ALTERNATIVES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("the last row with TQC (sb3-contrib) instead of TD3, same budget", {"learner": "tqc"}),
    ("the last row with the paper's observation and reward (gamma 0.99)", {"env.observation": "paper",
                                                                            "env.reward": "paper", "gamma": 0.99}),
    ("the last row with each maneuver's own budget (adapt.maneuver_timesteps; = params.yaml)",
     {"maneuver_timesteps": None}),
)
"""Rows beside the last lever (numbered after it): one thing of the last row changed."""
ROWS = LEVERS + ALTERNATIVES


def lever_config(config: residual.AdaptConfig, upto: int) -> residual.AdaptConfig:
    """``config`` with the levers 0..``upto`` applied in turn (an alternative: every lever, then it)."""
    fields: dict[str, Any] = {"maneuver_timesteps": residual.ManeuverSteps()}  # adapt.timesteps unless a row says
    env: dict[str, Any] = {}
    chosen = LEVERS[: upto + 1] if upto < len(LEVERS) else (*LEVERS, ROWS[upto])
    for _, changes in chosen:
        for key, value in changes.items():
            if key.startswith("env."):
                name = key[len("env."):]
                env[name] = getattr(config.env, name) if value is None else value
            else:
                fields[key] = getattr(config, key) if value is None else value
    return residual.replace_env(dataclasses.replace(config, **fields), **env)


def one(project: ProjectParams, maneuver_id: str, lever: int, seed: int) -> dict[str, Any]:
    """Train with lever ``lever`` at ``seed``; the kept actor's selection score, test sets and change sweep."""
    config = dataclasses.replace(lever_config(project.adapt, lever), seed=seed)
    config.validate(f"lever {lever}")
    project = dataclasses.replace(project, adapt=config)
    inputs = adapt.AdaptInputs(Path("models/tl"), Path("data/references"), checkpoints=None)
    start = time.perf_counter()
    trained = adapt.train_tl_td3(project, maneuver_id, inputs)
    actor = residual.residual_weights(trained.model).actor(config.net_arch, trained.config.env)
    test = adapt.test_flights(project, trained.maneuver, trained.base, trained.reference,
                              (actor, trained.config.env), trained.designs)
    sweep = adapt.change_table(project, maneuver_id, trained.base, trained.reference, (actor, trained.config.env),
                               designs=trained.designs)
    nominal = trained.nominal_run.metrics["pqr_mse"]
    return {"maneuver": maneuver_id, "lever": lever, "seed": seed, "selection": trained.selection(), "test": test,
            "change_sweep": [{"size": row["size"], "c_rl": row["c_rl"],
                              **{name: {"completed": row[name]["completed"], "pqr_mse": row[name]["pqr_mse"]}
                                 for name in ("tl", "tl_td3")}} for row in sweep],
            "tl_nominal_pqr_mse": nominal,
            "demo_ratio": test["tl_td3"]["demo"]["pqr_mse_median"] / nominal,
            "train_seconds": trained.seconds, "steps_per_s": trained.config.timesteps / trained.seconds,
            "wall_seconds": time.perf_counter() - start}


def judged(row: dict[str, Any]) -> dict[str, Any]:
    """The issue's judgement of one run: test completion on the updated target, demo ratio, no size worse than TL."""
    sweep = [r for r in row["change_sweep"] if r["size"] <= 1.0]
    worse = [r["size"] for r in sweep if r["tl"]["completed"] and not r["tl_td3"]["completed"]]
    return {"test_rate": row["test"]["tl_td3"]["updated"]["completion_rate"],
            "demo_completed": row["test"]["tl_td3"]["demo"]["completed"] == 1,
            "sizes_completed": sum(r["tl_td3"]["completed"] for r in sweep), "sizes_worse_than_tl": worse,
            "holds": row["test"]["tl_td3"]["updated"]["completion_rate"] >= 0.9 and not worse}


def table(rows: list[dict[str, Any]]) -> str:
    """A markdown table, one line per lever: over its seeds, the test completion, the holds count, the spreads."""
    lines = ["| lever | seeds | selection completion (median) | test completion on the updated target (median, "
             "min-max) | seeds holding (>= 90 % and no size worse than TL) | demo PQR / TL nominal (median) | "
             "sizes x0-x1 completed (median of 5) | x1.25 completed | steps/s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for lever, (name, _) in enumerate(ROWS):
        mine = [r for r in rows if r["lever"] == lever]
        if not mine:
            continue
        verdicts = [judged(r) for r in mine]
        rates = [v["test_rate"] for v in verdicts]
        extrapolated = sum(next(s for s in r["change_sweep"] if s["size"] > 1.0)["tl_td3"]["completed"] for r in mine)
        lines.append(
            f"| {lever}: {name} | {len(mine)} | "
            f"{statistics.median(r['selection']['completion_rate'] for r in mine):.0%} | "
            f"{statistics.median(rates):.0%} ({min(rates):.0%}-{max(rates):.0%}) | "
            f"{sum(v['holds'] for v in verdicts)}/{len(mine)} | "
            f"{statistics.median(r['demo_ratio'] for r in mine):.2f} | "
            f"{statistics.median(v['sizes_completed'] for v in verdicts):g} | {extrapolated}/{len(mine)} | "
            f"{statistics.median(r['steps_per_s'] for r in mine):.0f} |")
    tl = rows[0]["test"]["tl"] if rows else None
    if tl is not None:
        sweep = rows[0]["change_sweep"]
        lines += ["", f"TL alone (no training): test completion on the updated target "
                  f"{tl['updated']['completed']}/{tl['updated']['of']}; change sizes completed: "
                  + ", ".join(f"x{r['size']:g} {'yes' if r['tl']['completed'] else 'no'}" for r in sweep) + "."]
    return "\n".join(lines)


def per_seed(rows: list[dict[str, Any]], lever: int) -> str:
    """A markdown table of one lever, a line per seed: selection beside test, each change size, the demo ratio."""
    mine = sorted((r for r in rows if r["lever"] == lever), key=lambda r: r["seed"])
    if not mine:
        return ""
    sizes = [f"x{s['size']:g}" for s in mine[0]["change_sweep"]]
    lines = ["| seed | kept step | selection: completed, PQR median | test: demo | off-grid | perturbed | all | "
             + " | ".join(sizes) + " | demo PQR / TL nominal | train s | steps/s |",
             "|---|---|---|---|---|---|---|" + "---|" * len(sizes) + "---|---|---|"]
    for r in mine:
        test = r["test"]["tl_td3"]
        cells = [f"{test[k]['completed']}/{test[k]['of']}" for k in ("demo", "off_grid", "perturbed", "updated")]
        marks = [("yes" if s["tl_td3"]["completed"] else "no") + ("" if s["tl"]["completed"] else " (TL no)")
                 for s in r["change_sweep"]]
        lines.append(f"| {r['seed']} | {r['selection']['kept_actor_of_step']:,} | "
                     f"{r['selection']['completion_rate']:.0%}, {r['selection']['pqr_mse_median']:.3g} | "
                     + " | ".join(cells) + " | " + " | ".join(marks)
                     + f" | {r['demo_ratio']:.2f} | {r['train_seconds']:.0f} | {r['steps_per_s']:.0f} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maneuver", required=True)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--levers", default=",".join(str(i) for i in range(len(LEVERS))))
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--json", dest="out", default=None)
    parser.add_argument("--set", dest="changes", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--report", action="store_true", help="print the tables of the JSON file, train nothing")
    args = parser.parse_args()
    project = load_params(Path(args.params))
    changes = {name: yaml.safe_load(value) for name, value in (c.split("=", 1) for c in args.changes)}
    env = {k[len("env."):]: v for k, v in changes.items() if k.startswith("env.")}
    fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                              for k, v in changes.items() if not k.startswith("env.")}
    if changes:
        config = residual.replace_env(dataclasses.replace(project.adapt, **fields), **env)
        config.validate("--set")
        project = dataclasses.replace(project, adapt=config)
    out = Path(args.out or f"reports/adapt-levers/{args.maneuver}.json")
    rows: list[dict[str, Any]] = json.loads(out.read_text())["runs"] if out.exists() else []
    for lever in (int(x) for x in args.levers.split(",")) if not args.report else ():
        for seed in (int(x) for x in args.seeds.split(",")):
            if any(r["lever"] == lever and r["seed"] == seed for r in rows):
                continue
            row = one(project, args.maneuver, lever, seed)
            rows.append(row)
            write_json({"command": " ".join(sys.argv), "runs": rows}, out)
            verdict = judged(row)
            print(f"[levers {args.maneuver}] lever {lever} seed {seed}: test {verdict['test_rate']:.0%}, sizes "
                  f"{verdict['sizes_completed']}/5, worse than TL at {verdict['sizes_worse_than_tl']}, demo ratio "
                  f"{row['demo_ratio']:.2f}, {row['steps_per_s']:.0f} steps/s", file=sys.stderr, flush=True)
    print(table(rows))
    for lever in sorted({r["lever"] for r in rows}):
        print(f"\nLever {lever}, per seed:\n\n{per_seed(rows, lever)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
