"""Stage ``report``: the paper-style results, generated from ``metrics/*.json`` (never typed by hand).

:func:`run` reads the stages' metrics and renders the tables (:class:`ReportResult`); :func:`write` writes them to
``reports/results.md`` and, when asked, into the block between ``<!-- results:start -->`` and
``<!-- results:end -->`` of a documentation page (docs/results.md). :func:`results_markdown` and
:func:`update_page` are the same two steps for a caller holding a folder and a page; :func:`fill_block` is the
block's replacement as a pure function (``pilot seeds`` fills the README's ``seeds`` block with it too).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pilotcore.data.io import atomic_path
from pilotcore.errors import PilotcoreError
from pilotcore.evaluate import paper

STAGE_METRICS = ("cdagger", "dagger", "tl", "adapt")
"""The stages whose metrics the tables show, in the order of their sections."""

BLOCK = "results"
"""The name of the generated block of a documentation page: ``<!-- results:start -->`` ... ``:end -->``."""


@dataclass(frozen=True)
class ReportInputs:
    """What the report reads."""

    metrics: Path = Path("metrics")
    """The folder of the stages' metrics JSON (``<stage>.json`` of :data:`STAGE_METRICS`; a missing file leaves its
    section out). Named as given in the tables' first line."""


@dataclass(frozen=True)
class ReportOutputs:
    """Where the report goes."""

    markdown: Path = Path("reports/results.md")
    """The results page: a title above the tables (the stage's DVC output)."""
    page: Path | None = None
    """A documentation page whose :data:`BLOCK` block gets the tables (docs/results.md); None: no page."""


@dataclass(frozen=True)
class ReportResult:
    """The rendered tables."""

    markdown: str
    """The tables, headed by the line naming their source: the content of a page's generated block."""

    def document(self) -> str:
        """The results page: ``# Results`` above the tables."""
        return f"# Results\n\n{self.markdown}\n"

    def metrics(self) -> dict[str, Any]:
        """The report computes no metrics of its own."""
        return {}


def _load(metrics: Path, name: str) -> dict[str, Any]:
    path = metrics / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else {}


def _f(value: Any, digits: int = 4) -> str:
    return f"{value:.{digits}g}" if isinstance(value, int | float) else "—"


def _pct(value: Any) -> str:
    return f"{100 * value:.0f} %" if isinstance(value, int | float) else "—"


def _yes(value: Any) -> str:
    return "yes" if value else "no"


def cdagger_table(cd: dict[str, Any]) -> list[str]:
    lines = ["### C-DAgger on the source (learner alone at 750 ft/s / 15,000 ft; MSE rad²/s²)", "",
             "| maneuver | policy | P | Q | R | PQR | paper PQR | completes | completion: grid | off-grid | "
             "perturbed |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for maneuver, rows in cd.items():
        last = [n for n in rows if n.startswith("it")][-1]
        shown = [n for n in ("bc", "it1", "it2", last, "final") if n in rows]
        for name in dict.fromkeys(shown):
            row = rows[name]
            label = f"final (it{row['iteration']})" if name == "final" else name
            published = paper.CDAGGER.get(maneuver, {}).get(name, {}).get("pqr_mse")
            lines.append(f"| {maneuver} | {label} | {_f(row['p_mse'])} | {_f(row['q_mse'])} | {_f(row['r_mse'])} | "
                         f"{_f(row['pqr_mse'])} | {_f(published)} | {_yes(row['completed'])} | "
                         f"{_coverage_cells(row)} |")
    return [*lines, ""]


def _coverage_cells(row: dict[str, Any], sets: tuple[str, ...] = ("", "off_grid_", "perturbed_")) -> str:
    """Completion over the grid, the off-grid trims and the perturbed starts of one evaluation record."""
    return " | ".join(_pct(row.get(f"{name}completion_rate")) for name in sets)


def dagger_comparison(cd: dict[str, Any], dagger: dict[str, Any]) -> list[str]:
    lines = ["### C-DAgger vs plain DAgger (same trims, iterations and labelling; the selected iteration)", "",
             "| maneuver | method | selected iteration | expert labels (aggregate samples) | PQR at 750/15,000 | "
             "completes | completion: grid | off-grid | perturbed |", "|---|---|---|---|---|---|---|---|---|"]
    for maneuver in cd:
        for method, rows in (("C-DAgger", cd.get(maneuver)), ("DAgger", dagger.get(maneuver))):
            if not rows:
                continue
            row = rows.get("final") or rows[list(rows)[-1]]
            lines.append(f"| {maneuver} | {method} | {row.get('iteration', 0)} | {row.get('aggregate_samples', '—')} "
                         f"| {_f(row['pqr_mse'])} | {_yes(row['completed'])} | {_coverage_cells(row)} |")
    return [*lines, ""]


def _mse_cells(row: dict[str, Any]) -> str:
    """P, Q, R and PQR-MSE cells of one evaluation record."""
    return " | ".join(_f(row[key]) for key in ("p_mse", "q_mse", "r_mse", "pqr_mse"))


def tl_table(tl: dict[str, Any]) -> list[str]:
    lines = ["### Transfer learning to the target from one demo (750 ft/s / 15,000 ft; MSE rad²/s²)", "",
             "| maneuver | policy | aircraft | P | Q | R | PQR | paper TL PQR | completes | completion: grid | "
             "off-grid |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for maneuver, rows in tl.items():
        for name in ("zero_shot", "scratch", "tl"):
            row = rows.get(name)
            if row:
                published = paper.TRANSFER[maneuver]["pqr_mse"] if name == "tl" else None
                lines.append(f"| {maneuver} | {name} | {row['aircraft']} | {_mse_cells(row)} | {_f(published)} | "
                             f"{_yes(row['completed'])} | {_coverage_cells(row, ('', 'off_grid_'))} |")
    lines += ["", "TL on heavier targets (weight added as a fraction of the gross weight, inertias alike; +20 % is "
              "the weight part of the updated target's change):", "",
              "| maneuver | " + " | ".join(f"+{w} %" for w in (0, 10, 20, 30, 40)) + " |",
              "|---|" + "---|" * 5]
    for maneuver, rows in tl.items():
        sweep = rows.get("weight_sweep", {})
        cells = [f"{_f(sweep[f'{w}pct']['pqr_mse'], 3)} {'✓' if sweep[f'{w}pct']['completed'] else '✗'}"
                 if f"{w}pct" in sweep else "—" for w in (0, 10, 20, 30, 40)]
        lines.append(f"| {maneuver} | " + " | ".join(cells) + " |")
    lines += ["", "| maneuver | epochs | trainable / total parameters | from scratch, epochs |", "|---|---|---|---|"]
    for maneuver, rows in tl.items():
        s = rows.get("summary", {})
        counts = s.get("counts", {})
        lines.append(f"| {maneuver} | {s.get('fine_tune_epochs', '—')} | "
                     f"{counts.get('trainable', 0):,} / {counts.get('total', 0):,} | {s.get('scratch_epochs', '—')} |")
    return [*lines, ""]


def adapt_table(ad: dict[str, Any]) -> list[str]:
    lines = ["### Residual TD3 on the updated target (750 ft/s / 15,000 ft; MSE rad²/s²)", "",
             "| maneuver | policy | aircraft | P | Q | R | PQR | completes |", "|---|---|---|---|---|---|---|---|"]
    for maneuver, rows in ad.items():
        for name in ("tl_nominal_target", "tl", "tl_td3", "ndi_source_model", "td3_scratch"):
            row = rows.get(name)
            if row:
                lines.append(f"| {maneuver} | {name} | {row['aircraft']} | {_mse_cells(row)} | "
                             f"{_yes(row['completed'])} |")
    lines += ["", "| maneuver | deviation | C_RL | TL+TD3 (updated) / TL (nominal) | actor kept (step) | "
              "TD3 from scratch |", "|---|---|---|---|---|---|"]
    for maneuver, rows in ad.items():
        lines.append(f"| {maneuver} | {_f(rows.get('deviation'), 3)} | {_f(rows.get('c_rl'), 3)} | "
                     f"{_f(rows.get('tl_td3_vs_tl_nominal'), 3)} | {rows.get('kept_actor_of_step', '')} | "
                     f"{rows.get('td3_scratch_summary', '')} |")
    sizes = sorted({size for rows in ad.values() for size in rows.get("change_sweep", {})},
                   key=lambda key: float(key[1:]))
    lines += ["", "Along the design change (x0: the target, x1: the updated target; PQR-MSE, ✓ completed):", "",
              "| maneuver | policy | " + " | ".join(sizes) + " |", "|---|---|" + "---|" * len(sizes)]
    for maneuver, rows in ad.items():
        sweep = rows.get("change_sweep", {})
        for policy in ("tl", "tl_td3"):
            cells = [f"{_f(sweep[k][policy]['pqr_mse'], 3)} {'✓' if sweep[k][policy]['completed'] else '✗'}"
                     if k in sweep else "—" for k in sizes]
            lines.append(f"| {maneuver} | {policy} | " + " | ".join(cells) + " |")
    return [*lines, "", "✓ completed, ✗ not.", ""]


def load(metrics: Path) -> dict[str, dict[str, Any]]:
    """stage -> its metrics JSON for every stage of :data:`STAGE_METRICS` (empty where the file is missing)."""
    return {name: _load(metrics, name) for name in STAGE_METRICS}


def render(stages: Mapping[str, dict[str, Any]], source: Path | str) -> str:
    """All result tables from stage -> metrics (sections for missing or empty metrics are left out); ``source``:
    the metrics folder as the first line names it."""
    cd, dagger, tl, ad = (stages.get(name) or {} for name in STAGE_METRICS)
    lines = [f"_Generated by `pilot report` from `{source}/*.json`; do not edit by hand._", ""]
    if cd:
        lines += cdagger_table(cd)
    if cd and dagger:
        lines += dagger_comparison(cd, dagger)
    if tl:
        lines += tl_table(tl)
    if ad:
        lines += adapt_table(ad)
    return "\n".join(lines)


def results_markdown(metrics: Path) -> str:
    """All result tables from the metrics folder (sections for missing metrics files are left out)."""
    return render(load(metrics), metrics)


def run(inputs: ReportInputs) -> ReportResult:
    """Read the metrics folder and render the tables; writes nothing."""
    if not inputs.metrics.is_dir():
        raise PilotcoreError(f"metrics: {inputs.metrics} is not a folder")
    return ReportResult(results_markdown(inputs.metrics))


def _markers(block: str) -> tuple[str, str]:
    return f"<!-- {block}:start -->", f"<!-- {block}:end -->"


def read_block(text: str, block: str = BLOCK) -> str | None:
    """The content of the generated block ``block`` of a page's ``text`` (None: the page has no such block)."""
    start, end = _markers(block)
    if start not in text or end not in text:
        return None
    return text.split(start, 1)[1].split(end, 1)[0].removeprefix("\n").removesuffix("\n")


def fill_block(text: str, markdown: str, block: str = BLOCK, page: Path | str = "page") -> str:
    """``text`` with its generated block ``<!-- <block>:start -->`` ... ``<!-- <block>:end -->`` replaced by
    ``markdown``; a text without the markers is refused, naming ``page``."""
    start, end = _markers(block)
    if start not in text or end not in text:
        raise PilotcoreError(f"{page}: no '{start}' ... '{end}' block to fill")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{start}\n{markdown}\n{end}{tail}"


def update_page(page: Path, markdown: str, block: str = BLOCK) -> None:
    """Replace the generated block ``<!-- <block>:start -->`` ... ``<!-- <block>:end -->`` of ``page``
    (atomically); a page without the markers is refused."""
    text = fill_block(page.read_text(), markdown, block, page)
    with atomic_path(page) as tmp:
        tmp.write_text(text)


def write(result: ReportResult, outputs: ReportOutputs) -> None:
    """The results page and, when given, the page's block, each atomically; a page without the block is refused
    before anything is written."""
    page_text = None if outputs.page is None else fill_block(outputs.page.read_text(), result.markdown, BLOCK,
                                                             outputs.page)
    with atomic_path(outputs.markdown) as tmp:
        tmp.write_text(result.document())
    if outputs.page is not None and page_text is not None:
        with atomic_path(outputs.page) as tmp:
            tmp.write_text(page_text)
