"""Generated text stays generated: every block of README.md, docs/ and reports/ that a command writes is recomputed
here from the committed files with the functions that command calls, and a difference fails naming the file, the
block and the command that rewrites it.

What writes what:

| file | block | command | from |
|---|---|---|---|
| docs/results.md | ``results`` | ``pilot report --page docs/results.md`` | ``metrics/*.json`` |
| reports/results.md | the file | ``pilot report`` (the DVC stage ``report``) | ``metrics/*.json`` |
| README.md | ``seeds`` | ``pilot seeds --page README.md`` (``make seeds``) | ``reports/seeds.json`` |
| reports/seeds.md | the file | ``pilot seeds`` | ``reports/seeds.json`` |
| reports/seeds.json | ``aggregate`` | ``pilot seeds`` | its own ``per_seed`` |
| reports/airframes.md | the file | ``pilot airframes`` | ``reports/airframes.json`` |
| reports/randomised-airframes/airframes-*.md | the file | ``pilot airframes`` | the ``.json`` beside it |
| reports/demos-compatibility/compatibility.md | the file | ``pilot demos validate --report`` | ``datasets/demos*`` |
| reports/paper-profile/summary.md, .json | the file | ``pilot profile-report reports/paper-profile`` | ``seed-<n>/`` |
| reports/fmu-profile/summary.md, .json | the file | ``pilot profile-report reports/fmu-profile`` | ``seed-<n>/`` |

docs/cli.md is kept equal to the typer app by ``tests/test_cli_registry.py``. The ``results.md`` of a profile's run
folder is that run's record (:data:`RECORDS`): the experiment's ``pilot report``, made by the code of the commit it
ran on, and not rewritten by a later one.
"""

from __future__ import annotations

import contextlib
import json
import re
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from itertools import zip_longest
from pathlib import Path
from typing import Any, NamedTuple

import pytest

from flows.experiments import seed_metrics
from pilotcore.data.demos import compatibility_report
from pilotcore.data.io import write_json
from pilotcore.errors import PilotcoreError
from pilotcore.stages import airframes, profile, report, seeds
from pilotcore.stages.project import load_params

pytestmark = pytest.mark.data

WHOLE = "the file"
PROFILE = Path("reports/paper-profile")
FMU_PROFILE = Path("reports/fmu-profile")


class Generated(NamedTuple):
    """One generated block and what writes it."""

    file: str
    """The file, from the repository root."""
    block: str
    """The generated block (``<!-- <block>:start -->`` ... ``:end -->``; :data:`WHOLE`: the whole file)."""
    command: str
    """The command that rewrites it."""
    expected: Callable[[Path], str]
    """The file's text as the command writes it from the committed files under the root given."""


def _written(write: Callable[[Path], Any], name: str) -> str:
    """What ``write`` writes to a file ``name``, in a folder of its own."""
    with tempfile.TemporaryDirectory() as folder:
        write(Path(folder) / name)
        return (Path(folder) / name).read_text()


def _report(root: Path) -> report.ReportResult:
    with contextlib.chdir(root):  # the tables name the metrics folder as the command is given it
        return report.run(report.ReportInputs(Path("metrics")))


def _in_block(root: Path, file: str, block: str, markdown: str) -> str:
    return report.fill_block((root / file).read_text(), markdown, block, file)


def _seeds(root: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((root / "reports/seeds.json").read_text())
    return data


def _seeds_json(root: Path) -> str:
    data = _seeds(root)
    data["aggregate"] = seeds.aggregate(seeds.runs_from_json(data))
    return _written(lambda path: write_json(data, path), "seeds.json")


def _airframes(root: Path, name: str = "reports/airframes.md") -> str:
    page = (root / name).read_text()
    named = re.search(r"^Made by `([^`]+)`", page, re.MULTILINE)
    records = json.loads((root / name).with_suffix(".json").read_text())
    command = named.group(1) if named else "pilot airframes"  # the command line the page names
    return _written(lambda path: airframes.write(records, path, command), "airframes.md")


def _profile_md(root: Path, folder: Path = PROFILE) -> str:
    return profile.markdown(profile.read_runs(root / folder), profile.title(root / folder))


def _profile_json(root: Path, folder: Path = PROFILE) -> str:
    summary = profile.summary(profile.read_runs(root / folder))
    return _written(lambda path: write_json(summary, path), "summary.json")


def _compatibility(root: Path) -> str:
    with contextlib.chdir(root):  # the table names each file as the command is given it
        files = sorted(Path("datasets/demos").glob("*.parquet")) + sorted(Path("datasets/demos-t38").glob("*.parquet"))
        return compatibility_report(files, load_params(Path("params.yaml")).demos.limits())[0]


SEEDS = "pilot seeds --seeds 0,1,2 --report-only --out reports/seeds.md --page README.md"
GENERATED = (
    Generated("docs/results.md", "results",
              "pilot report --metrics metrics --out reports/results.md --page docs/results.md",
              lambda root: _in_block(root, "docs/results.md", report.BLOCK, _report(root).markdown)),
    Generated("reports/results.md", WHOLE, "pilot report --metrics metrics --out reports/results.md",
              lambda root: _report(root).document()),
    Generated("README.md", "seeds", SEEDS,
              lambda root: _in_block(root, "README.md", "seeds", seeds.seeds_markdown_from_json(_seeds(root), True))),
    Generated("reports/seeds.md", WHOLE, SEEDS, lambda root: seeds.report_markdown(_seeds(root))),
    Generated("reports/seeds.json", "aggregate", SEEDS, _seeds_json),
    Generated("reports/airframes.md", WHOLE, "pilot airframes", _airframes),
    *(Generated(f"reports/randomised-airframes/airframes-{run}.md", WHOLE, "pilot airframes",
                lambda root, run=run: _airframes(root, f"reports/randomised-airframes/airframes-{run}.md"))
      for run in ("base", "rand0")),
    Generated("reports/demos-compatibility/compatibility.md", WHOLE,
              "pilot demos validate datasets/demos datasets/demos-t38 --report reports/demos-compatibility",
              _compatibility),
    Generated("reports/paper-profile/summary.md", WHOLE, "pilot profile-report reports/paper-profile", _profile_md),
    Generated("reports/paper-profile/summary.json", WHOLE, "pilot profile-report reports/paper-profile",
              _profile_json),
    Generated("reports/fmu-profile/summary.md", WHOLE, "pilot profile-report reports/fmu-profile",
              lambda root: _profile_md(root, FMU_PROFILE)),
    Generated("reports/fmu-profile/summary.json", WHOLE, "pilot profile-report reports/fmu-profile",
              lambda root: _profile_json(root, FMU_PROFILE)),
)

RECORDS = {
    "reports/paper-profile/seed-0/results.md": "seed 0's experiment's tables, copied out by `pilot profile-run`",
    "reports/paper-profile/2026-12-16-three-epochs/results.md": "the tables of that run's experiment",
    "reports/t38-profile/results.md": "the tables of the t38 profile's experiment",
    "reports/fmu-profile/seed-0/results.md": "seed 0's experiment's tables, copied out by `pilot profile-run`",
    "reports/fmu-profile/seed-1/results.md": "seed 1's experiment's tables, copied out by `pilot profile-run`",
}
"""Generated in a run's experiment and kept as that run's record, beside the metrics it was made from."""

MARKED = re.compile(r"^_Generated by `|do not edit by hand|^Made by `pilot ", re.MULTILINE)
BLOCKS = re.compile(r"<!-- ([\w-]+):start -->(.*?)<!-- \1:end -->", re.DOTALL)


def difference(entry: Generated, root: Path) -> str | None:
    """None when ``entry``'s file under ``root`` is what its command writes; else which file, block and line."""
    committed, generated = (root / entry.file).read_text(), entry.expected(root)
    if committed == generated:
        return None
    pairs = zip_longest(committed.splitlines(), generated.splitlines(), fillvalue="")
    line, (have, want) = next((i, pair) for i, pair in enumerate(pairs, 1) if pair[0] != pair[1])
    return (f"{entry.file}, block '{entry.block}': not what `{entry.command}` writes from the committed files "
            f"(line {line}: committed {have[:160]!r}, generated {want[:160]!r}); run the command")


def marked(root: Path) -> set[tuple[str, str]]:
    """(file, block) of every block marked generated in README.md, docs/*.md and reports/**/*.md."""
    found = set()
    for path in [root / "README.md", *sorted((root / "docs").glob("*.md")), *sorted((root / "reports").rglob("*.md"))]:
        text = path.read_text()
        name = str(path.relative_to(root))
        found |= {(name, block) for block, _ in BLOCKS.findall(text)}
        if MARKED.search(BLOCKS.sub("", text)):
            found.add((name, WHOLE))
    return found


@pytest.mark.parametrize("entry", GENERATED, ids=[f"{e.file}:{e.block}" for e in GENERATED])
def test_every_generated_block_is_what_its_command_writes(entry: Generated, repo_root: Path) -> None:
    found = difference(entry, repo_root)
    assert found is None, found


def test_every_block_marked_generated_is_checked(repo_root: Path) -> None:
    found = marked(repo_root)
    known = {(e.file, e.block) for e in GENERATED} | {(file, WHOLE) for file in RECORDS}
    assert found - known == set(), "a block marked generated that no entry of GENERATED recomputes"
    blocks = {(e.file, e.block) for e in GENERATED if e.block != WHOLE and e.file.endswith(".md")}
    assert blocks <= found, "an entry of GENERATED whose markers are gone"


def _copy(repo_root: Path, root: Path) -> Path:
    """The generated files and their committed inputs under ``root``."""
    for name in ("README.md", "docs/results.md", "reports/results.md", "reports/seeds.md", "reports/seeds.json",
                 "reports/airframes.md", "reports/airframes.json", "reports/demos-compatibility/compatibility.md",
                 *(f"reports/randomised-airframes/airframes-{run}.{kind}" for run in ("base", "rand0")
                   for kind in ("md", "json")),
                 "params.yaml"):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(repo_root / name, root / name)
    shutil.copytree(repo_root / "metrics", root / "metrics")
    shutil.copytree(repo_root / PROFILE, root / PROFILE)
    shutil.copytree(repo_root / FMU_PROFILE, root / FMU_PROFILE)
    for folder in ("datasets/demos", "datasets/demos-t38"):
        shutil.copytree(repo_root / folder, root / folder)
    return root


def _edit(path: Path, old: str, new: str, inside: str | None = None) -> None:
    """Replace the first ``old`` (within the block ``inside`` when given) by ``new``."""
    text = path.read_text()
    start = text.index(f"<!-- {inside}:start -->") if inside else 0
    at = text.index(old, start)
    path.write_text(text[:at] + new + text[at + len(old):])


def _stale(root: Path) -> dict[str, str]:
    return {f"{e.file}:{e.block}": found for e in GENERATED if (found := difference(e, root))}


def test_a_number_edited_by_hand_fails_naming_the_file_and_block(repo_root: Path, tmp_path: Path) -> None:
    root = _copy(repo_root, tmp_path)
    assert _stale(root) == {}
    _edit(root / "README.md", "BC PQR-MSE: 0.153 (0.0641-0.253)", "BC PQR-MSE: 0.15 (0.0641-0.253)", "seeds")
    _edit(root / "docs/results.md", "| chandelle | C-DAgger | 8 | 68931 |", "| chandelle | C-DAgger | 8 | 68930 |",
          "results")
    _edit(root / "reports/seeds.md", "3 of 3", "2 of 3")
    stale = _stale(root)
    assert sorted(stale) == ["README.md:seeds", "docs/results.md:results", "reports/seeds.md:the file"]
    assert "README.md, block 'seeds'" in stale["README.md:seeds"] and "0.15 (0.0641" in stale["README.md:seeds"]
    assert "docs/results.md, block 'results'" in stale["docs/results.md:results"]
    assert f"`{SEEDS}`" in stale["reports/seeds.md:the file"]


def test_prose_outside_a_block_is_free_and_an_edited_input_is_caught(repo_root: Path, tmp_path: Path) -> None:
    root = _copy(repo_root, tmp_path)
    _edit(root / "README.md", "## Results over seeds", "## Results over the seeds")
    _edit(root / "docs/results.md", "## What the results show", "## What the tables show")
    assert _stale(root) == {}
    data = json.loads((root / "reports/seeds.json").read_text())
    data["per_seed"]["0"]["bc/chandelle/bc/pqr_mse"] *= 2  # a seed's number moved: every table from it moves
    write_json(data, root / "reports/seeds.json")
    metrics = json.loads((root / "metrics/dagger.json").read_text())
    metrics["split_s"]["final"]["pqr_mse"] = 0.5
    write_json(metrics, root / "metrics/dagger.json")
    assert sorted(_stale(root)) == ["README.md:seeds", "docs/results.md:results", "reports/results.md:the file",
                                    "reports/seeds.json:aggregate", "reports/seeds.md:the file"]


def test_seeds_json_holds_the_numbers_of_the_seeds_experiments(repo_root: Path) -> None:
    """Where the experiments ``seed-<n>`` are (``dvc exp pull`` in a clone), reports/seeds.json holds their
    numbers."""
    refs = subprocess.run(["git", "for-each-ref", "--format=%(refname)", "refs/exps/"], cwd=repo_root,
                          capture_output=True, text=True, check=False).stdout.split()
    if not any(ref.rsplit("/", 1)[-1].startswith("seed-") for ref in refs):
        pytest.skip("no seed-<n> experiments in this clone (dvc exp pull fetches them)")
    data = _seeds(repo_root)
    commit, runs = seed_metrics(repo_root, data["seeds"])
    assert commit == data["commit"], f"run `{SEEDS}`"
    assert seeds.per_seed(runs) == data["per_seed"], f"run `{SEEDS}`"
    assert seeds.aggregate(runs) == data["aggregate"], f"run `{SEEDS}`"


def test_the_report_stage_writes_its_page_and_block_or_nothing(repo_root: Path, tmp_path: Path) -> None:
    result = _report(repo_root)
    assert result.metrics() == {} and result.document() == (repo_root / "reports/results.md").read_text()
    page = tmp_path / "page.md"
    page.write_text("# Page\n\n<!-- results:start -->\nold\n<!-- results:end -->\n\nprose\n")
    report.write(result, report.ReportOutputs(tmp_path / "out" / "results.md", page))
    assert (tmp_path / "out" / "results.md").read_text() == result.document()
    assert report.read_block(page.read_text()) == result.markdown and page.read_text().endswith("\n\nprose\n")
    bare = tmp_path / "bare.md"
    bare.write_text("no block\n")
    with pytest.raises(PilotcoreError, match="no '<!-- results:start -->'"):
        report.write(result, report.ReportOutputs(tmp_path / "none" / "results.md", bare))
    assert not (tmp_path / "none").exists()  # refused before anything was written
    with pytest.raises(PilotcoreError, match="is not a folder"):
        report.run(report.ReportInputs(tmp_path / "missing"))
