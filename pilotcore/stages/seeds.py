"""Results over seeds: every PQR-MSE as mean, min and max, every completion as the fraction of seeds in which it
holds, and the claims of the README checked in each seed (``pilot seeds``, ``make seeds``).

Input: seed -> {stage: that seed's metrics JSON} (``flows.experiments.seed_metrics``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from pilotcore.evaluate import paper

Runs = dict[int, dict[str, Any]]
ROWS = {"bc": ("bc",), "cdagger": ("final",), "dagger": ("final",), "tl": ("zero_shot", "scratch", "tl"),
        "adapt": ("tl_nominal_target", "tl", "tl_td3", "td3_scratch")}
"""The evaluation records aggregated per stage (C-DAgger and DAgger: the iteration each handed on)."""
KEYS = ("pqr_mse", "completed", "completion_rate", "off_grid_completion_rate", "perturbed_completion_rate")
MARGIN_SETS = ("grid", "off_grid", "perturbed")


def _get(metrics: dict[str, Any], path: str) -> Any:
    value: Any = metrics
    for part in path.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return value


def _maneuvers(runs: Runs) -> list[str]:
    return sorted({m for run in runs.values() for stage in ("bc", "cdagger") for m in run.get(stage) or {}})


def values(runs: Runs, stage: str, path: str) -> list[Any]:
    """The value at ``path`` (dotted) of ``stage``'s metrics in every seed that has it."""
    found = [_get(run.get(stage, {}), path) for run in runs.values()]
    return [v for v in found if v is not None]


def spread(numbers: list[float]) -> dict[str, float]:
    array = np.array(numbers, dtype=float)
    return {"mean": float(array.mean()), "min": float(array.min()), "max": float(array.max()), "n": int(array.size)}


def aggregate(runs: Runs) -> dict[str, Any]:
    """``stage/maneuver/row/key`` -> spread over the seeds (numbers) or the fraction of seeds where it holds
    (completion flags), for every row of :data:`ROWS`, and the smallest margin of each criterion test per set."""
    out: dict[str, Any] = {}
    for stage, rows in ROWS.items():
        for maneuver in _maneuvers(runs):
            for row in rows:
                for key in KEYS:
                    found = values(runs, stage, f"{maneuver}.{row}.{key}")
                    if not found:
                        continue
                    name = f"{stage}/{maneuver}/{row}/{key}"
                    if isinstance(found[0], bool):
                        out[name] = {"holds": sum(found), "n": len(found)}
                    else:
                        out[name] = spread([float(v) for v in found])
                for where in MARGIN_SETS:
                    margins = values(runs, stage, f"{maneuver}.{row}.{where}.margin_min")
                    for test in (margins[0] if margins else {}):
                        found = [float(m[test]) for m in margins if np.isfinite(m.get(test, np.nan))]
                        if found:
                            out[f"{stage}/{maneuver}/{row}/{where}_margin_min.{test}"] = spread(found)
    return out


def _range(numbers: list[float], digits: int = 3, percent: bool = False) -> str:
    if not numbers:
        return "—"
    s = spread(numbers)
    if percent:
        lo, hi = 100 * s["min"], 100 * s["max"]
        return f"{lo:.0f} %" if lo == hi else f"{lo:.0f}-{hi:.0f} %"
    return f"{s['mean']:.{digits}g} ({s['min']:.{digits}g}-{s['max']:.{digits}g})"


Claim = tuple[str, Callable[[dict[str, Any]], bool | None], Callable[[Runs], str]]


def _claims(maneuver: str) -> list[Claim]:
    """(statement, test of one seed's metrics, the numbers shown beside it) for one maneuver."""
    m = maneuver
    cd_paper, tl_paper = paper.CDAGGER[m]["it2"]["pqr_mse"], paper.TRANSFER[m]["pqr_mse"]

    def at(stage: str, path: str) -> Callable[[dict[str, Any]], Any]:
        return lambda run: _get(run.get(stage, {}), f"{m}.{path}")

    def nums(stage: str, path: str, percent: bool = False) -> Callable[[Runs], str]:
        return lambda runs: _range([float(v) for v in values(runs, stage, f"{m}.{path}")], percent=percent)

    def both(first: Callable[[Runs], str], second: Callable[[Runs], str]) -> Callable[[Runs], str]:
        return lambda runs: f"{first(runs)}; {second(runs)}"

    def ge(getter: Callable[[dict[str, Any]], Any], bound: float) -> Callable[[dict[str, Any]], bool | None]:
        return lambda run: None if getter(run) is None else getter(run) >= bound

    def le(getter: Callable[[dict[str, Any]], Any], bound: float) -> Callable[[dict[str, Any]], bool | None]:
        return lambda run: None if getter(run) is None else getter(run) <= bound

    def ahead(run: dict[str, Any]) -> bool | None:
        cd, dg = _get(run.get("cdagger", {}), f"{m}.final"), _get(run.get("dagger", {}), f"{m}.final")
        if not cd or not dg:
            return None
        def score(r: dict[str, Any]) -> tuple[float, float]:
            return r.get("completion_rate", 0.0) + r.get("off_grid_completion_rate", 0.0), -r["pqr_mse"]

        return bool(score(cd) > score(dg))

    def td3_within(run: dict[str, Any]) -> bool | None:
        ratio = _get(run.get("adapt", {}), f"{m}.tl_td3_vs_tl_nominal")
        return None if ratio is None else ratio <= 1.5

    return [
        ("BC completes it at the demo trim", at("bc", "bc.completed"), nums("bc", "bc.pqr_mse")),
        (f"C-DAgger's PQR-MSE at the demo trim is at or below the paper's {cd_paper:g}",
         le(at("cdagger", "final.pqr_mse"), cd_paper), nums("cdagger", "final.pqr_mse")),
        ("C-DAgger completes it at the demo trim", at("cdagger", "final.completed"),
         nums("cdagger", "final.pqr_mse")),
        ("C-DAgger completes >= 95 % of the grid", ge(at("cdagger", "final.completion_rate"), 0.95),
         nums("cdagger", "final.completion_rate", True)),
        ("C-DAgger completes >= 90 % of the off-grid trims", ge(at("cdagger", "final.off_grid_completion_rate"), 0.9),
         nums("cdagger", "final.off_grid_completion_rate", True)),
        ("C-DAgger completes >= 90 % of the perturbed starts",
         ge(at("cdagger", "final.perturbed_completion_rate"), 0.9),
         nums("cdagger", "final.perturbed_completion_rate", True)),
        ("C-DAgger is ahead of plain DAgger (grid + off-grid completion, then PQR-MSE)", ahead,
         both(nums("dagger", "final.completion_rate", True), nums("dagger", "final.off_grid_completion_rate", True))),
        (f"TL's PQR-MSE on the target is at or below the paper's {tl_paper:g}", le(at("tl", "tl.pqr_mse"), tl_paper),
         nums("tl", "tl.pqr_mse")),
        ("TL completes it on the target at the demo trim", at("tl", "tl.completed"),
         both(nums("tl", "tl.completion_rate", True), nums("tl", "tl.off_grid_completion_rate", True))),
        ("TL completes it on the updated target", at("adapt", "tl.completed"), nums("adapt", "tl.pqr_mse")),
        ("TL + TD3 completes it on the updated target", at("adapt", "tl_td3.completed"),
         nums("adapt", "tl_td3.pqr_mse")),
        ("TL + TD3 on the updated target within 1.5x TL on the nominal target", td3_within,
         nums("adapt", "tl_td3_vs_tl_nominal")),
    ]


NUMBERS_NOTE = {
    "BC completes it at the demo trim": "BC PQR-MSE",
    "C-DAgger completes it at the demo trim": "PQR-MSE",
    "C-DAgger is ahead of plain DAgger (grid + off-grid completion, then PQR-MSE)": "DAgger grid; off-grid",
    "TL completes it on the target at the demo trim": "TL grid; off-grid",
    "TL completes it on the updated target": "TL PQR-MSE (updated)",
    "TL + TD3 completes it on the updated target": "TL + TD3 PQR-MSE",
    "TL + TD3 on the updated target within 1.5x TL on the nominal target": "ratio",
}


MARGIN_OF = {
    "BC completes it at the demo trim": ("bc", "bc.margins"),
    "C-DAgger completes it at the demo trim": ("cdagger", "final.margins"),
    "C-DAgger completes >= 95 % of the grid": ("cdagger", "final.grid.margin_min"),
    "C-DAgger completes >= 90 % of the off-grid trims": ("cdagger", "final.off_grid.margin_min"),
    "C-DAgger completes >= 90 % of the perturbed starts": ("cdagger", "final.perturbed.margin_min"),
    "TL completes it on the target at the demo trim": ("tl", "tl.margins"),
    "TL completes it on the updated target": ("adapt", "tl.margins"),
    "TL + TD3 completes it on the updated target": ("adapt", "tl_td3.margins"),
}
"""Where each completion claim's margins are: at the demo trim, or the smallest over a set of trims."""


def margin_cell(runs: Runs, stage: str, path: str) -> str:
    """The heading and exit-bank margins (deg, positive inside the criterion) as mean (min-max) over the seeds."""
    found = [m for m in values(runs, stage, path) if isinstance(m, dict)]
    cells = []
    for test, label in (("heading_deg", "heading"), ("exit_bank_deg", "bank")):
        numbers = [float(m[test]) for m in found if test in m and np.isfinite(m[test])]
        if numbers:
            s = spread(numbers)
            cells.append(f"{label} {s['mean']:+.0f} ({s['min']:+.0f} to {s['max']:+.0f})")
    return ", ".join(cells) or "—"


def claims_table(runs: Runs) -> list[str]:
    """The README's claims, each with the number of seeds in which it holds, its numbers over the seeds (mean
    (min-max); completion rates as their min-max) and, for completions, the heading and exit-bank margins."""
    maneuvers = _maneuvers(runs)
    lines = [f"| maneuver | claim | holds in | over the {len(runs)} seeds | margins, deg (+ inside) |",
             "|---|---|---|---|---|"]
    for maneuver in maneuvers:
        for statement, test, numbers in _claims(maneuver):
            verdicts = [v for v in (test(run) for run in runs.values()) if v is not None]
            if not verdicts:
                continue
            label = NUMBERS_NOTE.get(statement)
            shown = numbers(runs)
            where = MARGIN_OF.get(statement)
            margins = margin_cell(runs, where[0], f"{maneuver}.{where[1]}") if where else ""
            lines.append(f"| {maneuver} | {statement} | {sum(bool(v) for v in verdicts)} of {len(verdicts)} | "
                         f"{f'{label}: ' if label else ''}{shown} | {margins} |")
    return lines


def aggregate_table(runs: Runs) -> list[str]:
    """Every aggregated PQR-MSE and completion of :func:`aggregate` (margins in ``reports/seeds.json``)."""
    lines = ["| stage / maneuver / policy | PQR-MSE mean (min-max) | completes at the demo trim | grid | off-grid | "
             "perturbed |", "|---|---|---|---|---|---|"]
    for stage, rows in ROWS.items():
        for maneuver in _maneuvers(runs):
            for row in rows:
                pqr = [float(v) for v in values(runs, stage, f"{maneuver}.{row}.pqr_mse")]
                if not pqr:
                    continue
                done = values(runs, stage, f"{maneuver}.{row}.completed")
                cells = [_range([float(v) for v in values(runs, stage, f"{maneuver}.{row}.{key}")], percent=True)
                         for key in KEYS[2:]]
                lines.append(f"| {stage} / {maneuver} / {row} | {_range(pqr)} | {sum(map(bool, done))} of "
                             f"{len(done)} | {' | '.join(cells)} |")
    return lines


def seeds_markdown(runs: Runs, claims_only: bool = False) -> str:
    """The claims table and (unless ``claims_only``: the README's block) the table of every stage."""
    seeds = ", ".join(str(s) for s in sorted(runs))
    lines = [f"Seeds {seeds} (`bc`, `cdagger`, `tl` and `adapt` seeds set alike; every seed judged from the same "
             "trims and starts). Numbers: mean (min-max) over the seeds; completion rates: their range.", "",
             *claims_table(runs), ""]
    if not claims_only:
        lines += ["All stages (C-DAgger and DAgger: the iteration each hands on):", "", *aggregate_table(runs), ""]
    return "\n".join(lines)


def rounding_table(runs: Runs, other: Runs, kernels: str) -> list[str]:
    """Per stage row: seed n on this CPU's kernels and on ``kernels`` (``other``: seed -> metrics), beside the
    spread over the seeds: whether a change of CPU moves a result more or less than a change of seed does."""
    lines = [f"| stage / maneuver / policy | seed | PQR-MSE, this CPU's kernels | {kernels} kernels | over the seeds | "
             f"completes at the demo trim: this CPU / {kernels} / seeds | grid completion: this CPU / {kernels} |",
             "|---|---|---|---|---|---|---|"]
    for seed in sorted(set(runs) & set(other)):
        for stage, rows in ROWS.items():
            for maneuver in _maneuvers(runs):
                for row in rows:
                    here = _get(runs[seed].get(stage, {}), f"{maneuver}.{row}")
                    there = _get(other[seed].get(stage, {}), f"{maneuver}.{row}")
                    if not here or not there:
                        continue
                    pqr = [float(v) for v in values(runs, stage, f"{maneuver}.{row}.pqr_mse")]
                    done = values(runs, stage, f"{maneuver}.{row}.completed")

                    def rate(record: dict[str, Any]) -> str:
                        value = record.get("completion_rate")
                        return "—" if value is None else f"{100 * value:.0f} %"

                    lines.append(f"| {stage} / {maneuver} / {row} | {seed} | {here['pqr_mse']:.3g} | "
                                 f"{there['pqr_mse']:.3g} | {_range(pqr)} | "
                                 f"{'yes' if here['completed'] else 'no'} / {'yes' if there['completed'] else 'no'} "
                                 f"/ {sum(map(bool, done))} of {len(done)} | {rate(here)} / {rate(there)} |")
    return lines
