"""Stage ``adapt``: residual TD3 on the updated target, beside the baselines a user would try instead.

Per maneuver: the deviation of the updated target's dynamics from the target's is measured and sets C_RL
(the paper's rule); TD3 trains a residual on top of the frozen TL policy (``models/tl/<maneuver>``) on
``adapt.aircraft`` (the updated target) from the demo's trim, ``adapt.n_envs`` copies side by side; then, all
on the updated target at that trim, the TL policy alone, TL + TD3, the source-model NDI (no learning) and TD3
from scratch at the same budget are flown through the common evaluator, with the TL policy on the nominal
target as the yardstick; and TL vs TL + TD3 over the size of the design change (:func:`change_table`).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

from pilotcore import maneuvers
from pilotcore.aircraft.change import Probe, differences, dynamics_deviation, scaled_change
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.aircraft.jsbsim_backend import JSBSimAircraft
from pilotcore.control.ndi import SourceModelNDI
from pilotcore.data.io import atomic_path, write_json
from pilotcore.evaluate.figures import plot_trajectories
from pilotcore.evaluate.rollout import WindowPolicyController, eval_record, fly_point
from pilotcore.learn import residual
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.checkpoint import CHECKPOINT_ROOT, run_key
from pilotcore.learn.env import ENV_ID
from pilotcore.learn.policy import load_model
from pilotcore.learn.vecenv import ManeuverTrackingVecEnv
from pilotcore.maneuvers.reference import load_reference, reference_path
from pilotcore.record import entity_name, write_curves, write_recording
from pilotcore.stages.project import source_params

CHECKPOINTS = CHECKPOINT_ROOT / "adapt"
"""Where the stage's TD3 training checkpoints live until its outputs are written."""


def _fly(aircraft: Any, controller: Any, reference: Any, maneuver: Any, project: Any, point: Any) -> Any:
    return fly_point(aircraft, controller, reference, maneuver, project.evaluate, point)


def adapt_maneuver(project: Any, maneuver_id: str, tl_models: Path, references: Path, models: Path,
                   checkpoints: Path | None = None) -> dict[str, Any]:

    measured = residual.measured_c_rl(project.fleet, project.adapt, project.sweep.demo_vt_fps,
                                      project.sweep.demo_h_ft)
    config: residual.AdaptConfig = residual.replace_env(project.adapt, c_rl=measured["c_rl"])
    maneuver = maneuvers.get(maneuver_id)
    reference = load_reference(reference_path(references, project.sweep.demo_trim, maneuver_id))
    point = (project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
    base_dir = tl_models / maneuver_id
    base_model, base_card = load_model(base_dir)
    base = TorchPolicy(base_model)
    period = project.evaluate.sample_dt_s

    def plane() -> Any:
        return make_aircraft(config.aircraft, project.fleet)

    def environments(policy: Any, env: Any) -> Any:
        return lambda n, seed, sync: ManeuverTrackingVecEnv(plane, reference, [point], policy, env, n, seed, sync)

    def score(actor: Any) -> dict[str, Any]:
        run = _fly(plane(), residual.ResidualController(base, actor, reference, config.env), reference, maneuver,
                   project, point)
        return {"pqr_mse": run.metrics["pqr_mse"], "completed": run.completed}

    depends = run_key([base_card["weights_sha256"], repr(project.aircraft), dataclasses.asdict(project.evaluate),
                       point], reference)

    def at(name: str) -> Path | None:
        return checkpoints / f"{maneuver_id}-{name}.pt" if checkpoints is not None else None

    model, curves, seconds = residual.train(environments(base, config.env), config, f"adapt {maneuver_id}",
                                            at("tl_td3"), depends, score=score)
    curve = curves["episodes"]
    kept = residual.kept_evaluation(curves["evaluations"], scored=True)["timesteps"]
    card = {"stage": "adapt", "maneuver": maneuver_id, "aircraft": config.aircraft, "env_id": ENV_ID,
            "base": {"path": str(base_dir), "weights_sha256": base_card["weights_sha256"]},
            "env": dataclasses.asdict(config.env), "net_arch": list(config.net_arch),
            "params": dataclasses.asdict(config), "c_rl": measured, "trim": list(point), "train_seconds": seconds,
            "steps_per_s": config.timesteps / seconds, "episodes": len(curve),
            "evaluations": curves["evaluations"], "kept_actor_of_step": kept}
    residual.save_residual(model, models / "adapt" / maneuver_id, card)

    print(f"[adapt {maneuver_id}] TD3 {config.timesteps:,} steps in {seconds:.0f} s "
          f"({config.timesteps / seconds:.0f} env steps/s)", file=sys.stderr, flush=True)
    scratch_config = residual.replace_env(config, c_rl=config.scratch_c_rl)
    scratch, scratch_curves, scratch_seconds = residual.train(
        environments(None, scratch_config.env), scratch_config, f"td3-scratch {maneuver_id}", at("td3_scratch"),
        depends, keep_start=False)
    scratch_curve = scratch_curves["episodes"]
    scratch_kept = residual.kept_evaluation(scratch_curves["evaluations"], scored=False, keep_start=False)["timesteps"]
    residual.save_residual(scratch, models / "adapt_scratch" / maneuver_id,
                           {**card, "stage": "adapt_scratch", "base": None,
                            "env": dataclasses.asdict(scratch_config.env), "train_seconds": scratch_seconds,
                            "steps_per_s": config.timesteps / scratch_seconds, "episodes": len(scratch_curve),
                            "evaluations": scratch_curves["evaluations"], "kept_actor_of_step": scratch_kept})

    actor, _ = residual.load_residual(models / "adapt" / maneuver_id)
    scratch_actor, _ = residual.load_residual(models / "adapt_scratch" / maneuver_id)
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
    reference_s = float(reference[-1, 0] - reference[0, 0])
    scratch_learned = scratch_summary(scratch_curves["evaluations"], scratch_kept, runs["td3_scratch"], reference_s)
    table = change_table(project, maneuver_id, base, reference, (actor, config.env), runs)
    return {"rows": rows, "curve": curve, "scratch_curve": scratch_curve, "change_sweep": table, "runs": runs,
            "evaluations": curves["evaluations"], "scratch_evaluations": scratch_curves["evaluations"],
            "kept_actor_of_step": kept, "scratch_kept_actor_of_step": scratch_kept,
            "scratch_learned": scratch_learned, "c_rl": measured,
            "train_seconds": seconds, "steps_per_s": config.timesteps / seconds, "scratch_seconds": scratch_seconds}


def tl_change_sweep(project: Any, tl_models: Path, references: Path, sizes: tuple[float, ...]
                    ) -> dict[str, list[dict[str, Any]]]:
    """Per maneuver, :func:`change_table` of the TL policy alone: where along the design change TL stops
    completing (``pilot change-sweep``, to choose the updated target)."""
    out = {}
    for maneuver_id in project.sweep.maneuvers:
        reference = load_reference(reference_path(references, project.sweep.demo_trim, maneuver_id))
        base = TorchPolicy(load_model(tl_models / maneuver_id)[0])
        out[maneuver_id] = change_table(project, maneuver_id, base, reference, None, sizes=sizes)
    return out


def scratch_summary(evaluations: list[dict[str, Any]], kept: int, run: Any, reference_s: float) -> dict[str, Any]:
    """What TD3 from scratch learned: its best actor after step 0 (``kept``) as flown by the evaluator (``run``),
    and whether its return beats step 0's, the zero actor, which holds the trim command."""
    first = evaluations[0]
    best = next(e for e in evaluations if e["timesteps"] == kept)
    learned = best["eval_reward"] > first["eval_reward"]
    ending = "completes" if run.completed else f"then {run.terminated_reason or '; '.join(run.completion_reasons)}"
    summary = (f"best actor (step {kept}) flies {run.duration_s:.1f} s of the {reference_s:.1f} s reference, "
               f"{ending}; return {best['eval_reward']:.2f} against {first['eval_reward']:.2f} holding the trim "
               "command")
    return {"learned": learned, "kept_actor_of_step": kept, "eval_reward": best["eval_reward"],
            "step0_eval_reward": first["eval_reward"], "flown_s": run.duration_s, "reference_s": reference_s,
            "summary": summary if learned else f"did not learn to beat holding the trim command: {summary}"}


def change_table(project: Any, maneuver_id: str, base: Any, reference: Any, residual_of: tuple[Any, Any] | None,
                 runs: dict[str, Any] | None = None, sizes: tuple[float, ...] | None = None) -> list[dict[str, Any]]:
    """TL (and TL + TD3 when ``residual_of`` is (actor, env config)) flown on the aircraft at each size of the
    design change (``sizes``, default ``adapt.change_sweep``: 0 the target, 1 ``adapt.aircraft``), with the
    measured deviation of the dynamics at that size; the rollouts go into ``runs`` when given."""
    config: residual.AdaptConfig = project.adapt
    maneuver = maneuvers.get(maneuver_id)
    point = (project.sweep.demo_vt_fps, project.sweep.demo_h_ft)
    nominal, updated = project.fleet.targets["target"], project.fleet.targets[config.aircraft]
    probe = Probe(vt_fps=point[0], h_ft=point[1])
    rows = []
    for size in sizes if sizes is not None else config.change_sweep:
        params = scaled_change(nominal, updated, size)
        row: dict[str, Any] = {"size": size, "deviation": dynamics_deviation(nominal, params, probe)["deviation"]}
        policies: list[tuple[str, Any]] = [("tl", WindowPolicyController(base, project.evaluate.sample_dt_s))]
        if residual_of is not None:
            policies.append(("tl_td3", residual.ResidualController(base, residual_of[0], reference, residual_of[1])))
        for name, controller in policies:
            run = _fly(JSBSimAircraft(params), controller, reference, maneuver, project, point)
            row[name] = {"completed": run.completed, "pqr_mse": run.metrics["pqr_mse"],
                         "terminated_reason": run.terminated_reason or None,
                         "completion_reasons": list(run.completion_reasons)}
            if runs is not None:
                runs[f"{name}_change_x{size:g}"] = run
        rows.append(row)
    return rows


def _changes(project: Any) -> str:
    """The updated target's parameters that differ from the target's, as ``name target -> updated``."""
    nominal, updated = project.fleet.targets["target"], project.fleet.targets[project.adapt.aircraft]
    return ", ".join(f"{name} {a:g} -> {b:g}" for name, a, b in differences(nominal, updated))


def _outcome(row: dict[str, Any]) -> str:
    return "yes" if row["completed"] else f"no ({row['terminated_reason'] or '; '.join(row['completion_reasons'])})"


def write_reports(results: dict[str, dict[str, Any]], project: Any, reports: Path, plots: Path) -> None:
    """``adapt.md`` (the change, TL vs TL+TD3 and the baselines, the change-size table, the learning curve),
    3D trajectories and training curves as PNG, and the curves as DVC plot files under ``plots``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = project.adapt
    measured = next(iter(results.values()))["c_rl"]
    lines = ["# Residual TD3 on the updated target", "",
             f"Updated target (`{config.aircraft}`): {_changes(project) or 'no change'}.", "",
             f"Measured deviation of its dynamics from the target's (doublet on each surface at "
             f"{project.sweep.demo_vt_fps:g} ft/s / {project.sweep.demo_h_ft:,.0f} ft, relative change of the "
             f"body-rate response): elevator {measured['elevator']:.3f}, aileron {measured['aileron']:.3f}, rudder "
             f"{measured['rudder']:.3f}; deviation {measured['deviation']:.3f}. C_RL {measured['c_rl']:.3g} "
             f"({measured['rule']}).", "",
             f"TD3 residual on the frozen TL policy, {config.timesteps:,} environment steps per maneuver "
             f"({config.n_envs} environments side by side, {config.updates_per_step:g} gradient steps per "
             f"environment step); PQR-MSE in rad²/s² at the demo trim.", ""]
    for maneuver, result in results.items():
        rows = result["rows"]
        lines += [f"## {maneuver}", "",
                  f"Training: {len(result['curve'])} episodes; the actor kept is the best evaluation (every "
                  f"{config.eval_every} steps, step 0 = TL alone; completed first, then the lowest PQR-MSE): step "
                  f"{result['kept_actor_of_step']}. TD3 from scratch: "
                  f"{result['scratch_learned']['summary']}.", "",
                  "| policy | aircraft | P | Q | R | PQR | completed |", "|---|---|---|---|---|---|---|"]
        for row in rows.values():
            lines.append(f"| {row['policy']} | {row['aircraft']} | {row['p_mse']:.4g} | {row['q_mse']:.4g} | "
                         f"{row['r_mse']:.4g} | {row['pqr_mse']:.4g} | {_outcome(row)} |")
        ratio = rows["tl_td3"]["pqr_mse"] / rows["tl_nominal_target"]["pqr_mse"]
        lines += ["", f"TL+TD3 on the updated target / TL on the nominal target: {ratio:.2f}x (goal <= 1.5x).", "",
                  "Size of the design change (0: the target, 1: the updated target):", "",
                  "| change | deviation | TL PQR | TL completed | TL+TD3 PQR | TL+TD3 completed |",
                  "|---|---|---|---|---|---|"]
        for row in result["change_sweep"]:
            lines.append(f"| x{row['size']:g} | {row['deviation']:.3f} | {row['tl']['pqr_mse']:.4g} | "
                         f"{_outcome(row['tl'])} | {row['tl_td3']['pqr_mse']:.4g} | {_outcome(row['tl_td3'])} |")
        lines += ["", "Learning curve (TL + the residual flown through the evaluator):", "",
                  "| step | PQR | completed |", "|---|---|---|"]
        lines += [f"| {e['timesteps']} | {e['pqr_mse']:.4g} | {'yes' if e['completed'] else 'no'} |"
                  for e in result["evaluations"]]
        lines.append("")
        runs = result["runs"]
        plot_trajectories({"TL on the nominal target": runs["tl_nominal_target"].table,
                           "TL on the updated target": runs["tl"].table,
                           "TL+TD3 on the updated target": runs["tl_td3"].table},
                          f"{maneuver}: TL vs TL+TD3", reports / f"{maneuver}_trajectory.png")
        write_json({"curve": result["curve"]}, plots / f"{maneuver}.json")
        write_json({"evaluations": [{**e, "completed": int(e["completed"])} for e in result["evaluations"]]},
                   plots / f"{maneuver}_evaluations.json")
        fig, axes = plt.subplots(1, 3, figsize=(15, 4), constrained_layout=True)
        for label, curve in (("TL+TD3", result["curve"]), ("TD3 from scratch", result["scratch_curve"])):
            if curve:
                axes[0].plot([c["timesteps"] for c in curve], [c["episode_reward"] for c in curve], label=label)
        evaluations = result["evaluations"]
        steps = [e["timesteps"] for e in evaluations]
        axes[1].semilogy(steps, [e["pqr_mse"] for e in evaluations], "o-", label="TL+TD3")
        axes[1].axhline(rows["tl_nominal_target"]["pqr_mse"], color="k", ls="--", label="TL, nominal target")
        axes[1].axhline(1.5 * rows["tl_nominal_target"]["pqr_mse"], color="g", ls=":", label="goal (1.5x)")
        axes[2].step(steps, [float(e["completed"]) for e in evaluations], where="post", label="TL+TD3")
        for ax, name in zip(axes, ("episode reward", "evaluation PQR-MSE (rad²/s²)", "evaluation completed"),
                            strict=True):
            ax.set_xlabel("environment steps")
            ax.set_ylabel(name)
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

    write_recording(recording, "adapt", [(f"{m}/{entity_name(name)}", run.table,
                                          run.describe(f"{m} {name}"))
                                         for m, r in results.items() for name, run in r["runs"].items()])
    curves = {f"{m}/{label}/{key}": ([c["timesteps"] for c in curve], [c[key] for c in curve])
              for m, r in results.items() for label, curve in (("tl_td3", r["curve"]),
                                                               ("td3_scratch", r["scratch_curve"]))
              for key in ("episode_reward", "q0")}
    curves |= {f"{m}/tl_td3/evaluation_{key}": ([e["timesteps"] for e in r["evaluations"]],
                                                [float(e[key]) for e in r["evaluations"]])
               for m, r in results.items() for key in ("pqr_mse", "completed")}
    write_curves(recording.with_name(recording.stem + "_training.rrd"), "adapt", curves, timeline="step")
    metrics = {m: {**{name: {k: v for k, v in row.items() if k != "completion_reasons"} | {"recording": str(recording)}
                      for name, row in r["rows"].items()},
                   "kept_actor_of_step": r["kept_actor_of_step"],
                   "scratch_kept_actor_of_step": r["scratch_kept_actor_of_step"],
                   "td3_scratch_learned": r["scratch_learned"]["learned"],
                   "td3_scratch_summary": r["scratch_learned"]["summary"],
                   "deviation": r["c_rl"]["deviation"], "c_rl": r["c_rl"]["c_rl"],
                   "tl_td3_vs_tl_nominal": r["rows"]["tl_td3"]["pqr_mse"] / r["rows"]["tl_nominal_target"]["pqr_mse"],
                   "change_sweep": {f"x{row['size']:g}": {
                       "deviation": row["deviation"],
                       **{name: {"completed": row[name]["completed"], "pqr_mse": row[name]["pqr_mse"]}
                          for name in ("tl", "tl_td3")}} for row in r["change_sweep"]}}
               for m, r in results.items()}
    write_json(metrics, metrics_path)
    write_reports(results, project, reports, plots)
    return metrics
