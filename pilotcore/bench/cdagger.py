"""``pilot bench cdagger``: where one C-DAgger iteration's time goes with a profile's policy and grid.

An iteration is three kinds of work: the gain search (every candidate gain from every grid trim in one batch,
the learner called every sample period and the NDI expert every step), the evaluation of the learner alone (the
grid and off-grid trims in one batch, the perturbed starts in a second) and the retraining. Each is measured here
on its own, in this process, on one thread (what each maneuver's worker process has when the two run side by
side): the rollouts fly the first ``flight_s`` seconds of the maneuver's reference and are scaled to its whole
duration (every aircraft is stepped to the end: the gain search's expert keeps them flying), the retraining runs
one epoch of the profile's window count and is scaled to its epochs. The same parts with the previous budget
("before": 3 epochs on 8,000 windows) and the profile's ("after") give the iteration's time and the share of
each part, and bfloat16 inference (a lever for the rollouts, not used by the pipeline) is timed beside the
float32 the pipeline flies with, with its largest command difference.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pilotcore import kernels
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.data.schema import ReferenceIndex
from pilotcore.evaluate.coverage import fly_sets, off_grid_points
from pilotcore.evaluate.rollout import WindowPolicyController
from pilotcore.learn import cores
from pilotcore.learn.bc import TorchPolicy, Windows, fit
from pilotcore.learn.cdagger import Settings, choose_gain, fly_candidates
from pilotcore.learn.policy import N_FEATURES, CompositeLSTMPolicy, features_from_windows, load_model
from pilotcore.maneuvers.reference import PAPER_TRIM, load_reference, reference_path

BEFORE = {"epochs_per_iteration": 3, "max_train_windows": 8000}
"""The paper profile's earlier C-DAgger budget per iteration."""


class Bfloat16Policy(TorchPolicy):
    """:class:`TorchPolicy` with bfloat16 autocast around the forward pass."""

    def __call__(self, observations: Any) -> Any:
        feats = features_from_windows(observations, self.limits)[:, 1:]
        with torch.no_grad(), cores.one_thread(), torch.autocast("cpu", dtype=torch.bfloat16):
            commands = self.model.commands(self.model.normalise(torch.as_tensor(feats, dtype=torch.float32)))
        return np.asarray(commands.float().numpy(), dtype=np.float64)


def _rollout_seconds(settings: Settings, policy: Any, reference: Any, maneuver: Any,
                     points: list[tuple[float, float]], gains: tuple[float, ...]) -> float:
    start = time.perf_counter()
    fly_candidates(settings, policy, reference, maneuver, points, gains)
    return time.perf_counter() - start


def bench(project: Any, maneuver: Any, references: Any, flight_s: float = 3.0,
          train_windows: int = 0) -> dict[str, Any]:
    """The parts of one iteration of ``maneuver`` under ``project`` (its grid, policy size, C-DAgger budget)."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    reference = load_reference(reference_path(references, project.sweep.demo_trim, maneuver.id))
    t = ReferenceIndex.T_S
    duration = float(reference[-1, t] - reference[0, t])
    short = reference[reference[:, t] - reference[0, t] <= flight_s]
    scale = duration / float(short[-1, t] - short[0, t])
    arch = project.bc.architecture
    model = CompositeLSTMPolicy(arch, np.zeros(N_FEATURES), np.ones(N_FEATURES))
    settings = Settings(project.cdagger, project.bc, project.ndi, project.evaluate, project.fleet, project.airframes)
    grid = list(project.sweep.grid.points())
    gains = tuple(project.cdagger.gain_candidates)
    evaluation = [*grid, *off_grid_points(project.evaluate)]
    perturbed = [project.sweep.demo_trim] * project.evaluate.perturbed_starts
    rows: dict[str, Any] = {"maneuver": maneuver.id, "duration_s": duration, "flown_s": duration / scale,
                            "aircraft": {"gain_search": len(grid) * len(gains), "evaluation": len(evaluation),
                                         "perturbed": len(perturbed)}}
    warm = reference[reference[:, t] - reference[0, t] <= 0.2]
    policies = {"float32": TorchPolicy, "bfloat16": Bfloat16Policy}
    if not kernels.bfloat16_allowed():  # oneDNN's bfloat16 LSTM: native kernels only
        del policies["bfloat16"]
    for make in policies.values():  # first calls (kernels, caches) not timed
        _rollout_seconds(settings, make(model), warm, maneuver, grid[:2], gains[:1])
    rows["bfloat16"] = rows["bfloat16_max_command_difference"] = rows["bfloat16_rollout_speedup"] = None
    for name, make in policies.items():
        policy = make(model)
        search = _rollout_seconds(settings, policy, short, maneuver, grid, gains) * scale
        # The learner alone, timed with the expert flying (lambda 0 at gain 0) so no aircraft departs early.
        alone = sum(_rollout_seconds(settings, policy, short, maneuver, pts, (0.0,)) for pts in
                    (evaluation, perturbed) if pts) * scale
        rows[name] = {"gain_search_s": search, "evaluation_s": alone}
    if "bfloat16" in policies:
        window_batch = torch.rand(len(grid) * len(gains), arch.window, N_FEATURES)
        with torch.no_grad():
            exact = model.commands(window_batch)
            with torch.autocast("cpu", dtype=torch.bfloat16):
                low = model.commands(window_batch).float()
        rows["bfloat16_max_command_difference"] = float((exact - low).abs().max())
        rows["bfloat16_rollout_speedup"] = ((rows["float32"]["gain_search_s"] + rows["float32"]["evaluation_s"])
                                            / (rows["bfloat16"]["gain_search_s"] + rows["bfloat16"]["evaluation_s"]))
    windows = train_windows or max(project.cdagger.max_train_windows, BEFORE["max_train_windows"])
    rng = np.random.default_rng(0)
    train = Windows(rng.random((windows, arch.window, N_FEATURES)), rng.random((windows, 4)), [])
    validation = Windows(train.inputs[: windows // 3], train.targets[: windows // 3], [])
    config = dataclasses.replace(project.bc, epochs=1, threads=1, learning_rate=project.cdagger.learning_rate)
    result = fit(model, train, validation, config, label="bench cdagger")
    per_window_s = result["train_seconds"] / windows  # its validation pass included
    rows["training"] = {"windows_per_s": result["windows_per_s"], "batch_size": project.bc.batch_size,
                        "bf16": project.bc.bf16}
    budgets = {"before": BEFORE, "after": {"epochs_per_iteration": project.cdagger.epochs_per_iteration,
                                           "max_train_windows": project.cdagger.max_train_windows}}
    for name, budget in budgets.items():
        train_s = per_window_s * budget["max_train_windows"] * budget["epochs_per_iteration"]
        parts = {"gain_search_s": rows["float32"]["gain_search_s"], "evaluation_s": rows["float32"]["evaluation_s"],
                 "training_s": train_s}
        total = sum(parts.values())
        rows[name] = {**budget, "epoch_s": per_window_s * budget["max_train_windows"], **parts, "iteration_s": total,
                      "training_share": train_s / total}
    rows["after_vs_before_training"] = rows["after"]["training_s"] / rows["before"]["training_s"]
    rows["after_vs_before_iteration"] = rows["after"]["iteration_s"] / rows["before"]["iteration_s"]
    rows["kernels"] = kernels.describe(1)
    return rows


def _epoch_seconds_per_window(project: Any, arch: Any) -> float:
    """One training epoch of ``cdagger.max_train_windows`` random windows (and its validation pass), per window."""
    windows = project.cdagger.max_train_windows or 6000
    rng = np.random.default_rng(0)
    train = Windows(rng.random((windows, arch.window, N_FEATURES)), rng.random((windows, 4)), [])
    validation = Windows(train.inputs[: windows // 3], train.targets[: windows // 3], [])
    model = CompositeLSTMPolicy(arch, np.zeros(N_FEATURES), np.ones(N_FEATURES))
    config = dataclasses.replace(project.bc, epochs=1, threads=1, learning_rate=project.cdagger.learning_rate)
    return float(fit(model, train, validation, config, label="bench cdagger")["train_seconds"]) / windows


class WholeBatch:
    """A policy without the ``rows`` method: every call runs the whole batch (the search before it gave up
    candidates and skipped ended rows)."""

    def __init__(self, policy: TorchPolicy) -> None:
        self.policy, self.window_rows = policy, policy.window_rows

    def __call__(self, observations: Any) -> Any:
        return self.policy(observations)


def _same_rollouts(a: list[Any], b: list[Any]) -> bool:
    return all(np.array_equal(x.table, y.table) and x.terminated_reason == y.terminated_reason
               for x, y in zip(a, b, strict=True))


def bench_search(project: Any, maneuver: Any, references: Any, bc_models: Any, models: Any) -> dict[str, Any]:
    """Each iteration of a finished ``cdagger`` stage run again, as it flew, with the policy that flew it (the BC
    policy for iteration 1, iteration k - 1's for k): the gain search and the evaluation over the whole maneuver,
    once as before (every gain flown to the end, every row run through the policy at every period) and once as
    the stage flies them now (infeasible gains given up, ended rows skipped), timed in this process on one
    thread, with the check that the chosen gain's data, every feasible gain's rollouts and the evaluation are
    identical. The retraining, unchanged, is one epoch of the profile's window count timed here, times the epochs
    each iteration ran (its card)."""
    torch.set_num_threads(1)
    settings = Settings(project.cdagger, project.bc, project.ndi, project.evaluate, project.fleet, project.airframes)
    reference = load_reference(reference_path(references, project.sweep.demo_trim, maneuver.id))
    grid = list(project.sweep.grid.points())
    points = [PAPER_TRIM, *[p for p in grid if p != PAPER_TRIM]]
    gains = tuple(project.cdagger.gain_candidates)
    folder = Path(models) / maneuver.id
    done = sorted(int(p.name.split("_")[1]) for p in folder.glob("iter_*") if (p / "card.json").is_file())
    per_window_s = _epoch_seconds_per_window(project, load_model(folder / f"iter_{done[0]}")[0].arch)
    rows = []
    for k in done:
        model, _ = load_model(Path(bc_models) / maneuver.id if k == 1 else folder / f"iter_{k - 1}")
        _, card = load_model(folder / f"iter_{k}")
        policy = TorchPolicy(model)
        row: dict[str, Any] = {"iteration": k}
        searches = {}
        for name, flown, give_up in (("before", WholeBatch(policy), False), ("after", policy, True)):
            start = time.perf_counter()
            searches[name] = fly_candidates(settings, flown, reference, maneuver, points, gains,
                                            give_up=give_up, iteration=k)["candidates"]
            row[f"gain_search_{name}_s"] = time.perf_counter() - start
        before, after = searches["before"], searches["after"]
        best = choose_gain(gains, np.array([c["lambda_sum"] for c in before]),
                           np.array([c["feasible"] for c in before]))
        kept = int(np.argmin(gains))
        row["gain"], row["feasible"] = gains[best], int(sum(c["feasible"] for c in before))
        row["given_up"] = int(sum(c["given_up"] for c in after))
        row["search_identical"] = bool(
            [c["feasible"] for c in before] == [c["feasible"] for c in after]
            and all(_same_rollouts(b["rollouts"], a["rollouts"])
                    for i, (b, a) in enumerate(zip(before, after, strict=True)) if b["feasible"] or i == kept)
            and all(np.array_equal(x, y) for x, y in zip(before[best]["tables"], after[best]["tables"], strict=True)))
        sets = {}
        for name, flown in (("before", WholeBatch(policy)), ("after", policy)):
            start = time.perf_counter()
            sets[name] = fly_sets(make_aircraft("source", settings.fleet),
                                  WindowPolicyController(flown, settings.evaluate.sample_dt_s), reference, maneuver,
                                  settings.evaluate, points, points[0])
            row[f"evaluation_{name}_s"] = time.perf_counter() - start
        row["evaluation_identical"] = all(_same_rollouts(sets["before"][s], sets["after"][s]) for s in sets["before"])
        record = card["iteration"]
        epochs = record.get("training", {}).get("epochs_run", 0)
        row["training_s"] = per_window_s * record.get("train_windows_used", project.cdagger.max_train_windows) * epochs
        rows.append(row)
    total = {part: sum(r[part] for r in rows) for part in
             ("gain_search_before_s", "gain_search_after_s", "evaluation_before_s", "evaluation_after_s", "training_s")}
    before_s = total["gain_search_before_s"] + total["evaluation_before_s"] + total["training_s"]
    after_s = total["gain_search_after_s"] + total["evaluation_after_s"] + total["training_s"]
    return {"maneuver": maneuver.id, "aircraft": {"gain_search": len(points) * len(gains)}, "iterations": rows,
            "total": total, "iterations_before_s": before_s, "iterations_after_s": after_s,
            "gain_search_speedup": total["gain_search_before_s"] / max(total["gain_search_after_s"], 1e-9),
            "evaluation_speedup": total["evaluation_before_s"] / max(total["evaluation_after_s"], 1e-9),
            "iterations_speedup": before_s / max(after_s, 1e-9),
            "identical": all(r["search_identical"] and r["evaluation_identical"] for r in rows),
            "kernels": kernels.describe(1)}
