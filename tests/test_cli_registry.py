"""The ``pilot`` stage commands, the stage registry and dvc.yaml agree: each stage command's path options are the
registry's declaration of its stage (flag, default, help), the flags each stage's ``cmd`` passes are those options
(plus ``--params`` and ``--method``) and parse, every path a ``cmd`` reads is a dep and every path it writes an out,
and a default is the path dvc.yaml gives, so running a stage command bare does what ``dvc repro`` does; docs/cli.md
is the typer app's own generated reference."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import typer
import yaml

from flows import registry
from flows.cli import app

pytestmark = pytest.mark.unit

NOT_PATHS = {"--params", "--method"}
"""The flags a stage's ``cmd`` passes besides its path options."""

OTHER_OPTIONS = {
    ("trim-grid",): {"--params", "--json"},
    ("references",): {"--params"},
    ("demos", "plot"): {"--params"},
    ("fmu", "build"): {"--params"},
    ("sweep",): {"--params", "--json"},
    ("bc",): {"--params", "--json"},
    ("cdagger",): {"--params", "--method", "--json"},
    ("tl",): {"--params", "--source-models", "--json"},
    ("adapt",): {"--params", "--json"},
    ("report",): {"--page"},
}
"""Each stage command's options besides its path options."""


def _command(words: list[str] | tuple[str, ...]) -> Any:
    command: Any = typer.main.get_command(app)
    for word in words:
        command = command.get_command(None, word)
        assert command is not None, f"no command `pilot {' '.join(words)}`"
    return command


def _dvc_stages(repo_root: Path) -> dict[str, Any]:
    return yaml.safe_load((repo_root / "dvc.yaml").read_text())["stages"]  # type: ignore[no-any-return]


def _resolved(repo_root: Path) -> Any:
    params = yaml.safe_load((repo_root / "params.yaml").read_text())

    def resolved(value: str) -> str:  # dvc.yaml's ${section.key}: the value params.yaml gives it
        if not (value.startswith("${") and value.endswith("}")):
            return value
        node = params
        for key in value[2:-1].split("."):
            node = node[key]
        return str(node)

    return resolved


def _cmd(stage: dict[str, Any], words: tuple[str, ...]) -> tuple[list[str], dict[str, str]]:
    """The words of a ``cmd`` after ``pilot <command>``, and its ``--flag value`` pairs."""
    cmd = shlex.split(stage["cmd"])
    assert tuple(cmd[1:1 + len(words)]) == words and cmd[0] == "pilot", stage["cmd"]
    rest = cmd[1 + len(words):]
    flags = {word: rest[i + 1] for i, word in enumerate(rest) if word.startswith("--")}
    return rest, flags


def _declaring(stage: registry.Stage) -> registry.Stage:
    """The stage that declares the path options of ``stage``'s command (``cdagger`` for ``dagger``)."""
    [owner] = [s for s in registry.STAGES if s.words == stage.words and s.paths]
    return owner


def test_every_stage_of_dvc_yaml_runs_its_registry_command(repo_root: Path) -> None:
    stages = _dvc_stages(repo_root)
    for stage in registry.STAGES:
        _cmd(stages[stage.name], stage.words)
    assert sorted(OTHER_OPTIONS) == sorted({s.words for s in registry.STAGES})


def test_stage_commands_take_their_path_options_from_the_registry() -> None:
    for stage in registry.STAGES:
        if not stage.paths:
            continue
        command = _command(stage.words)
        options = {p.opts[0]: p for p in command.params if p.opts[0].startswith("--")}
        for path in stage.paths:
            option = options.pop(path.flag)
            assert (option.name, option.default, option.help) == (path.parameter, Path(path.default), path.help)
        assert set(options) == OTHER_OPTIONS[stage.words], stage.name


def test_dvc_yaml_passes_exactly_the_registry_path_options(repo_root: Path) -> None:
    stages = _dvc_stages(repo_root)
    for stage in registry.STAGES:
        _, flags = _cmd(stages[stage.name], stage.words)
        assert set(flags) - NOT_PATHS == {p.flag for p in _declaring(stage).paths}, stage.name


def test_a_stage_reads_its_deps_and_writes_its_outs(repo_root: Path) -> None:
    """A path an input option is given is a dep of the stage (or the folder of some), an output's an out or a
    metric: the registry's inputs and outputs are dvc.yaml's."""
    stages = _dvc_stages(repo_root)

    def listed(entries: list[Any]) -> set[str]:
        return {str(next(iter(e))) if isinstance(e, dict) else str(e) for e in entries}

    def under(value: str, paths: set[str]) -> bool:
        return any(p == value or p.startswith(value.rstrip("/") + "/") for p in paths)

    for stage in registry.STAGES:
        written = stages[stage.name]
        _, flags = _cmd(written, stage.words)
        owner = _declaring(stage)
        for path in owner.inputs:
            assert under(flags[path.flag], listed(written.get("deps", []))), (stage.name, path.flag)
        for path in owner.outputs:
            outs = listed(written.get("outs", [])) | listed(written.get("metrics", []))
            assert under(flags[path.flag], outs), (stage.name, path.flag)


def test_every_cmd_of_dvc_yaml_parses_into_the_values_it_passes(repo_root: Path) -> None:
    resolved = _resolved(repo_root)
    for stage in registry.STAGES:
        rest, flags = _cmd(_dvc_stages(repo_root)[stage.name], stage.words)
        command = _command(stage.words)
        context = command.make_context(" ".join(stage.words), [resolved(word) for word in rest])
        for path in _declaring(stage).paths:
            assert context.params[path.parameter] == Path(resolved(flags[path.flag])), (stage.name, path.flag)
        if "--method" in flags:
            assert context.params["method"] == flags["--method"]


def test_stage_commands_default_to_the_paths_of_dvc_yaml(repo_root: Path) -> None:
    resolved = _resolved(repo_root)
    checked = 0
    for name, stage in _dvc_stages(repo_root).items():
        words = shlex.split(stage["cmd"])
        assert words[0] == "pilot", name
        declared = registry.stage(name)
        rest = words[1 + len(declared.words):]
        command = _command(declared.words)
        options = {opt: p for p in command.params for opt in p.opts}
        i = 0
        while i < len(rest):
            word = rest[i]
            if not word.startswith("--"):
                i += 1
                continue
            assert word in options, f"{name}: {word} is not an option of `pilot {command.name}`"
            value = resolved(rest[i + 1])
            default = options[word].default
            if name != "dagger" and word not in NOT_PATHS:  # dagger is cdagger with its own outputs
                assert str(default) == value, f"{name}: {word} defaults to {default}, dvc.yaml passes {value}"
                checked += 1
            i += 2
    assert checked >= 30


def test_docs_cli_md_is_the_generated_reference(repo_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli.md"
    subprocess.run([str(Path(sys.executable).parent / "typer"), "flows.cli", "utils", "docs", "--name", "pilot",
                    "--output", str(out)], check=True, capture_output=True, cwd=repo_root)
    assert (repo_root / "docs" / "cli.md").read_text() == out.read_text(), "run `make docs`"
