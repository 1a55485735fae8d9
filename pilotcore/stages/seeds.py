"""Results over seeds: every PQR-MSE as mean, min and max, every completion as the fraction of seeds in which it
holds, and the claims of the README checked in each seed (``pilot seeds``, ``make seeds``).

Input: seed -> {stage: that seed's metrics JSON} (``flows.experiments.seed_metrics``). ``reports/seeds.json``
(:func:`payload`) keeps, beside the aggregate, each seed's numbers that the tables read (:func:`flatten`), so
``reports/seeds.md`` and the README's ``seeds`` block are generated from that file alone
(:func:`report_markdown`, :func:`seeds_markdown_from_json`), without the seeds' experiments.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from pilotcore.data.io import atomic_path, write_json
from pilotcore.errors import PilotcoreError
from pilotcore.evaluate import paper
from pilotcore.stages.report import fill_block

Runs = dict[int, dict[str, Any]]
ROWS = {"bc": ("bc",), "cdagger": ("final",), "dagger": ("final",), "tl": ("zero_shot", "scratch", "tl"),
        "adapt": ("tl_nominal_target", "tl", "tl_td3", "td3_scratch")}
"""The evaluation records aggregated per stage (C-DAgger and DAgger: the iteration each handed on)."""
KEYS = ("pqr_mse", "completed", "completion_rate", "off_grid_completion_rate", "perturbed_completion_rate")
MARGIN_SETS = ("grid", "off_grid", "perturbed")
RECORD_KEYS = (*KEYS, "margins", *(f"{where}.margin_min" for where in MARGIN_SETS))
"""What the aggregate, the claims and the tables read of each evaluation record of :data:`ROWS` (dotted: below a
key); the per-seed numbers of ``reports/seeds.json`` keep exactly these."""
MANEUVER_KEYS = {"adapt": ("tl_td3_vs_tl_nominal",)}
"""What the claims read of a stage's maneuver record outside its evaluation records."""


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


class Claim(NamedTuple):
    """One claim of the README for one maneuver."""

    statement: str
    test: Callable[[dict[str, Any]], bool | None]
    """Whether it holds in one seed's metrics (None: that seed has no such result)."""
    numbers: Callable[[Runs], str]
    """The numbers shown beside it, over the seeds."""
    label: str = ""
    """What the numbers are, where the statement does not say."""
    margins: str = ""
    """``stage:path`` (below the maneuver) of the criterion margins of a completion claim: at the demo trim, or
    the smallest over a set of trims."""


def _claims(maneuver: str) -> list[Claim]:
    """The README's claims for one maneuver."""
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
        Claim("BC completes it at the demo trim", at("bc", "bc.completed"), nums("bc", "bc.pqr_mse"), "BC PQR-MSE",
              "bc:bc.margins"),
        Claim(f"C-DAgger's PQR-MSE at the demo trim is at or below the paper's {cd_paper:g}",
              le(at("cdagger", "final.pqr_mse"), cd_paper), nums("cdagger", "final.pqr_mse")),
        Claim("C-DAgger completes it at the demo trim", at("cdagger", "final.completed"),
              nums("cdagger", "final.pqr_mse"), "PQR-MSE", "cdagger:final.margins"),
        Claim("C-DAgger completes >= 95 % of the grid", ge(at("cdagger", "final.completion_rate"), 0.95),
              nums("cdagger", "final.completion_rate", True), margins="cdagger:final.grid.margin_min"),
        Claim("C-DAgger completes >= 90 % of the off-grid trims",
              ge(at("cdagger", "final.off_grid_completion_rate"), 0.9),
              nums("cdagger", "final.off_grid_completion_rate", True), margins="cdagger:final.off_grid.margin_min"),
        Claim("C-DAgger completes >= 90 % of the perturbed starts",
              ge(at("cdagger", "final.perturbed_completion_rate"), 0.9),
              nums("cdagger", "final.perturbed_completion_rate", True), margins="cdagger:final.perturbed.margin_min"),
        Claim("C-DAgger is ahead of plain DAgger (grid + off-grid completion, then PQR-MSE)", ahead,
              both(nums("dagger", "final.completion_rate", True),
                   nums("dagger", "final.off_grid_completion_rate", True)), "DAgger grid; off-grid"),
        Claim(f"TL's PQR-MSE on the target is at or below the paper's {tl_paper:g}",
              le(at("tl", "tl.pqr_mse"), tl_paper), nums("tl", "tl.pqr_mse")),
        Claim("TL completes it on the target at the demo trim", at("tl", "tl.completed"),
              both(nums("tl", "tl.completion_rate", True), nums("tl", "tl.off_grid_completion_rate", True)),
              "TL grid; off-grid", "tl:tl.margins"),
        Claim("TL completes it on the updated target", at("adapt", "tl.completed"), nums("adapt", "tl.pqr_mse"),
              "TL PQR-MSE (updated)", "adapt:tl.margins"),
        Claim("TL + TD3 completes it on the updated target", at("adapt", "tl_td3.completed"),
              nums("adapt", "tl_td3.pqr_mse"), "TL + TD3 PQR-MSE", "adapt:tl_td3.margins"),
        Claim("TL + TD3 on the updated target within 1.5x TL on the nominal target", td3_within,
              nums("adapt", "tl_td3_vs_tl_nominal"), "ratio"),
    ]


def margin_cell(runs: Runs, stage: str, path: str) -> str:
    """The heading and exit-bank margins (deg, positive inside the criterion) as mean (min-max) over the seeds."""
    found = [m for m in values(runs, stage, path) if isinstance(m, dict)]
    cells = []
    for test, label in (("heading_deg", "heading"), ("exit_bank_deg", "bank")):
        numbers = [float(m[test]) for m in found if test in m and np.isfinite(m[test])]
        if numbers:
            s = spread(numbers)
            cells.append(f"{label} {round(s['mean']):+d} ({round(s['min']):+d} to {round(s['max']):+d})")
    return ", ".join(cells) or "—"


def claims_table(runs: Runs) -> list[str]:
    """The README's claims, each with the number of seeds in which it holds, its numbers over the seeds (mean
    (min-max); completion rates as their min-max) and, for completions, the heading and exit-bank margins."""
    maneuvers = _maneuvers(runs)
    lines = [f"| maneuver | claim | holds in | over the {len(runs)} seeds | margins, deg (+ inside) |",
             "|---|---|---|---|---|"]
    for maneuver in maneuvers:
        for claim in _claims(maneuver):
            verdicts = [v for v in (claim.test(run) for run in runs.values()) if v is not None]
            if not verdicts:
                continue
            stage, _, path = claim.margins.partition(":")
            margins = margin_cell(runs, stage, f"{maneuver}.{path}") if claim.margins else ""
            lines.append(f"| {maneuver} | {claim.statement} | {sum(bool(v) for v in verdicts)} of {len(verdicts)} | "
                         f"{f'{claim.label}: ' if claim.label else ''}{claim.numbers(runs)} | {margins} |")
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


def _rate(record: dict[str, Any]) -> str:
    return _range([record["completion_rate"]], percent=True) if "completion_rate" in record else "—"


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
                    lines.append(f"| {stage} / {maneuver} / {row} | {seed} | {here['pqr_mse']:.3g} | "
                                 f"{there['pqr_mse']:.3g} | {_range(pqr)} | "
                                 f"{'yes' if here['completed'] else 'no'} / {'yes' if there['completed'] else 'no'} "
                                 f"/ {sum(map(bool, done))} of {len(done)} | {_rate(here)} / {_rate(there)} |")
    return lines


def _leaves(value: Any, name: str) -> Iterator[tuple[str, Any]]:
    """(name, value) of every value below ``value``, names dotted below ``name``; None is no value, an empty
    mapping a value."""
    if isinstance(value, dict) and value:
        for key, inner in value.items():
            yield from _leaves(inner, f"{name}.{key}")
    elif value is not None:
        yield name, value


def flatten(run: dict[str, Any]) -> dict[str, Any]:
    """One seed's numbers that :func:`aggregate`, :func:`seeds_markdown` and :func:`rounding_table` read, as
    ``stage/maneuver/row/key`` -> value (a mapping below a key dotted: ``cdagger/split_s/final/margins.heading_deg``;
    maneuver-level values ``stage/maneuver/key``)."""
    flat: dict[str, Any] = {}
    for stage, rows in ROWS.items():
        for maneuver, record in (run.get(stage) or {}).items():
            for row in rows:
                for key in RECORD_KEYS:
                    flat.update(_leaves(_get(record, f"{row}.{key}"), f"{stage}/{maneuver}/{row}/{key}"))
            for key in MANEUVER_KEYS.get(stage, ()):
                flat.update(_leaves(_get(record, key), f"{stage}/{maneuver}/{key}"))
    return flat


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """The nested stage -> metrics of :func:`flatten`'s output (only the values it kept)."""
    run: dict[str, Any] = {}
    for name, value in flat.items():
        *heads, last = name.split("/")
        *parents, key = [*heads, *last.split(".")]
        node = run
        for part in parents:
            node = node.setdefault(part, {})
        node[key] = value
    return run


def per_seed(runs: Runs) -> dict[str, dict[str, Any]]:
    """seed (as a JSON key) -> :func:`flatten` of its metrics."""
    return {str(seed): flatten(run) for seed, run in runs.items()}


def runs_from_json(payload: Mapping[str, Any], key: str = "per_seed") -> Runs:
    """seed -> metrics (what :func:`flatten` kept) from ``reports/seeds.json``, in the order of its ``seeds``
    (``key``: ``per_seed_kernels`` for the run on other kernels)."""
    if key not in payload:
        raise PilotcoreError(f"seeds JSON: no '{key}' (written by an older `pilot seeds`; run "
                             "`pilot seeds --report-only` again)")
    found, seeds = payload[key], [str(s) for s in payload.get("seeds", [])]
    order = seeds if set(seeds) == set(found) else sorted(found, key=int)  # the aggregate's order of the seeds
    return {int(seed): unflatten(found[seed]) for seed in order}


def payload(wanted: list[int], commit: str, runs: Runs, ran: list[dict[str, Any]], *, date: str,
            machine: Mapping[str, Any], kernels: str = "", other: Runs | None = None) -> dict[str, Any]:
    """``reports/seeds.json``: the seeds, the commit they ran on, this call's runs (``ran``), the aggregate, each
    seed's numbers (``per_seed``), and what the page's header names: the date, the machine (``cpu``, ``cores``,
    ``mode`` of ``pilotcore.kernels.describe``) and the other kernels' runs of the first seed (``other``)."""
    out: dict[str, Any] = {"seeds": list(wanted), "commit": commit, "runs": ran, "aggregate": aggregate(runs),
                           "per_seed": per_seed(runs), "date": date, "kernels": kernels,
                           "machine": {key: machine[key] for key in ("cpu", "cores", "mode")}}
    if kernels:
        out["per_seed_kernels"] = per_seed(other or {})
    return out


def seeds_markdown_from_json(data: Mapping[str, Any], claims_only: bool = False) -> str:
    """:func:`seeds_markdown` of the seeds in ``reports/seeds.json`` (``claims_only``: the README's block)."""
    return seeds_markdown(runs_from_json(data), claims_only)


def body_markdown(data: Mapping[str, Any]) -> str:
    """The tables of ``reports/seeds.md`` (below its header) from ``reports/seeds.json``: every seed, and the
    first seed on the other kernels beside the seeds where they ran."""
    runs = runs_from_json(data)
    text = seeds_markdown(runs)
    kernels = data.get("kernels", "")
    if kernels:
        text += "\n".join(["", f"Seed {data['seeds'][0]} again on {kernels} kernels (every stage re-run; what a "
                           "change of CPU moves, beside what a change of seed moves):", "",
                           *rounding_table(runs, runs_from_json(data, "per_seed_kernels"), kernels), ""])
    return text


def header_lines(data: Mapping[str, Any]) -> list[str]:
    """The title and the sentence of ``reports/seeds.md`` saying which command, commit, machine and kernels."""
    machine, kernels = data["machine"], data.get("kernels", "")
    seeds = ",".join(str(s) for s in data["seeds"])
    walls = "; ".join(f"{r['experiment']} {r['wall_s'] / 60:.1f} min" for r in data.get("runs", []) if r["ran"])
    return [f"# Results over seeds ({data['date']})", "",
            f"`pilot seeds --seeds {seeds}{f' --kernels {kernels}' if kernels else ''}` (`make seeds`): the "
            f"experiments `seed-<n>` of commit {data['commit'][:10]}, on {machine['cpu']}, {machine['cores']} cores, "
            f"{machine['mode']} kernels" + (f"; runs this time: {walls}" if walls else "") + ". "
            + ("The portable kernels give these numbers on any x86-64 CPU with AVX2, Intel or AMD."
               if machine["mode"] == "portable" else
               "Native kernels: the numbers hold for this CPU type; another CPU rounds differently."), ""]


def report_markdown(data: Mapping[str, Any]) -> str:
    """``reports/seeds.md`` from ``reports/seeds.json`` alone."""
    return "\n".join([*header_lines(data), body_markdown(data)])


def write_report(data: Mapping[str, Any], out: Path, page: Path | None = None) -> str:
    """``out`` (:func:`report_markdown`), the JSON beside it and, when given, the ``seeds`` block of ``page`` (the
    claims), each atomically; a page without the block is refused before anything is written. Returns the tables."""
    page_text = None if page is None else fill_block(page.read_text(), seeds_markdown_from_json(data, True), "seeds",
                                                     page)
    with atomic_path(out) as tmp:
        tmp.write_text(report_markdown(data))
    write_json(data, out.with_suffix(".json"))
    if page is not None and page_text is not None:
        with atomic_path(page) as tmp:
            tmp.write_text(page_text)
    return body_markdown(data)
