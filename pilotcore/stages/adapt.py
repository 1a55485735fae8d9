"""Stage ``adapt``: residual TD3 on the updated target, beside the baselines a user would try instead.

Per maneuver (:func:`train_tl_td3`): the deviation of each design along the change from the target to
``adapt.aircraft`` is measured and sets its C_RL (``adapt.c_rl_rule``); TD3 trains a residual on top of the
frozen TL policy (``models/tl/<maneuver>``), ``adapt.n_envs`` copies side by side, each episode a whole
reference on a design of ``adapt.train_change`` from a trim of the training box (:mod:`pilotcore.learn.starts`);
the actor kept is the best on the validation starts. Then TD3 from scratch at the same budget, and every policy
is flown: at the demo trim (TL on the nominal target as the yardstick, TL, TL + TD3, the source-model NDI, TD3
from scratch), from the test starts that neither training nor selection saw (:func:`test_flights`), and along
the design change, each size at its own C_RL (:func:`change_table`).

:func:`run_maneuver` and :func:`run` compute all of it and write nothing but TD3's training checkpoints (a killed
stage resumes each training run where it stopped); :func:`write` writes the models, recordings, metrics, report
and plots.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pilotcore import maneuvers
from pilotcore.aircraft.change import Probe, differences
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.ndi import SourceModelNDI
from pilotcore.data.io import atomic_path, write_json
from pilotcore.data.schema import ReferenceIndex
from pilotcore.evaluate.figures import plot_trajectories
from pilotcore.evaluate.rollout import Rollout, WindowPolicyController, eval_record, fly_point
from pilotcore.learn import residual, starts
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.checkpoint import CHECKPOINT_ROOT, run_key
from pilotcore.learn.env import ENV_ID
from pilotcore.learn.transfer import load_transferred
from pilotcore.learn.vecenv import ManeuverTrackingVecEnv, Starts
from pilotcore.maneuvers import Maneuver
from pilotcore.maneuvers.reference import load_reference, reference_path
from pilotcore.record import entity_name, write_curves, write_recording
from pilotcore.stages.project import ProjectParams, source_params

CHECKPOINTS = CHECKPOINT_ROOT / "adapt"
"""Where the stage's TD3 training checkpoints live until its outputs are written."""


def _fly(aircraft: Any, controller: Any, reference: Any, maneuver: Any, project: ProjectParams,
         point: tuple[float, float]) -> Rollout:
    return fly_point(aircraft, controller, reference, maneuver, project.evaluate, point)


@dataclass(frozen=True)
class AdaptInputs:
    """What the stage reads."""

    tl_models: Path
    """The tl stage's policies, one directory per maneuver (``models/tl``)."""
    references: Path
    """The folder of references (``data/references``)."""
    checkpoints: Path | None = CHECKPOINTS
    """Where TD3 training checkpoints live until the outputs are written (None: none, no resume)."""


@dataclass(frozen=True)
class AdaptOutputs:
    """What the stage writes."""

    models: Path
    """``<models>/adapt/<maneuver>`` and ``<models>/adapt_scratch/<maneuver>`` go here."""
    metrics: Path
    """The metrics JSON (``metrics/adapt.json``)."""
    recording: Path
    """The Rerun recording of every flight; the training curves go beside it as ``<stem>_training.rrd``."""
    reports: Path
    """The folder of ``adapt.md`` and the figures (``reports/adapt``)."""
    plots: Path
    """The folder of the DVC plot files (``plots/adapt``)."""


@dataclass(frozen=True)
class AdaptManeuver:
    """One maneuver's adaptation: the two trained residuals and every flight of the comparisons."""

    tl_td3: residual.ResidualWeights
    """The residual trained on top of the TL policy."""
    tl_td3_card: dict[str, Any]
    """Its model card."""
    scratch: residual.ResidualWeights
    """TD3 from scratch at the same budget (no base policy)."""
    scratch_card: dict[str, Any]
    """Its model card."""
    rows: dict[str, dict[str, Any]]
    """``pilot eval`` fields per policy: ``tl_nominal_target`` (the yardstick), then on the updated target
    ``tl``, ``tl_td3``, ``ndi_source_model`` and ``td3_scratch``."""
    c_rl: dict[str, Any]
    """The measured deviation of the updated target's dynamics per surface, ``deviation``, ``c_rl`` and its
    ``rule``."""
    curve: list[dict[str, Any]]
    """TL + TD3's training episodes (``timesteps``, ``episode_reward``, ``q0``, ...)."""
    scratch_curve: list[dict[str, Any]]
    """TD3 from scratch's training episodes."""
    evaluations: list[dict[str, Any]]
    """TL + TD3's periodic evaluations (``timesteps``, ``pqr_mse``, ``completed``, ``eval_reward``)."""
    kept_actor_of_step: int
    """The step of the evaluation whose actor is kept."""
    scratch_kept_actor_of_step: int
    """The same for TD3 from scratch."""
    scratch_learned: dict[str, Any]
    """:func:`scratch_summary`: whether TD3 from scratch beat holding the trim command, in words too."""
    change_sweep: list[dict[str, Any]]
    """:func:`change_table` of TL and TL + TD3 along the design change."""
    runs: dict[str, Rollout]
    """Every flight by name, for the recording and the figures."""
    test: dict[str, dict[str, Any]]
    """:func:`test_flights`: per policy (``tl``, ``tl_td3``) and test set, the completion and PQR-MSE summary."""
    selection: dict[str, Any]
    """The kept actor's score on the starts it was selected on (``starts``, ``completion_rate``,
    ``pqr_mse_median``)."""
    designs: list[dict[str, float]]
    """Every design flown or trained on: size, measured deviation, C_RL."""

    def metrics(self, recording: Path) -> dict[str, Any]:
        """This maneuver's part of ``metrics/adapt.json``."""
        rows = self.rows
        return {**{name: {k: v for k, v in row.items() if k != "completion_reasons"} | {"recording": str(recording)}
                   for name, row in rows.items()},
                "kept_actor_of_step": self.kept_actor_of_step,
                "scratch_kept_actor_of_step": self.scratch_kept_actor_of_step,
                "td3_scratch_learned": self.scratch_learned["learned"],
                "td3_scratch_summary": self.scratch_learned["summary"],
                "deviation": self.c_rl["deviation"], "c_rl": self.c_rl["c_rl"],
                "tl_td3_vs_tl_nominal": rows["tl_td3"]["pqr_mse"] / rows["tl_nominal_target"]["pqr_mse"],
                "selection": self.selection, "test": self.test, "designs": self.designs,
                "change_sweep": {f"x{row['size']:g}": {
                    "deviation": row["deviation"], "c_rl": row["c_rl"],
                    **{name: {"completed": row[name]["completed"], "pqr_mse": row[name]["pqr_mse"]}
                       for name in ("tl", "tl_td3")}} for row in self.change_sweep}}


@dataclass(frozen=True)
class AdaptResult:
    """The stage's result: every maneuver's :class:`AdaptManeuver`."""

    maneuvers: dict[str, AdaptManeuver]
    """By maneuver id, in the order of ``sweep.maneuvers``."""

    def metrics(self, recording: Path) -> dict[str, Any]:
        """``metrics/adapt.json``."""
        return {m: r.metrics(recording) for m, r in self.maneuvers.items()}


@dataclass(frozen=True)
class Trained:
    """TL + TD3 trained on one maneuver, and what flying and judging it needs."""

    maneuver: Maneuver
    """The maneuver."""
    reference: Any
    """Its reference at the demo trim."""
    base: TorchPolicy
    """The frozen TL policy."""
    nominal_run: Rollout
    """TL on the nominal target at the demo trim (the yardstick)."""
    designs: starts.Designs
    """The designs along the change, with their deviations and C_RL."""
    measured: dict[str, Any]
    """The updated target's measured deviation per surface, its C_RL and the rule."""
    config: residual.AdaptConfig
    """``adapt`` with the updated target's C_RL."""
    model: Any
    """The trained TD3 holding the kept actor."""
    curves: dict[str, Any]
    """``episodes`` and ``evaluations`` of the training."""
    seconds: float
    """Training wall time, s."""
    card: dict[str, Any]
    """The residual's model card."""

    def selection(self) -> dict[str, Any]:
        """The kept actor's score on the starts it was chosen on."""
        kept = residual.kept_evaluation(self.curves["evaluations"], scored=True)
        return {"starts": max(1, self.config.validation_starts), "kept_actor_of_step": kept["timesteps"],
                "completion_rate": float(kept["completed"]), "pqr_mse_median": kept["pqr_mse"]}


def train_tl_td3(project: ProjectParams, maneuver_id: str, inputs: AdaptInputs) -> Trained:
    """C_RL from the measured deviation, then TD3 on top of the TL policy, its actor chosen on the validation
    starts (on the demo trim when ``adapt.validation_starts`` is 0)."""
    maneuver = maneuvers.get(maneuver_id)
    reference = load_reference(reference_path(inputs.references, project.sweep.demo_trim, maneuver_id))
    point = project.sweep.demo_trim
    base_dir = inputs.tl_models / maneuver_id
    base_model, base_card = load_transferred(base_dir)
    base = TorchPolicy(base_model)
    nominal_run = _fly(make_aircraft("target", project.fleet),
                       WindowPolicyController(base, project.evaluate.sample_dt_s), reference, maneuver, project, point)
    excursion = starts.command_excursion(nominal_run)
    designs = _designs(project, excursion)
    measured = {**residual.measured_c_rl(project.fleet, project.adapt, point[0], point[1], excursion),
                "excursion": excursion}
    config: residual.AdaptConfig = residual.replace_env(project.adapt.for_maneuver(maneuver_id), c_rl=measured["c_rl"])
    vt_box, h_box = starts.training_box(config, point)
    training = (Starts(vt_box, h_box, tuple(designs(size) for size in config.train_change), config.perturbed_fraction)
                if config.train_change or (vt_box, h_box) != ((point[0],) * 2, (point[1],) * 2) else None)
    validation = starts.validation_starts(config, point)

    def score(actor: Any) -> dict[str, Any]:
        if not validation:
            run = _fly(make_aircraft(config.aircraft, project.fleet),
                       residual.ResidualController(base, actor, reference, config.env), reference, maneuver, project,
                       point)
            return {"pqr_mse": run.metrics["pqr_mse"], "completed": run.completed}
        found = starts.summary(starts.fly_starts(validation, designs, _residual(base, actor, reference, config.env),
                                                 reference, maneuver, project.evaluate))
        return {"pqr_mse": found["pqr_mse_median"], "completed": found["completion_rate"]}

    checkpoint = inputs.checkpoints / f"{maneuver_id}-tl_td3.pt" if inputs.checkpoints is not None else None
    model, curves, seconds = residual.train(_environments(project, reference, maneuver, base, config.env, training),
                                            config, f"adapt {maneuver_id}", checkpoint,
                                            _depends(project, base_card, reference), score=score)
    kept = residual.kept_evaluation(curves["evaluations"], scored=True)["timesteps"]
    card = {"stage": "adapt", "maneuver": maneuver_id, "aircraft": config.aircraft, "env_id": ENV_ID,
            "base": {"path": str(base_dir), "weights_sha256": base_card["weights_sha256"]},
            "env": dataclasses.asdict(config.env), "net_arch": list(config.net_arch),
            "params": dataclasses.asdict(config), "c_rl": measured, "c_rl_by_size": designs.table(),
            "trim": list(point), "train_seconds": seconds, "steps_per_s": config.timesteps / seconds,
            "episodes": len(curves["episodes"]), "evaluations": curves["evaluations"], "kept_actor_of_step": kept}
    print(f"[adapt {maneuver_id}] TD3 {config.timesteps:,} steps in {seconds:.0f} s "
          f"({config.timesteps / seconds:.0f} env steps/s)", file=sys.stderr, flush=True)
    return Trained(maneuver, reference, base, nominal_run, designs, measured, config, model, curves, seconds, card)


def _environments(project: ProjectParams, reference: Any, maneuver: Maneuver, policy: Any, env: Any,
                  task: Starts | None) -> Any:
    """``make_env(n, seed, sync)`` of :func:`pilotcore.learn.residual.train` on ``adapt.aircraft``."""
    point = project.sweep.demo_trim

    def plane() -> Any:
        return make_aircraft(project.adapt.aircraft, project.fleet)

    return lambda n, seed, sync: ManeuverTrackingVecEnv(plane, reference, [point], policy, env, n, seed, sync,
                                                        starts=task, criterion=maneuver.criterion)


def _depends(project: ProjectParams, base_card: dict[str, Any], reference: Any) -> str:
    """What a training run depends on beyond its config (the key of its checkpoint)."""
    return run_key([base_card["weights_sha256"], repr(project.aircraft), dataclasses.asdict(project.evaluate),
                    project.sweep.demo_trim], reference)


def run_maneuver(project: ProjectParams, maneuver_id: str, inputs: AdaptInputs) -> AdaptManeuver:
    """:func:`train_tl_td3`, TD3 from scratch at the same budget, then every policy flown on the updated target
    at the demo trim, on the test starts and along the design change."""
    trained = train_tl_td3(project, maneuver_id, inputs)
    maneuver, reference, base, config = trained.maneuver, trained.reference, trained.base, trained.config
    model, curves, card = trained.model, trained.curves, trained.card
    curve, kept = curves["episodes"], card["kept_actor_of_step"]
    base_card = {"weights_sha256": card["base"]["weights_sha256"]}
    weights = residual.residual_weights(model)

    scratch_config = residual.replace_env(config, c_rl=config.scratch_c_rl)
    scratch_checkpoint = inputs.checkpoints / f"{maneuver_id}-td3_scratch.pt" if inputs.checkpoints else None
    scratch, scratch_curves, scratch_seconds = residual.train(
        _environments(project, reference, maneuver, None, scratch_config.env, None), scratch_config,
        f"td3-scratch {maneuver_id}", scratch_checkpoint, _depends(project, base_card, reference), keep_start=False)
    scratch_curve = scratch_curves["episodes"]
    scratch_kept = residual.kept_evaluation(scratch_curves["evaluations"], scored=False, keep_start=False)["timesteps"]
    scratch_weights = residual.residual_weights(scratch)
    scratch_card = {**card, "stage": "adapt_scratch", "base": None, "env": dataclasses.asdict(scratch_config.env),
                    "train_seconds": scratch_seconds, "steps_per_s": config.timesteps / scratch_seconds,
                    "episodes": len(scratch_curve), "evaluations": scratch_curves["evaluations"],
                    "kept_actor_of_step": scratch_kept}

    actor = weights.actor(config.net_arch, config.env)
    runs = {"tl_nominal_target": trained.nominal_run, **_flights(project, config, base, reference, maneuver, {
        "tl_td3": residual.ResidualController(base, actor, reference, config.env),
        "td3_scratch": residual.ResidualController(
            None, scratch_weights.actor(config.net_arch, scratch_config.env), reference, scratch_config.env)})}
    rows = {name: eval_record(run, maneuver_id, "target" if name == "tl_nominal_target" else config.aircraft, name,
                              "") for name, run in runs.items()}
    reference_s = float(reference[-1, ReferenceIndex.T_S] - reference[0, ReferenceIndex.T_S])
    scratch_learned = scratch_summary(scratch_curves["evaluations"], scratch_kept, runs["td3_scratch"], reference_s)
    designs = trained.designs
    test = test_flights(project, maneuver, base, reference, (actor, config.env), designs, runs)
    table = change_table(project, maneuver_id, base, reference, (actor, config.env), runs, designs=designs)
    return AdaptManeuver(weights, card, scratch_weights, scratch_card, rows, trained.measured, curve, scratch_curve,
                         curves["evaluations"], kept, scratch_kept, scratch_learned, table, runs, test,
                         trained.selection(), designs.table())


def _designs(project: ProjectParams, excursion: float) -> starts.Designs:
    """The designs along the change from the target to ``adapt.aircraft``, measured at the demo trim."""
    point = project.sweep.demo_trim
    return starts.Designs(project.fleet.targets["target"], project.fleet.targets[project.adapt.aircraft],
                          project.adapt, Probe(vt_fps=point[0], h_ft=point[1]), excursion)


def _residual(base: Any, actor: Any, reference: Any, env: Any) -> Any:
    """A factory of TL + the residual as a controller, given each aircraft row's C_RL."""
    return lambda c_rl: residual.ResidualController(base, actor, reference, env, c_rl)


def test_flights(project: ProjectParams, maneuver: Maneuver, base: TorchPolicy, reference: Any,
                 residual_of: tuple[Any, Any], designs: starts.Designs, runs: dict[str, Rollout] | None = None
                 ) -> dict[str, dict[str, Any]]:
    """TL and TL + the residual from every test start on the updated target (:func:`pilotcore.learn.starts.test_starts`
    but the change sizes): per policy and set its :func:`~pilotcore.learn.starts.summary`, and ``updated`` for the
    sets together; the flights go into ``runs`` when given."""
    sets = starts.test_starts(project.adapt, project.evaluate, project.sweep.demo_trim)
    period = project.evaluate.sample_dt_s
    controllers = {"tl": lambda c_rl: WindowPolicyController(base, period),
                   "tl_td3": _residual(base, residual_of[0], reference, residual_of[1])}
    out: dict[str, dict[str, Any]] = {}
    for name, controller in controllers.items():
        flown = {kind: starts.fly_starts(sets[kind], designs, controller, reference, maneuver, project.evaluate)
                 for kind in starts.TEST_SETS}
        out[name] = {kind: starts.summary(found) for kind, found in flown.items()}
        out[name]["updated"] = starts.summary([r for found in flown.values() for r in found])
        if runs is not None:
            runs |= {f"{name}_test_{run.rollout_id.removeprefix(maneuver.id + '-')}": run
                     for found in flown.values() for run in found if not run.rollout_id.endswith("-demo")}
    return out


def _flights(project: ProjectParams, config: residual.AdaptConfig, base: TorchPolicy, reference: Any,
             maneuver: Maneuver, residuals: dict[str, residual.ResidualController]) -> dict[str, Rollout]:
    """At the demo trim on the updated target: TL alone, TL + TD3, the source-model NDI and TD3 from scratch
    (``residuals``: the two trained controllers)."""
    point, period = project.sweep.demo_trim, project.evaluate.sample_dt_s
    updated = make_aircraft(config.aircraft, project.fleet)
    return {
        "tl": _fly(updated, WindowPolicyController(base, period), reference, maneuver, project, point),
        "tl_td3": _fly(updated, residuals["tl_td3"], reference, maneuver, project, point),
        "ndi_source_model": _fly(updated, SourceModelNDI(project.ndi, source_params(project)), reference,
                                 maneuver, project, point),
        "td3_scratch": _fly(updated, residuals["td3_scratch"], reference, maneuver, project, point),
    }


def tl_change_sweep(project: ProjectParams, tl_models: Path, references: Path, sizes: tuple[float, ...]
                    ) -> dict[str, list[dict[str, Any]]]:
    """Per maneuver, :func:`change_table` of the TL policy alone: where along the design change TL stops
    completing (``pilot change-sweep``, to choose the updated target)."""
    out = {}
    for maneuver_id in project.sweep.maneuvers:
        reference = load_reference(reference_path(references, project.sweep.demo_trim, maneuver_id))
        base = TorchPolicy(load_transferred(tl_models / maneuver_id)[0])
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


def change_table(project: ProjectParams, maneuver_id: str, base: Any, reference: Any,
                 residual_of: tuple[Any, Any] | None, runs: dict[str, Any] | None = None,
                 sizes: tuple[float, ...] | None = None, designs: starts.Designs | None = None) -> list[dict[str, Any]]:
    """TL (and TL + TD3 when ``residual_of`` is (actor, env config), at each size's own C_RL) flown on the aircraft
    at each size of the design change (``sizes``, default ``adapt.change_sweep`` and the extrapolation: 0 the
    target, 1 ``adapt.aircraft``) from the demo trim, with the measured deviation and C_RL at that size; the
    rollouts go into ``runs`` when given."""
    maneuver = maneuvers.get(maneuver_id)
    point = project.sweep.demo_trim
    designs = designs if designs is not None else _designs(project, 1.0)
    chosen = sorted({*project.adapt.change_sweep, starts.EXTRAPOLATION}) if sizes is None else list(sizes)
    sweep = [starts.Start(f"change-x{size:g}", point[0], point[1], size) for size in chosen]
    period = project.evaluate.sample_dt_s
    policies: dict[str, Any] = {"tl": lambda c_rl: WindowPolicyController(base, period)}
    if residual_of is not None:
        policies["tl_td3"] = _residual(base, residual_of[0], reference, residual_of[1])
    flown = {name: starts.fly_starts(sweep, designs, controller, reference, maneuver, project.evaluate)
             for name, controller in policies.items()}
    rows = []
    for i, size in enumerate(chosen):
        design = designs(size)
        row: dict[str, Any] = {"size": size, "deviation": designs.deviations[size], "c_rl": design.c_rl}
        for name, found in flown.items():
            run = found[i]
            row[name] = {"completed": run.completed, "pqr_mse": run.metrics["pqr_mse"],
                         "terminated_reason": run.terminated_reason or None,
                         "completion_reasons": list(run.completion_reasons)}
            if runs is not None:
                runs[f"{name}_change_x{size:g}"] = run
        rows.append(row)
    return rows


def _changes(project: ProjectParams) -> str:
    """The updated target's parameters that differ from the target's, as ``name target -> updated``."""
    nominal, updated = project.fleet.targets["target"], project.fleet.targets[project.adapt.aircraft]
    return ", ".join(f"{name} {a:g} -> {b:g}" for name, a, b in differences(nominal, updated))


def _outcome(row: dict[str, Any]) -> str:
    return "yes" if row["completed"] else f"no ({row['terminated_reason'] or '; '.join(row['completion_reasons'])})"


def write_reports(results: dict[str, AdaptManeuver], project: ProjectParams, reports: Path, plots: Path) -> None:
    """``adapt.md`` (the change, TL vs TL+TD3 and the baselines, the change-size table, the learning curve),
    3D trajectories and training curves as PNG, and the curves as DVC plot files under ``plots``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = project.adapt
    measured = next(iter(results.values())).c_rl
    lines = ["# Residual TD3 on the updated target", "",
             f"Updated target (`{config.aircraft}`): {_changes(project) or 'no change'}.", "",
             f"Measured deviation of its dynamics from the target's (doublet on each surface at "
             f"{project.sweep.demo_vt_fps:g} ft/s / {project.sweep.demo_h_ft:,.0f} ft, relative change of the "
             f"body-rate response): elevator {measured['elevator']:.3f}, aileron {measured['aileron']:.3f}, rudder "
             f"{measured['rudder']:.3f}; deviation {measured['deviation']:.3f}. C_RL {measured['c_rl']:.3g} "
             f"({measured['rule']}).", "",
             "TD3 residual on the frozen TL policy, "
             + ", ".join(f"{config.for_maneuver(m).timesteps:,} environment steps for {m}" for m in results) + " "
             f"({config.n_envs} environments side by side, {config.updates_per_step:g} gradient steps per "
             f"environment step); PQR-MSE in rad²/s² at the demo trim.", ""]
    for maneuver, result in results.items():
        rows = result.rows
        lines += [f"## {maneuver}", "",
                  f"Training: {len(result.curve)} episodes; the actor kept is the best evaluation (every "
                  f"{config.eval_every} steps, step 0 = TL alone; completed first, then the lowest PQR-MSE): step "
                  f"{result.kept_actor_of_step}. TD3 from scratch: "
                  f"{result.scratch_learned['summary']}.", "",
                  "| policy | aircraft | P | Q | R | PQR | completed |", "|---|---|---|---|---|---|---|"]
        for row in rows.values():
            lines.append(f"| {row['policy']} | {row['aircraft']} | {row['p_mse']:.4g} | {row['q_mse']:.4g} | "
                         f"{row['r_mse']:.4g} | {row['pqr_mse']:.4g} | {_outcome(row)} |")
        ratio = rows["tl_td3"]["pqr_mse"] / rows["tl_nominal_target"]["pqr_mse"]
        lines += ["", f"TL+TD3 on the updated target / TL on the nominal target: {ratio:.2f}x (goal <= 1.5x).", "",
                  "Size of the design change (0: the target, 1: the updated target):", "",
                  "| change | deviation | C_RL | TL PQR | TL completed | TL+TD3 PQR | TL+TD3 completed |",
                  "|---|---|---|---|---|---|---|"]
        for row in result.change_sweep:
            lines.append(f"| x{row['size']:g}{' (extrapolation)' if row['size'] > 1.0 else ''} | "
                         f"{row['deviation']:.3f} | {row['c_rl']:.3g} | {row['tl']['pqr_mse']:.4g} | "
                         f"{_outcome(row['tl'])} | {row['tl_td3']['pqr_mse']:.4g} | {_outcome(row['tl_td3'])} |")
        selection = result.selection
        lines += ["", f"Selection and test (the actor was chosen on {selection['starts']} validation start(s); the "
                  "test starts are on the updated target and neither training nor selection saw them):", "",
                  "| starts | TL completed | TL PQR median | TL+TD3 completed | TL+TD3 PQR median |",
                  "|---|---|---|---|---|",
                  f"| selection ({selection['starts']}) | | | {selection['completion_rate']:.0%} | "
                  f"{selection['pqr_mse_median']:.4g} |"]
        for kind in (*starts.TEST_SETS, "updated"):
            tl, ours = result.test["tl"][kind], result.test["tl_td3"][kind]
            lines.append(f"| test: {'all' if kind == 'updated' else kind.replace('_', '-')} | "
                         f"{tl['completed']}/{tl['of']} | {tl['pqr_mse_median']:.4g} | "
                         f"{ours['completed']}/{ours['of']} | {ours['pqr_mse_median']:.4g} |")
        lines += ["", "Learning curve (TL + the residual flown through the evaluator):", "",
                  "| step | PQR | completed |", "|---|---|---|"]
        lines += [f"| {e['timesteps']} | {e['pqr_mse']:.4g} | {'yes' if e['completed'] else 'no'} |"
                  for e in result.evaluations]
        lines.append("")
        runs = result.runs
        plot_trajectories({"TL on the nominal target": runs["tl_nominal_target"].table,
                           "TL on the updated target": runs["tl"].table,
                           "TL+TD3 on the updated target": runs["tl_td3"].table},
                          f"{maneuver}: TL vs TL+TD3", reports / f"{maneuver}_trajectory.png")
        write_json({"curve": result.curve}, plots / f"{maneuver}.json")
        write_json({"evaluations": [{**e, "completed": int(e["completed"])} for e in result.evaluations]},
                   plots / f"{maneuver}_evaluations.json")
        fig, axes = plt.subplots(1, 3, figsize=(15, 4), constrained_layout=True)
        for label, curve in (("TL+TD3", result.curve), ("TD3 from scratch", result.scratch_curve)):
            if curve:
                axes[0].plot([c["timesteps"] for c in curve], [c["episode_reward"] for c in curve], label=label)
        evaluations = result.evaluations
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


def run(project: ProjectParams, inputs: AdaptInputs) -> AdaptResult:
    """:func:`run_maneuver` for every maneuver in turn (the ``adapt`` flow runs them side by side)."""
    return AdaptResult({m: run_maneuver(project, m, inputs) for m in project.sweep.maneuvers})


def write(project: ProjectParams, result: AdaptResult, outputs: AdaptOutputs) -> dict[str, Any]:
    """Both residuals of every maneuver, the Rerun recordings of all flights and of the training curves,
    ``metrics/adapt.json``, the report and the plots; returns the metrics."""
    for m, r in result.maneuvers.items():
        residual.save_weights(r.tl_td3, outputs.models / "adapt" / m, r.tl_td3_card)
        residual.save_weights(r.scratch, outputs.models / "adapt_scratch" / m, r.scratch_card)
    recording = outputs.recording
    write_recording(recording, "adapt", [(f"{m}/{entity_name(name)}", run.table, run.describe(f"{m} {name}"))
                                         for m, r in result.maneuvers.items() for name, run in r.runs.items()])
    curves = {f"{m}/{label}/{key}": ([c["timesteps"] for c in curve], [c[key] for c in curve])
              for m, r in result.maneuvers.items() for label, curve in (("tl_td3", r.curve),
                                                                        ("td3_scratch", r.scratch_curve))
              for key in ("episode_reward", "q0")}
    curves |= {f"{m}/tl_td3/evaluation_{key}": ([e["timesteps"] for e in r.evaluations],
                                                [float(e[key]) for e in r.evaluations])
               for m, r in result.maneuvers.items() for key in ("pqr_mse", "completed")}
    write_curves(recording.with_name(recording.stem + "_training.rrd"), "adapt", curves, timeline="step")
    metrics = result.metrics(recording)
    write_json(metrics, outputs.metrics)
    write_reports(result.maneuvers, project, outputs.reports, outputs.plots)
    return metrics
