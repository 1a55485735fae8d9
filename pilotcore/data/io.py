"""Atomic Parquet I/O: write to a temporary name in the target folder, fsync, rename.

A reader never sees a half-written file, and an interrupted write leaves only a ``.tmp-*`` file that the
next write of the same path replaces. Metadata (JSON) travels in the Parquet footer under ``pilotcore``.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pilotcore.errors import DataError, OutputError

METADATA_KEY = b"pilotcore"


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success fsync it and rename it over ``path``.

    A failed write (disk full, file too large, unwritable folder) raises :class:`OutputError` naming ``path``;
    the temporary file is removed and ``path`` keeps whatever it held before.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".tmp-{path.name}-", dir=path.parent)
    except OSError as exc:
        blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
        reason = f"{blocking} is a file, not a folder" if blocking else exc.strerror or str(exc)
        raise OutputError(f"{path}: cannot create it ({reason})") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"{path}: could not be written ({_reason(exc)}); nothing was left under its name") from exc
    finally:
        tmp.unlink(missing_ok=True)


def _reason(exc: OSError) -> str:
    """``File too large`` for pyarrow's ``Error writing bytes ... [errno 27] File too large`` as for ``open``."""
    text = exc.strerror or str(exc)
    return text.rsplit("] ", 1)[-1] if "[errno" in text else text


def write_parquet(table: pa.Table, path: Path, metadata: Mapping[str, Any]) -> Path:
    """Write ``table`` with ``metadata`` (JSON-serialisable) atomically; returns ``path``."""
    merged = dict(table.schema.metadata or {})
    merged[METADATA_KEY] = json.dumps(metadata, sort_keys=True, default=str).encode()
    table = table.replace_schema_metadata(merged)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return path


def read_metadata(path: Path) -> dict[str, Any]:
    """The ``pilotcore`` metadata of a Parquet file written by :func:`write_parquet`."""
    raw = (pq.read_schema(path).metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise DataError(f"{path}: no pilotcore metadata in the Parquet footer")
    return json.loads(raw)  # type: ignore[no-any-return]


WALL_CLOCK_KEYS = frozenset({"seconds", "train_seconds", "windows_per_s", "steps_per_s", "fine_tune_seconds",
                             "scratch_seconds"})
"""Keys of wall-clock measurements (times, rates). Stage outputs leave them out, so the same run gives the same bytes
on any machine and on any day; the stages print them to their log (the Prefect run) instead."""


def without_wall_clock(value: Any) -> Any:
    """``value`` (nested dicts and lists) without the keys of :data:`WALL_CLOCK_KEYS`."""
    if isinstance(value, Mapping):
        return {k: without_wall_clock(v) for k, v in value.items() if k not in WALL_CLOCK_KEYS}
    if isinstance(value, list | tuple):
        return [without_wall_clock(v) for v in value]
    return value


def write_json(payload: Mapping[str, Any], path: Path) -> Path:
    """Write JSON atomically (sorted keys, trailing newline)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    return path


def rollout_id(maneuver: str, vt_fps: float, h_ft: float) -> str:
    return f"{maneuver}-vt{vt_fps:g}-h{h_ft:g}"
