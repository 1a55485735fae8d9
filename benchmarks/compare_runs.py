"""Compare the outputs of two pipeline runs (two checkouts after `dvc repro`): which files are byte-identical.

    python benchmarks/compare_runs.py RUN_A RUN_B

Weights (`*.pt`), Parquet, figures and Markdown are compared byte for byte; JSON (metrics, model cards, plots)
after dropping wall-clock fields (seconds, rates); Rerun recordings by their logged data, chunk by chunk, without
the row ids, log times and start time every recording stamps anew; SB3 zips by their members (networks and
optimisers) without SB3's `data` member, which holds the wall-clock start and episode times. Prints one line
per difference (for JSON, the keys that differ) and a summary per kind; exit 1 if a weight, Parquet or metrics
file differs. A C-DAgger card records the hash of the code its iteration ran (``input_hash``), so a code change
shows there by design.
"""

from __future__ import annotations

import hashlib
import json
import sys
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any

import rerun.chunk as rc

FOLDERS = ("data", "models", "metrics", "reports", "recordings", "plots")
WALL_CLOCK = ("seconds", "per_s", "start_time", "zip_sha256")
"""JSON keys containing one of these measure time, not results (a card's hash of its SB3 zip covers the zip's
wall-clock metadata)."""
RRD_STAMPS = ("RowId", "start_time", "log_time")


def _strip(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if not any(w in k for w in WALL_CLOCK)}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _rrd(path: Path) -> list[tuple[str, list[str], list[Any]]]:
    out = []
    for chunk in rc.RrdReader(str(path)).store().stream():
        batch = chunk.to_record_batch()
        names = sorted(n for n in batch.schema.names if not any(s in n for s in RRD_STAMPS))
        out.append((chunk.entity_path, names, [batch.column(n) for n in names]))
    return out


def _same_rrd(a: Path, b: Path) -> bool:
    x, y = _rrd(a), _rrd(b)
    return len(x) == len(y) and all(p[0] == q[0] and p[1] == q[1] and all(u.equals(v) for u, v in zip(p[2], q[2],
                                                                                                      strict=True))
                                    for p, q in zip(x, y, strict=True))


def _zip_members(path: Path) -> dict[str, str]:
    with zipfile.ZipFile(path) as archive:
        members = {}
        for name in archive.namelist():
            if name != "data":  # SB3's metadata: its start time and episode wall times, pickled
                members[name] = hashlib.sha256(archive.read(name)).hexdigest()
    return members


def same(a: Path, b: Path) -> bool:
    """The two files hold the same results."""
    if a.suffix == ".rrd":
        return _same_rrd(a, b)
    if a.suffix == ".zip":
        return _zip_members(a) == _zip_members(b)
    if a.suffix == ".json":
        try:
            return bool(_strip(json.loads(a.read_text())) == _strip(json.loads(b.read_text())))
        except json.JSONDecodeError:
            return a.read_bytes() == b.read_bytes()  # not JSON after all: compare as written
    return a.read_bytes() == b.read_bytes()


def json_differences(a: Path, b: Path) -> list[str]:
    """The dotted keys whose values differ between two JSON files (wall-clock fields left out)."""
    def walk(x: Any, y: Any, path: str) -> list[str]:
        if isinstance(x, dict) and isinstance(y, dict):
            return [d for k in sorted(set(x) | set(y)) for d in walk(x.get(k), y.get(k), f"{path}.{k}")]
        return [] if x == y else [path.lstrip(".") or "(the whole file)"]
    return walk(_strip(json.loads(a.read_text())), _strip(json.loads(b.read_text())), "")


def main(run_a: Path, run_b: Path) -> int:
    files = {str(p.relative_to(run_a)) for f in FOLDERS for p in (run_a / f).rglob("*") if p.is_file()}
    other = {str(p.relative_to(run_b)) for f in FOLDERS for p in (run_b / f).rglob("*") if p.is_file()}
    for name in sorted(files ^ other):
        print(f"only in {run_a if name in files else run_b}: {name}")
    kinds: Counter[str] = Counter()
    differing: Counter[str] = Counter()
    keys: Counter[str] = Counter()
    for name in sorted(files & other):
        kind = Path(name).suffix or "(none)"
        kinds[kind] += 1
        if not same(run_a / name, run_b / name):
            differing[kind] += 1
            where = json_differences(run_a / name, run_b / name) if kind == ".json" else []
            keys.update(where)
            print(f"differs: {name}" + (f" ({', '.join(where)})" if where else ""))
    for kind in sorted(kinds):
        print(f"{kind}: {kinds[kind] - differing[kind]} of {kinds[kind]} the same")
    for key, count in sorted(keys.items()):
        print(f"JSON key {key}: differs in {count} files")
    fatal = any(differing[k] for k in (".pt", ".parquet")) or any(
        n.startswith("metrics/") and not same(run_a / n, run_b / n) for n in files & other)
    return 1 if fatal or files ^ other else 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
