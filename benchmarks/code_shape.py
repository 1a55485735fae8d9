"""The shape of the code a newcomer reads: stage shapes, file and function sizes, local imports, loose types,
documented fields.

    .venv/bin/python benchmarks/code_shape.py [ROOT] [--json]

ROOT is a checkout (default: this one), so two checkouts (for example ``git worktree add /tmp/old <rev>``) can be
compared side by side. Every figure comes from the source text alone (``ast``); nothing is imported.
"""

from __future__ import annotations

import argparse
import ast
import json
from pathlib import Path
from typing import Any

PACKAGES = ("pilotcore", "flows")
"""The folders measured."""
LONG_FUNCTION_LINES = 60
"""A function longer than this many lines counts as long."""
STAGE_MODULES = ("trim", "sweep", "bc", "cdagger", "tl", "adapt", "report")
"""The modules of ``pilotcore/stages/`` that are DVC stages."""


def _files(root: Path) -> list[Path]:
    return sorted(p for package in PACKAGES for p in (root / package).rglob("*.py"))


def _functions(tree: ast.AST) -> list[ast.FunctionDef | ast.AsyncFunctionDef]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]


def _local_imports(tree: ast.AST) -> int:
    """Import statements inside a function body (``TYPE_CHECKING`` blocks are at module level, not counted)."""
    return sum(isinstance(n, ast.Import | ast.ImportFrom) for f in _functions(tree) for n in ast.walk(f)
               if n is not f)


def _loose_project(tree: ast.AST) -> int:
    """Signatures with a parameter named ``project`` annotated ``Any``."""
    return sum(any(a.arg == "project" and isinstance(a.annotation, ast.Name) and a.annotation.id == "Any"
                   for a in [*f.args.args, *f.args.kwonlyargs]) for f in _functions(tree))


def _is_dataclass(node: ast.ClassDef) -> bool:
    for decorator in node.decorator_list:
        target = decorator.func if isinstance(decorator, ast.Call) else decorator
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
        if name == "dataclass":
            return True
    return False


def _fields(tree: ast.AST) -> tuple[int, int]:
    """(dataclass fields, of them with an attribute docstring on the next statement)."""
    total = documented = 0
    for node in ast.walk(tree):
        if not (isinstance(node, ast.ClassDef) and _is_dataclass(node)):
            continue
        body = node.body
        for i, statement in enumerate(body):
            if isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name):
                annotation = ast.unparse(statement.annotation)
                if annotation.startswith(("ClassVar", "typing.ClassVar")):
                    continue
                total += 1
                following = body[i + 1] if i + 1 < len(body) else None
                documented += isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant) \
                    and isinstance(following.value.value, str)
    return total, documented


def _stage_shape(path: Path) -> list[str]:
    """The public module-level functions of a stage module: its shape as a caller sees it."""
    if not path.exists():
        return []
    tree = ast.parse(path.read_text())
    return [n.name for n in tree.body if isinstance(n, ast.FunctionDef) and not n.name.startswith("_")]


def measure(root: Path) -> dict[str, Any]:
    """Every figure of the table for the checkout at ``root``."""
    sizes: dict[str, int] = {}
    long_functions: list[str] = []
    local = loose = fields = documented = 0
    for path in _files(root):
        text = path.read_text()
        tree = ast.parse(text)
        name = str(path.relative_to(root))
        sizes[name] = len(text.splitlines())
        long_functions += [f"{name}:{f.name}" for f in _functions(tree)
                           if (f.end_lineno or f.lineno) - f.lineno + 1 > LONG_FUNCTION_LINES]
        local += _local_imports(tree)
        loose += _loose_project(tree)
        total, done = _fields(tree)
        fields, documented = fields + total, documented + done
    largest = max(sizes, key=lambda k: sizes[k])
    return {
        "stage_shapes": {m: _stage_shape(root / "pilotcore" / "stages" / f"{m}.py") for m in STAGE_MODULES},
        "largest_file": {"path": largest, "lines": sizes[largest]},
        "functions_over_60_lines": sorted(long_functions),
        "imports_inside_functions": local,
        "project_any_signatures": loose,
        "dataclass_fields": fields,
        "documented_fields": documented,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", nargs="?", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    figures = measure(args.root)
    if args.json:
        print(json.dumps(figures, indent=2))
        return
    for stage, shape in figures["stage_shapes"].items():
        print(f"stage {stage:>8}: {', '.join(shape)}")
    print(f"largest file: {figures['largest_file']['path']} ({figures['largest_file']['lines']} lines)")
    print(f"functions over {LONG_FUNCTION_LINES} lines: {len(figures['functions_over_60_lines'])}")
    print(f"imports inside functions: {figures['imports_inside_functions']}")
    print(f"`project: Any` signatures: {figures['project_any_signatures']}")
    print(f"documented dataclass fields: {figures['documented_fields']} of {figures['dataclass_fields']}")


if __name__ == "__main__":
    main()
