"""``pilot``: the command line of pilotcore. Every command that computes numbers accepts ``--json``.

Errors from bad input are printed as one line (``error: <what and where>``) with exit status 2; a file that cannot
be read or written (disk full, unwritable folder), as one line naming it with exit status 3.

The commands live in modules by purpose, each a ``typer.Typer`` that imports what its commands run at its top:
:data:`COMMAND_MODULES` add their commands to ``pilot`` itself, :data:`GROUP_MODULES` are one command each with
subcommands (``pilot bench sim``). A module is imported when one of its commands runs; ``pilot --help`` lists the
commands from the modules' source (each command's docstring), so it imports neither torch nor Prefect.
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
from collections.abc import Iterator, MutableMapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup

from pilotcore import kernels
from pilotcore.errors import PilotcoreError

COMMAND_MODULES = ("flows.cli.aircraft", "flows.cli.stages", "flows.cli.flight", "flows.cli.review",
                   "flows.cli.pipeline")
"""Modules whose commands are commands of ``pilot`` itself, in the order ``pilot --help`` lists them."""
GROUP_MODULES = ("flows.cli.bench", "flows.cli.demos", "flows.cli.fmu")
"""Modules that are one command of ``pilot`` each (named as the module), their commands its subcommands; the
module's docstring is the command's help."""


@functools.cache
def command_index() -> dict[str, tuple[str, str]]:
    """Every command of ``pilot``: its module and help, as the modules' source declares them."""
    index: dict[str, tuple[str, str]] = {}
    for module in COMMAND_MODULES:
        for name, help_text in _declared_commands(_source(module)):
            index[name] = (module, help_text)
    for module in GROUP_MODULES:
        index[module.rsplit(".", 1)[1]] = (module, ast.get_docstring(_source(module)) or "")
    return index


def _source(module: str) -> ast.Module:
    spec = importlib.util.find_spec(module)
    assert spec is not None and spec.origin is not None, module
    return ast.parse(Path(spec.origin).read_text())


def _declared_commands(tree: ast.Module) -> Iterator[tuple[str, str]]:
    """(name, docstring) of every function of ``tree`` decorated ``@app.command("<name>")``."""
    for node in tree.body:
        if not isinstance(node, ast.FunctionDef):
            continue
        for decorator in node.decorator_list:
            match decorator:
                case ast.Call(func=ast.Attribute(attr="command"), args=[ast.Constant(value=str(name)), *_]):
                    yield name, ast.get_docstring(node) or ""


@functools.cache
def _group(module: str) -> TyperGroup:
    """The commands of ``module``, imported now."""
    return typer.main.get_group(importlib.import_module(module).app)


class _Commands(MutableMapping[str, Any]):
    """The commands of ``pilot`` by name; a module is imported when one of its commands is first looked up."""

    def __init__(self) -> None:
        self._added: dict[str, Any] = {}

    def __getitem__(self, name: str) -> Any:
        if name in self._added:
            return self._added[name]
        group = _group(command_index()[name][0])
        return group if group.name == name else group.commands[name]

    def __setitem__(self, name: str, command: Any) -> None:
        self._added[name] = command

    def __delitem__(self, name: str) -> None:
        del self._added[name]

    def __iter__(self) -> Iterator[str]:
        yield from command_index()
        yield from (name for name in self._added if name not in command_index())

    def __len__(self) -> int:
        return len({*command_index(), *self._added})


class _FrontDoor(TyperGroup):
    """``pilot``: its commands loaded on use, listed from their source, and every input error one line."""

    def __init__(self, **attrs: Any) -> None:
        super().__init__(**attrs)
        self.commands = _Commands()
        self._listing = False

    def list_commands(self, ctx: Any) -> list[str]:
        return list(self.commands)

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        if self._listing and cmd_name in command_index():
            return TyperCommand(cmd_name, help=command_index()[cmd_name][1])
        return self.commands.get(cmd_name)

    @contextmanager
    def _from_source(self) -> Iterator[None]:
        """Commands looked up meanwhile are their name and help only (for a listing)."""
        self._listing = True
        try:
            yield
        finally:
            self._listing = False

    def format_help(self, ctx: Any, formatter: Any) -> None:
        with self._from_source():
            super().format_help(ctx, formatter)

    def shell_complete(self, ctx: Any, incomplete: str) -> Any:
        with self._from_source():
            return super().shell_complete(ctx, incomplete)

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except PilotcoreError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from None
        except OSError as exc:  # disk full, file too large, unwritable or missing folder: the machine, not a bug
            where = exc.filename or "an output file"
            typer.echo(f"error: cannot write or read {where}: {exc.strerror or exc}", err=True)
            raise typer.Exit(code=3) from None


app = typer.Typer(help="pilotcore: pilot models for agile aircraft.", no_args_is_help=True, cls=_FrontDoor)


@app.callback()
def _check_kernels() -> None:
    """A mistyped PILOT_KERNELS stops every command in one line before anything runs."""
    kernels.mode()


def main() -> None:
    app()
