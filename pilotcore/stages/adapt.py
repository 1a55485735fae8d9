"""Stage ``adapt``: residual TD3 on the updated target, beside the baselines a user would try instead.

Per maneuver: TD3 trains a residual on top of the frozen TL policy (``models/tl/<maneuver>``) on
``adapt.aircraft`` (the updated target) from the demo's trim; then, all on the updated target at that trim,
the TL policy alone, TL + TD3, the source-model NDI (no learning) and TD3 from scratch at the same budget are
flown through the common evaluator, with the TL policy on the nominal target as the yardstick; and TL vs
TL + TD3 over a sweep of the weight increase.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft, gross_weight_lbf, heavier, model_mass_balance
from pilotcore.control.ndi import SourceModelNDI
from pilotcore.data.io import atomic_path, write_json
from pilotcore.evaluate.figures import plot_trajectories
from pilotcore.evaluate.rollout import WindowPolicyController, eval_record, fly_point
from pilotcore.learn import residual
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.checkpoint import CHECKPOINT_ROOT, run_key
from pilotcore.learn.env import ENV_ID, ManeuverTrackingEnv
from pilotcore.learn.policy import load_model
from pilotcore.maneuvers.reference import load_reference, reference_path
from pilotcore.record import write_curves, write_recording
from pilotcore.stages.project import source_params

CHECKPOINTS = CHECKPOINT_ROOT / "adapt"
"""Where the stage's TD3 training checkpoints live until its outputs are written."""


def _fly(aircraft: Any, controller: Any, reference: Any, maneuver: Any, project: Any, point: Any) -> Any:
    return fly_point(aircraft, controller, reference, maneuver, project.evaluate, point)


def adapt_maneuver(project: Any, maneuver_id: str, tl_models: Path, references: Path, models: Path,
                   checkpoints: Path | None = None) -> dict[str, Any]:

    config: residual.AdaptConfig = project.adapt
    maneuver = maneuvers.get(maneuver_id)
    reference = load_reference(reference_path(references, project.sweep.demo_trim, maneuver_id))
    point = (project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
    base_dir = tl_models / maneuver_id
    base_model, base_card = load_model(base_dir)
    base = TorchPolicy(base_model)

    def plane() -> Any:
        return make_aircraft(config.aircraft, project.fleet)

    depends = run_key([base_card["weights_sha256"], repr(project.aircraft), dataclasses.asdict(project.evaluate),
                       point], reference)

    def at(name: str) -> Path | None:
        return checkpoints / f"{maneuver_id}-{name}.pt" if checkpoints is not None else None

    model, curves, seconds = residual.train(
        lambda: ManeuverTrackingEnv(plane, reference, [point], base, config.env), config, f"adapt {maneuver_id}",
        at("tl_td3"), depends)
    curve = curves["episodes"]
    card = {"stage": "adapt", "maneuver": maneuver_id, "aircraft": config.aircraft, "env_id": ENV_ID,
            "base": {"path": str(base_dir), "weights_sha256": base_card["weights_sha256"]},
            "env": dataclasses.asdict(config.env), "net_arch": list(config.net_arch),
            "params": dataclasses.asdict(config), "trim": list(point), "train_seconds": seconds,
            "steps_per_s": config.timesteps / seconds, "episodes": len(curve),
            "evaluations": curves["evaluations"],
            "kept_actor_of_step": max(curves["evaluations"], key=lambda e: e["eval_reward"])["timesteps"]}
    residual.save_residual(model, models / "adapt" / maneuver_id, card)

    scratch_config = residual.replace_env(config, c_rl=config.scratch_c_rl)
    scratch, scratch_curves, scratch_seconds = residual.train(
        lambda: ManeuverTrackingEnv(plane, reference, [point], None, scratch_config.env), scratch_config,
        f"td3-scratch {maneuver_id}", at("td3_scratch"), depends)
    scratch_curve = scratch_curves["episodes"]
    scratch_kept = max(scratch_curves["evaluations"], key=lambda e: e["eval_reward"])["timesteps"]
    residual.save_residual(scratch, models / "adapt_scratch" / maneuver_id,
                           {**card, "stage": "adapt_scratch", "base": None,
                            "env": dataclasses.asdict(scratch_config.env), "train_seconds": scratch_seconds,
                            "steps_per_s": config.timesteps / scratch_seconds, "episodes": len(scratch_curve),
                            "evaluations": scratch_curves["evaluations"], "kept_actor_of_step": scratch_kept})

    actor, _ = residual.load_residual(models / "adapt" / maneuver_id)
    scratch_actor, _ = residual.load_residual(models / "adapt_scratch" / maneuver_id)
    period = project.evaluate.sample_dt_s
    updated = make_aircraft(config.aircraft, project.fleet)
    runs = {
        "tl_nominal_target": _fly(make_aircraft("target", project.fleet), WindowPolicyController(base, period),
                                  reference, maneuver, project, point),
        "tl": _fly(updated, WindowPolicyController(base, period), reference, maneuver, project, point),
        "tl_td3": _fly(updated, residual.ResidualController(base, actor, reference, config.env), reference, maneuver,
                       project, point),
        "ndi_source_model": _fly(updated, SourceModelNDI(project.ndi, source_params(project)), reference,
                                 maneuver, project, point),
        "td3_scratch": _fly(updated, residual.ResidualController(None, scratch_actor, reference, scratch_config.env),
                            reference, maneuver, project, point),
    }
    rows = {name: eval_record(run, maneuver_id, "target" if name == "tl_nominal_target" else config.aircraft, name,
                              "") for name, run in runs.items()}

    base_params = project.fleet.targets["target"]
    mass, gross = model_mass_balance(base_params.model), gross_weight_lbf(base_params, *point)
    sweep = []
    for fraction in config.weight_sweep:
        heavy = JSBSimAircraft(heavier(base_params, fraction, gross, mass))
        for name, controller in (("tl", WindowPolicyController(base, period)),
                                 ("tl_td3", residual.ResidualController(base, actor, reference, config.env))):
            run = _fly(heavy, controller, reference, maneuver, project, point)
            runs[f"{name}_weight+{100 * fraction:g}%"] = run
            sweep.append({"weight_increase": fraction, "policy": name, "completed": run.completed,
                          "pqr_mse": run.metrics["pqr_mse"], "terminated_reason": run.terminated_reason or None})
    return {"rows": rows, "curve": curve, "scratch_curve": scratch_curve, "weight_sweep": sweep, "runs": runs,
            "evaluations": curves["evaluations"], "kept_actor_of_step": card["kept_actor_of_step"],
            "scratch_kept_actor_of_step": scratch_kept,
            "train_seconds": seconds, "steps_per_s": config.timesteps / seconds, "scratch_seconds": scratch_seconds}


def write_reports(results: dict[str, dict[str, Any]], project: Any, reports: Path, plots: Path) -> None:
    """``adapt.md`` (TL vs TL+TD3 and the baselines, the weight sweep), 3D trajectories and training curves as
    PNG, and the curves as DVC plot files ``<plots>/<maneuver>.json``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    config = project.adapt
    lines = ["# Residual TD3 on the updated target", "",
             f"TD3 residual (C_RL {config.env.c_rl:g}) on the frozen TL policy, {config.timesteps:,} environment "
             f"steps per maneuver on `{config.aircraft}`; PQR-MSE in rad²/s² at 750 ft/s / 15,000 ft.", ""]
    for maneuver, result in results.items():
        rows = result["rows"]
        lines += [f"## {maneuver}", "",
                  f"Training: {result['train_seconds']:.0f} s ({result['steps_per_s']:.0f} env steps/s), "
                  f"{len(result['curve'])} episodes; the actor kept is the best deterministic evaluation (every "
                  f"{config.eval_every} steps, step 0 = TL alone): step {result['kept_actor_of_step']}. "
                  f"TD3 from scratch {result['scratch_seconds']:.0f} s.", "",
                  "| policy | aircraft | P | Q | R | PQR | completed | outcome |", "|---|---|---|---|---|---|---|---|"]
        for row in rows.values():
            lines.append(f"| {row['policy']} | {row['aircraft']} | {row['p_mse']:.4g} | {row['q_mse']:.4g} | "
                         f"{row['r_mse']:.4g} | {row['pqr_mse']:.4g} | {'yes' if row['completed'] else 'no'} | "
                         f"{row['terminated_reason'] or '; '.join(row['completion_reasons'])} |")
        ratio = rows["tl_td3"]["pqr_mse"] / rows["tl_nominal_target"]["pqr_mse"]
        lines += ["", f"TL+TD3 on the updated target / TL on the nominal target: {ratio:.2f}x (goal <= 1.5x).", "",
                  "| weight increase | TL PQR | TL completed | TL+TD3 PQR | TL+TD3 completed |",
                  "|---|---|---|---|---|"]
        by = {(w["weight_increase"], w["policy"]): w for w in result["weight_sweep"]}
        for fraction in sorted({w["weight_increase"] for w in result["weight_sweep"]}):
            a, b = by[(fraction, "tl")], by[(fraction, "tl_td3")]
            lines.append(f"| {100 * fraction:g} % | {a['pqr_mse']:.4g} | {'yes' if a['completed'] else 'no'} | "
                         f"{b['pqr_mse']:.4g} | {'yes' if b['completed'] else 'no'} |")
        lines.append("")
        runs = result["runs"]
        plot_trajectories({"TL on the nominal target": runs["tl_nominal_target"].table,
                           "TL on the updated target": runs["tl"].table,
                           "TL+TD3 on the updated target": runs["tl_td3"].table},
                          f"{maneuver}: TL vs TL+TD3", reports / f"{maneuver}_trajectory.png")
        write_json({"curve": result["curve"]}, plots / f"{maneuver}.json")
        write_json({"evaluations": result["evaluations"]}, plots / f"{maneuver}_evaluations.json")
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
        for label, curve in (("TL+TD3", result["curve"]), ("TD3 from scratch", result["scratch_curve"])):
            if curve:
                axes[0].plot([c["timesteps"] for c in curve], [c["episode_reward"] for c in curve], label=label)
                axes[1].plot([c["timesteps"] for c in curve], [c["q0"] for c in curve], label=label)
        axes[0].set_ylabel("episode reward")
        axes[1].set_ylabel("Q0 (critic at the start state)")
        for ax in axes:
            ax.set_xlabel("environment steps")
            ax.legend()
            ax.grid(alpha=0.3)
        fig.suptitle(f"{maneuver}: residual TD3 training history")
        with atomic_path(reports / f"{maneuver}_training.png") as tmp:
            fig.savefig(tmp, format="png", dpi=80)
        plt.close(fig)
    with atomic_path(reports / "adapt.md") as tmp:
        tmp.write_text("\n".join(lines))


def run_stage(project: Any, tl_models: Path, references: Path, models: Path, metrics_path: Path, recording: Path,
              reports: Path, plots: Path, checkpoints: Path = CHECKPOINTS) -> dict[str, Any]:
    """Every maneuver in turn, then recordings, metrics and reports. TD3 training checkpoints under
    ``checkpoints`` (a killed stage resumes each training run where it stopped); the folder goes once the
    outputs exist. The ``adapt`` flow runs the same two steps with the maneuvers side by side."""
    import shutil

    results = {m: adapt_maneuver(project, m, tl_models, references, models, checkpoints)
               for m in project.sweep.maneuvers}
    metrics = write_stage(project, results, metrics_path, recording, reports, plots)
    shutil.rmtree(checkpoints, ignore_errors=True)
    return metrics


def write_stage(project: Any, results: dict[str, dict[str, Any]], metrics_path: Path, recording: Path,
                reports: Path, plots: Path) -> dict[str, Any]:
    """The stage's outputs from every maneuver's :func:`adapt_maneuver` result: the Rerun recordings of all
    rollouts and of the training curves, ``metrics/adapt.json``, the report and the plots."""

    write_recording(recording, "adapt", [(f"{m}/{name}", run.table, f"{name}: {run.terminated_reason or 'flown'}")
                                         for m, r in results.items() for name, run in r["runs"].items()])
    write_curves(recording.with_name(recording.stem + "_training.rrd"), "adapt-training",
                 {f"{m}/{label}/{key}": ([c["episode"] for c in curve], [c[key] for c in curve])
                  for m, r in results.items() for label, curve in (("tl_td3", r["curve"]),
                                                                   ("td3_scratch", r["scratch_curve"]))
                  for key in ("episode_reward", "q0")})
    metrics = {m: {**{name: {k: v for k, v in row.items() if k != "completion_reasons"} | {"recording": str(recording)}
                      for name, row in r["rows"].items()},
                   "train_seconds": r["train_seconds"], "steps_per_s": r["steps_per_s"],
                   "kept_actor_of_step": r["kept_actor_of_step"],
                   "scratch_kept_actor_of_step": r["scratch_kept_actor_of_step"],
                   "tl_td3_vs_tl_nominal": r["rows"]["tl_td3"]["pqr_mse"] / r["rows"]["tl_nominal_target"]["pqr_mse"],
                   "weight_sweep": {f"{w['policy']}_{100 * w['weight_increase']:g}pct": {
                       "completed": w["completed"], "pqr_mse": w["pqr_mse"]} for w in r["weight_sweep"]}}
               for m, r in results.items()}
    write_json(metrics, metrics_path)
    write_reports(results, project, reports, plots)
    return metrics

