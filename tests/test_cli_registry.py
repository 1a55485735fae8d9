"""The ``pilot`` stage commands and dvc.yaml agree: every option a stage's ``cmd`` passes exists, and its
default is the path dvc.yaml gives, so running a stage command bare does what ``dvc repro`` does; docs/cli.md is
the typer app's own generated reference."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import typer
import yaml

from flows.cli import app

pytestmark = pytest.mark.unit


def _command(words: list[str]) -> Any:
    command: Any = typer.main.get_command(app)
    while hasattr(command, "commands") and words and words[0] in command.commands:
        command = command.commands[words.pop(0)]
    return command


def test_stage_commands_default_to_the_paths_of_dvc_yaml(repo_root: Path) -> None:
    stages = yaml.safe_load((repo_root / "dvc.yaml").read_text())["stages"]
    params = yaml.safe_load((repo_root / "params.yaml").read_text())

    def resolved(value: str) -> str:  # dvc.yaml's ${section.key}: the value params.yaml gives it
        if not (value.startswith("${") and value.endswith("}")):
            return value
        node = params
        for key in value[2:-1].split("."):
            node = node[key]
        return str(node)

    checked = 0
    for name, stage in stages.items():
        words = shlex.split(stage["cmd"])
        assert words[0] == "pilot", name
        rest = words[1:]
        command = _command(rest)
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
            if name != "dagger" and word not in ("--params", "--method"):  # dagger is cdagger with its own outputs
                assert str(default) == value, f"{name}: {word} defaults to {default}, dvc.yaml passes {value}"
                checked += 1
            i += 2
    assert checked >= 30


def test_docs_cli_md_is_the_generated_reference(repo_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli.md"
    subprocess.run([str(Path(sys.executable).parent / "typer"), "flows.cli", "utils", "docs", "--name", "pilot",
                    "--output", str(out)], check=True, capture_output=True, cwd=repo_root)
    assert (repo_root / "docs" / "cli.md").read_text() == out.read_text(), "run `make docs`"
