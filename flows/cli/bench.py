"""Benchmarks (ratios against a baseline measured in the same run)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from flows.cli.common import (
    JsonOption,
    ParamsOption,
    ReferencesOption,
    TlModelsOption,
    print_json,
    require_policies,
)
from pilotcore import maneuvers
from pilotcore.bench import adapt, bc, cdagger, tl
from pilotcore.bench.sim import bench_sim
from pilotcore.data.io import atomic_path
from pilotcore.errors import PilotcoreError
from pilotcore.learn.policy import PolicyArchitecture
from pilotcore.maneuvers.reference import load_reference, reference_path
from pilotcore.stages import sweep
from pilotcore.stages.project import GridConfig, load_params, source_params

app = typer.Typer(name="bench", help=__doc__)


@app.command("sim")
def bench_sim_command(
    params: ParamsOption = Path("params.yaml"),
    sizes: Annotated[str | None, typer.Option("--sizes", help="Comma-separated batch sizes.")] = None,
    min_seconds: Annotated[float | None, typer.Option("--min-seconds", help="Seconds per measurement.")] = None,
    fmu: Annotated[str, typer.Option("--fmu", help="Also an FMU target (its mapping beside it), at N = 1 and 16.")]
    = "",
    as_json: JsonOption = False,
) -> None:
    """Source-model aircraft-steps/s at several batch sizes vs JSBSim's f16 (and an FMU) in the same run."""
    project = load_params(params)
    batch_sizes = project.bench.batch_sizes if sizes is None else tuple(int(s) for s in sizes.split(","))
    seconds = project.bench.min_seconds if min_seconds is None else min_seconds
    result = bench_sim(source_params(project), batch_sizes, seconds, fmu=fmu)
    if as_json:
        print_json(result)
        return
    reference = result["jsbsim"][0]["aircraft_steps_per_s"]
    typer.echo(f"{'backend':>10} {'N':>6} {'steps/s':>14} {'x JSBSim':>9} {'peak RSS MB':>12}")
    for row in result["source"]:
        typer.echo(f"{'source':>10} {row['n']:>6} {row['aircraft_steps_per_s']:>14,.0f} "
                   f"{row['aircraft_steps_per_s'] / reference:>9.1f} {row['peak_rss_mb']:>12.0f}")
    for row in result["jsbsim"]:
        typer.echo(f"{'jsbsim:' + row['model']:>10} {row['n']:>6} {row['aircraft_steps_per_s']:>14,.0f} {1.0:>9.1f}")
    for row in result["jsbsim_interface"]:
        typer.echo(f"{'target':>10} {row['n']:>6} {row['aircraft_steps_per_s']:>14,.0f} "
                   f"{row['aircraft_steps_per_s'] / reference:>9.2f}   (JSBSim through JSBSimAircraft)")
    for row in result["fmu_interface"]:
        typer.echo(f"{'fmu':>10} {row['n']:>6} {row['aircraft_steps_per_s']:>14,.0f} "
                   f"{row['aircraft_steps_per_s'] / reference:>9.2f}   ({row['fmu']} through FmuAircraft)")
    typer.echo(f"second process start: {result['process_start']['second_process_s']:.2f} s")


@app.command("tl")
def bench_tl_command(
    source_model: Annotated[Path, typer.Option("--source-model", help="A source policy directory.")]
    = Path("models/cdagger/chandelle"),
    demo: Annotated[Path, typer.Option("--demo", help="The target demonstration.")]
    = Path("datasets/demos/chandelle_vt750_h15000.parquet"),
    epochs: Annotated[int, typer.Option("--epochs", help="Epochs timed per variant.")] = 100,
    as_json: JsonOption = False,
) -> None:
    """Transfer-learning fine-tuning: cached frozen layers vs the plain forward pass, in this process."""
    if epochs < 1:
        raise PilotcoreError(f"--epochs: must be >= 1, got {epochs}")
    rows = tl.bench(source_model, demo, epochs)
    if as_json:
        print_json(rows)
        return
    for name in ("plain", "cached"):
        r = rows[name]
        typer.echo(f"{name:>7}: {r['epochs_per_s']:8.1f} epochs/s   2,000 epochs in {r['paper_2000_epochs_s']:7.1f} s")
    typer.echo(f"speedup cached vs plain: {rows['speedup_cached_vs_plain']:.1f}x   "
               f"peak RSS {rows['peak_rss_mb']:.0f} MB")


@app.command("adapt")
def bench_adapt_command(
    params: ParamsOption = Path("params.yaml"),
    maneuver: Annotated[str, typer.Option("--maneuver", help="split_s or chandelle.")] = "split_s",
    tl_models: TlModelsOption = Path("models/tl"),
    references: ReferencesOption = Path("data/references"),
    timesteps: Annotated[int, typer.Option("--timesteps", help="Environment steps per row.")] = 20000,
    paper_size_base: Annotated[bool, typer.Option(
        "--paper-size-base", help="Time with an untrained base policy of the paper's size (the paper profile's "
        "cost per call); its tracking numbers mean nothing.")] = False,
    only: Annotated[int | None, typer.Option("--only", help="Run the first row and this row only.")] = None,
    as_json: JsonOption = False,
) -> None:
    """Residual TD3's levers side by side, from the paper's single-environment TD3 to params.yaml's, each at the
    same number of environment steps: steps/s and what the kept actor flies."""
    if timesteps < 1:
        raise PilotcoreError(f"--timesteps: must be >= 1, got {timesteps}")
    project = load_params(params)
    maneuvers.get(maneuver)
    require_policies("--tl-models", tl_models, (maneuver,), "tl")
    result = adapt.bench(project, maneuver, tl_models, references, timesteps, paper_size_base, only)
    if as_json:
        print_json(result)
        return
    alone = result["tl_alone"]
    typer.echo(f"{maneuver} on {result['aircraft']} (deviation {result['deviation']:.3f}, C_RL {result['c_rl']:.3g}); "
               f"TL alone: PQR-MSE {alone['pqr_mse']:.3e}, {'completed' if alone['completed'] else 'not completed'}")
    typer.echo(f"{'lever':<46} {'steps/s':>8} {'x':>5} {'kept':>6} {'PQR-MSE':>9} completed")
    for r in result["rows"]:
        typer.echo(f"{r['lever']:<46} {r['steps_per_s']:>8.0f} {r['speedup_vs_single_env']:>5.1f} "
                   f"{r['kept_actor_of_step']:>6} {r['pqr_mse']:>9.3e} {'yes' if r['completed'] else 'no'}")
    typer.echo(f"peak RSS {result['peak_rss_mb']:.0f} MB")


@app.command("sweep")
def bench_sweep_command(
    params: ParamsOption = Path("params.yaml"),
    references: ReferencesOption = Path("data/references"),
    report: Annotated[Path | None, typer.Option("--report", help="Also write the PQR-MSE grid table here.")] = None,
    as_json: JsonOption = False,
) -> None:
    """The paper-grid NDI sweep (vt 600..900 step 50 x 8 altitudes 10,000..20,000 ft, both maneuvers), timed."""
    project = load_params(params)
    grid = GridConfig(vt_fps=tuple(np.arange(600.0, 901.0, 50.0)), h_ft=tuple(np.linspace(10000.0, 20000.0, 8)))
    project = dataclasses.replace(project, sweep=dataclasses.replace(project.sweep, grid=grid, chunks=1))
    rows: list[dict[str, Any]] = []
    flown: dict[str, Any] = {}
    for chunk in sweep.chunks(project):
        reference = load_reference(reference_path(references, project.sweep.demo_trim, chunk.maneuver))
        start = time.perf_counter()
        rollouts = sweep.run_chunk(project, chunk, reference)
        wall = time.perf_counter() - start
        flown[chunk.maneuver] = rollouts
        simulated = sum(r.duration_s for r in rollouts)
        rows.append({"maneuver": chunk.maneuver, "trims": len(rollouts),
                     "completed": sum(r.completed for r in rollouts),
                     "samples": sum(len(r.table) for r in rollouts), "wall_s": wall,
                     "simulated_aircraft_s_per_wall_s": simulated / wall})
    result = {"sweep": rows, "total_wall_s": sum(r["wall_s"] for r in rows)}
    if report is not None:
        with atomic_path(report) as tmp:
            tmp.write_text(sweep.report_markdown(flown).replace("over the trim grid", "over the paper's grid"))
    if as_json:
        print_json(result)
        return
    for r in rows:
        typer.echo(f"{r['maneuver']:>10}: {r['completed']}/{r['trims']} completed, {r['samples']} samples, "
                   f"{r['wall_s']:.1f} s wall, {r['simulated_aircraft_s_per_wall_s']:.0f}x real time")
    typer.echo(f"total {result['total_wall_s']:.1f} s")


@app.command("bc")
def bench_bc_command(
    seconds: Annotated[float, typer.Option("--seconds", help="Seconds per measurement.")] = 5.0,
    quick: Annotated[bool, typer.Option("--quick", help="The quick profile's small network instead.")] = False,
    batch_sizes: Annotated[str, typer.Option(
        "--batch-sizes", help="Comma-separated batch sizes for the training-loop rows.")] = "64,256",
    fit_windows: Annotated[int, typer.Option("--fit-windows", help="Windows of the training-loop epoch.")] = 2048,
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Training windows/s (float32 vs bfloat16 autocast; the training loop per batch size), paper epoch time,
    inference for 56 aircraft; on params.yaml's ``bc.threads`` torch threads, as the pipeline trains."""
    try:
        sizes = tuple(int(b) for b in batch_sizes.split(","))
    except ValueError:
        raise PilotcoreError(f"--batch-sizes: expected comma-separated integers, got '{batch_sizes}'") from None
    if not sizes or min(sizes) < 1 or fit_windows < max(sizes):
        raise PilotcoreError(f"--batch-sizes/--fit-windows: need sizes >= 1 and at most {fit_windows} windows")
    project = load_params(params)
    arch = project.bc.architecture if quick else PolicyArchitecture()
    result = bc.bench(arch, seconds, threads=project.bc.threads, batch_sizes=sizes, fit_windows=fit_windows)
    if as_json:
        print_json(result)
        return
    typer.echo(f"parameters: {result['parameters']['total']:,}")
    typer.echo(f"kernels: {result['kernels']['mode']} ({result['kernels']['cpu']})")
    for name in ("float32", "bfloat16_autocast"):
        row = result[name]
        typer.echo(f"{name:>18}: " + (f"{row['train_windows_per_s']:,.0f} windows/s, paper epoch "
                                      f"{row['paper_epoch_s']:.0f} s" if row else "native kernels only"))
    typer.echo(f"training loop (fit), one epoch of {fit_windows} windows:")
    for name, row in result["fit"].items():
        typer.echo(f"{name:>18}: {row['windows_per_s']:,.0f} windows/s, {row['vs_float32_batch64']:.2f}x float32 "
                   "batch 64")
    inference = result["inference_56_aircraft"]
    typer.echo(f"inference, 56 aircraft: {inference['policy_calls_per_s']:,.0f} calls/s; "
               f"peak RSS {result['peak_rss_mb']:.0f} MB")


@app.command("cdagger")
def bench_cdagger_command(
    profile: Annotated[Path | None, typer.Option("--profile", help="A profile overlay (params-paper.yaml): its "
                                                 "grid, policy and C-DAgger budget.")] = None,
    maneuver: Annotated[str, typer.Option("--maneuver", help="The maneuver flown.")] = "chandelle",
    flight_s: Annotated[float, typer.Option("--flight-seconds", help="Seconds of the reference flown per "
                                            "rollout measurement (scaled to the whole maneuver).")] = 3.0,
    train_windows: Annotated[int, typer.Option("--train-windows", help="Windows of the timed training epoch "
                                               "(0: the profile's per-iteration count).")] = 0,
    iterations_of: Annotated[Path | None, typer.Option("--iterations-of", help="A finished cdagger stage's models "
                                                       "(models/cdagger): fly each of its iterations' gain search "
                                                       "and evaluation again, before and after the cheaper search, "
                                                       "with the policies that flew them.")] = None,
    bc_models: Annotated[Path, typer.Option("--bc-models", help="With --iterations-of: the policies that flew "
                                            "iteration 1.")] = Path("models/bc"),
    references: ReferencesOption = Path("data/references"),
    params: ParamsOption = Path("params.yaml"),
    as_json: JsonOption = False,
) -> None:
    """Where one C-DAgger iteration's time goes (gain search, evaluation, retraining) on one thread, with the
    earlier paper budget (3 epochs on 8,000 windows) and the profile's; bfloat16 inference beside float32. With
    --iterations-of, a finished run's iterations before and after the cheaper search, checked identical."""
    if profile is not None and not profile.is_file():
        raise PilotcoreError(f"--profile: {profile}: no such profile file")
    if iterations_of is not None:
        _bench_iterations(load_params(params, profile), maneuver, references, bc_models, iterations_of, as_json)
        return
    if flight_s <= 0.1:
        raise PilotcoreError(f"--flight-seconds: must be more than 0.1, got {flight_s:g}")
    if train_windows < 0:
        raise PilotcoreError(f"--train-windows: must be 0 or more, got {train_windows}")
    project = load_params(params, profile)
    result = cdagger.bench(project, maneuvers.get(maneuver), references, flight_s, train_windows)
    if as_json:
        print_json(result)
        return
    count = result["aircraft"]
    typer.echo(f"{maneuver} ({result['duration_s']:.1f} s, {result['flown_s']:.1f} s flown per measurement), "
               f"one thread; aircraft: gain search {count['gain_search']}, evaluation {count['evaluation']} + "
               f"{count['perturbed']}")
    typer.echo(f"kernels: {result['kernels']['mode']} ({result['kernels']['cpu']})")
    for name in ("float32", "bfloat16"):
        row = result[name]
        typer.echo(f"{name:>9} inference: " + (f"gain search {row['gain_search_s']:.0f} s, evaluation "
                                               f"{row['evaluation_s']:.0f} s" if row else "native kernels only"))
    if result["bfloat16_rollout_speedup"] is not None:
        typer.echo(f"bfloat16 rollouts {result['bfloat16_rollout_speedup']:.2f}x float32 (largest command "
                   f"difference {result['bfloat16_max_command_difference']:.2g})")
    typer.echo(f"training {result['training']['windows_per_s']:.0f} windows/s")
    for name in ("before", "after"):
        row = result[name]
        typer.echo(f"{name:>6}: {row['epochs_per_iteration']} epochs x {row['max_train_windows']} windows, epoch "
                   f"{row['epoch_s']:.0f} s, training {row['training_s']:.0f} s, iteration {row['iteration_s']:.0f} s "
                   f"(training {row['training_share']:.0%})")
    typer.echo(f"after / before: training {result['after_vs_before_training']:.2f}x, iteration "
               f"{result['after_vs_before_iteration']:.2f}x")


def _bench_iterations(project: Any, maneuver: str, references: Path, bc_models: Path, models: Path,
                      as_json: bool) -> None:
    if not (models / maneuver).is_dir() or not any((models / maneuver).glob("iter_*/card.json")):
        raise PilotcoreError(f"--iterations-of: {models / maneuver}: no finished iterations (run the cdagger stage)")
    if not (bc_models / maneuver).is_dir():
        raise PilotcoreError(f"--bc-models: {bc_models / maneuver}: no such model directory")
    result = cdagger.bench_search(project, maneuvers.get(maneuver), references, bc_models, models)
    if as_json:
        print_json(result)
        return
    typer.echo(f"{maneuver}: {result['aircraft']['gain_search']} aircraft in the gain search, one thread; kernels: "
               f"{result['kernels']['mode']} ({result['kernels']['cpu']})")
    typer.echo("iteration | gain search before / after | feasible gains (given up) | evaluation before / after | "
               "retraining | identical")
    for row in result["iterations"]:
        typer.echo(f"it{row['iteration']} | {row['gain_search_before_s']:.1f} s / {row['gain_search_after_s']:.1f} s | "
                   f"{row['feasible']} ({row['given_up']}) | {row['evaluation_before_s']:.1f} s / "
                   f"{row['evaluation_after_s']:.1f} s | {row['training_s']:.1f} s | "
                   f"{'yes' if row['search_identical'] and row['evaluation_identical'] else 'NO'}")
    total = result["total"]
    typer.echo(f"all: gain search {total['gain_search_before_s']:.0f} s -> {total['gain_search_after_s']:.0f} s "
               f"({result['gain_search_speedup']:.2f}x), evaluation {total['evaluation_before_s']:.0f} s -> "
               f"{total['evaluation_after_s']:.0f} s ({result['evaluation_speedup']:.2f}x), iterations "
               f"{result['iterations_before_s']:.0f} s -> {result['iterations_after_s']:.0f} s "
               f"({result['iterations_speedup']:.2f}x); identical: {'yes' if result['identical'] else 'NO'}")
