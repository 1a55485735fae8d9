"""Every dataclass field of pilotcore and flows is documented where it is declared: an attribute docstring (a string
literal on the line right after the field), which names the unit when the field's name ends with one (``dt_s``: s)."""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

UNIT_SPELLINGS: dict[str, tuple[str, ...]] = {
    "_slugft2ps": ("slug·ft²/s", "slug ft^2/s", "slug·ft^2/s"),
    "_slugft2": ("slug·ft²", "slug ft^2", "slug·ft^2"),
    "_fps2": ("ft/s²", "ft/s^2"),
    "_rps2": ("rad/s²", "rad/s^2"),
    "_ft2": ("ft²", "ft^2"),
    "_fps": ("ft/s",),
    "_rps": ("rad/s",),
    "_dps": ("deg/s",),
    "_psf": ("lbf/ft²", "lbf/ft^2", "psf"),
    "_lbf": ("lbf",),
    "_rad": ("rad", "radian", "radians"),
    "_deg": ("deg", "degree", "degrees"),
    "_ft": ("ft", "feet"),
    "_in": ("in", "inch", "inches"),
    "_cbar": ("cbar", "chord"),
    "_g": ("g",),
    "_seconds": ("s", "second", "seconds"),
    "_s": ("s", "second", "seconds"),
}
"""Unit suffix of a field name -> the spellings of that unit a docstring may use."""
_SUFFIXES = sorted(UNIT_SPELLINGS, key=len, reverse=True)  # the longest first: ``_fps2`` before ``_s``


def _is_dataclass_decorator(node: ast.expr) -> bool:
    target = node.func if isinstance(node, ast.Call) else node
    return (isinstance(target, ast.Name) and target.id == "dataclass") or (
        isinstance(target, ast.Attribute) and target.attr == "dataclass")


def _docstring_after(body: list[ast.stmt], i: int) -> str | None:
    """The string literal that starts on the line right after statement ``body[i]``, if there is one."""
    if i + 1 >= len(body):
        return None
    following = body[i + 1]
    if (isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str) and following.lineno == body[i].end_lineno + 1):
        return following.value.value
    return None


def dataclass_fields(source: str, module: str) -> Iterator[tuple[str, str, str | None]]:
    """``(module:Class.field, field name, attribute docstring or None)`` of every dataclass field in ``source``
    (class variables excepted)."""
    for node in ast.walk(ast.parse(source)):
        if not (isinstance(node, ast.ClassDef) and any(map(_is_dataclass_decorator, node.decorator_list))):
            continue
        for i, statement in enumerate(node.body):
            if (isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name)
                    and "ClassVar" not in ast.unparse(statement.annotation)):
                name = statement.target.id
                yield f"{module}:{node.name}.{name}", name, _docstring_after(node.body, i)


def unit_suffix(name: str) -> str | None:
    return next((suffix for suffix in _SUFFIXES if name.endswith(suffix)), None)


def names_unit(docstring: str, suffix: str) -> bool:
    """Whether ``docstring`` spells the unit of ``suffix`` as a word of its own (``s`` in ``0.1 s``, not in
    ``rad/s`` or ``pilot's``; ``rad/s`` not in ``rad/s²``)."""
    return any(re.search(rf"(?<![\w/·^'’.]){re.escape(spelling)}(?![\w/·^²])", docstring)
               for spelling in UNIT_SPELLINGS[suffix])


def _module(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@pytest.fixture(scope="module")
def fields(repo_root: Path) -> list[tuple[str, str, str | None]]:
    return [field for package in ("pilotcore", "flows") for path in sorted((repo_root / package).rglob("*.py"))
            for field in dataclass_fields(path.read_text(), _module(path, repo_root))]


def test_the_walk_finds_the_dataclass_fields(fields: list[tuple[str, str, str | None]]) -> None:
    found = {where for where, _, _ in fields}
    assert {"pilotcore.aircraft.params:AircraftParams.weight_lbf", "pilotcore.learn.bc:BCConfig.epochs",
            "pilotcore.maneuvers:Phase.nz_g", "flows.registry:PathOption.flag"} <= found
    assert len(found) == len(fields) > 200


def test_every_dataclass_field_has_an_attribute_docstring(fields: list[tuple[str, str, str | None]]) -> None:
    undocumented = [where for where, _, doc in fields if doc is None or not doc.strip()]
    assert undocumented == [], f"{len(undocumented)} dataclass fields without a docstring:\n" + "\n".join(undocumented)


def test_a_unit_in_a_field_name_is_named_in_its_docstring(fields: list[tuple[str, str, str | None]]) -> None:
    unnamed = [f"{where} ({' or '.join(UNIT_SPELLINGS[suffix])})" for where, name, doc in fields
               if doc and (suffix := unit_suffix(name)) and not names_unit(doc, suffix)]
    assert unnamed == [], "docstrings that do not name the unit of their field:\n" + "\n".join(unnamed)


def test_the_checks_read_a_dataclass_as_written() -> None:
    source = '''
import dataclasses
from dataclasses import dataclass
from typing import ClassVar

@dataclass(frozen=True)
class Config:
    dt_s: float = 0.01
    """Integration step, s."""
    vt_fps: float = 750.0

    """Detached by a blank line."""
    rate_rps: float = 1.0
    """How fast it turns, rad/s^2."""
    KIND: ClassVar[str] = "config"

@dataclasses.dataclass
class Plain:
    h_ft: float
    """Altitude above sea level, ft."""

class NotADataclass:
    x: float
'''
    found = {where: doc for where, _, doc in dataclass_fields(source, "m")}
    assert list(found) == ["m:Config.dt_s", "m:Config.vt_fps", "m:Config.rate_rps", "m:Plain.h_ft"]
    assert found["m:Config.vt_fps"] is None
    assert [names_unit(found[f"m:{where}"] or "", unit_suffix(where) or "")
            for where in ("Config.dt_s", "Config.rate_rps", "Plain.h_ft")] == [True, False, True]
    assert unit_suffix("jx_slugft2") == "_slugft2" and unit_suffix("g_fps2") == "_fps2"
    assert unit_suffix("tremor_std") is None
    assert not names_unit("The pilot's delay.", "_s") and not names_unit("Roll rate, rad/s.", "_s")
    assert names_unit("Fastest throttle movement per s.", "_s") and not names_unit("e.g. a pull", "_g")
