"""The code a module runs: the files of its import closure (pilotcore and flows), and a hash of them.

DVC's code dependencies of each stage and the resume keys of long runs (sweep chunks, C-DAgger iterations,
TD3 checkpoints) are both taken from here, so neither is a hand-written list that can drift from the imports.
The import graph is grimp's: every import statement that runs, wherever it stands in a module (imports under
``TYPE_CHECKING`` never run and are left out).

The walk stops at :data:`STOP`: ``pilotcore.stages.project`` parses the whole of params.yaml, so it imports the
config class of every section; the modules it imports for that are the code of the stages that read those
sections, not of the stage at hand (its own config classes it imports itself). The module itself is kept.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import grimp

PACKAGES = ("pilotcore", "flows")
STOP = ("pilotcore.stages.project",)
"""Modules kept in a closure but not walked through."""
ROOT = Path(__file__).resolve().parents[1]
"""The folder that holds the ``pilotcore`` and ``flows`` packages (the repository root)."""


@functools.cache
def _graph() -> grimp.ImportGraph:
    return grimp.build_graph(*PACKAGES, cache_dir=None, exclude_type_checking_imports=True)


def _path(module: str) -> Path:
    parts = module.split(".")
    package = ROOT.joinpath(*parts, "__init__.py")
    return package if package.exists() else ROOT.joinpath(*parts[:-1], f"{parts[-1]}.py")


def closure(module: str) -> tuple[str, ...]:
    """``module`` and every module it imports, directly or through others, with the packages that hold them
    (importing ``a.b.c`` runs ``a/__init__.py`` and ``a/b/__init__.py``); sorted."""
    graph = _graph()
    found: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in found:
            continue
        found.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # the packages run too, imports and all
        if name in STOP and name != module:
            continue
        todo += [m for m in graph.find_modules_directly_imported_by(name) if m.split(".")[0] in PACKAGES]
    return tuple(sorted(found))


def closure_files(module: str) -> tuple[str, ...]:
    """The repository-relative source files of :func:`closure`, sorted."""
    return tuple(sorted(_path(m).relative_to(ROOT).as_posix() for m in closure(module)))


def code_hash(module: str) -> str:
    """SHA-256 over the names and bytes of :func:`closure_files`: any change to the code ``module`` runs."""
    digest = hashlib.sha256()
    for name in closure_files(module):
        digest.update(name.encode())
        digest.update((ROOT / name).read_bytes())
    return digest.hexdigest()
