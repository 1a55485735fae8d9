"""What the data-compatibility check costs per demonstration: reading each shipped demonstration with the check
and without it, in one run.

    .venv/bin/python benchmarks/compatibility_cost.py [--repeats N] [FOLDER ...]

Per file: the median wall time of ``read_demo`` (schema, range and time checks, then the compatibility check)
over ``--repeats`` reads, with the check on and off, and the ratio. The references stage reads every
demonstration once, so the sum is what the check adds to it.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

from pilotcore.data.demos import read_demo
from pilotcore.stages.project import load_params


def _median_s(path: Path, limits: object, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        read_demo(path, limits)  # type: ignore[arg-type]
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="*", type=Path, default=[Path("datasets/demos"), Path("datasets/demos-t38")])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    args = parser.parse_args()
    on = load_params(args.params).demos.limits()
    off = dataclasses.replace(on, compatibility=dataclasses.replace(on.compatibility, enabled=False))
    files = sorted(p for folder in args.folders for p in folder.glob("*.parquet"))
    total_on = total_off = 0.0
    print(f"{'file':<52} {'rows':>5} {'with (ms)':>10} {'without (ms)':>12} {'ratio':>6}")
    for path in files:
        rows = len(read_demo(path, off)[0])
        with_check, without = _median_s(path, on, args.repeats), _median_s(path, off, args.repeats)
        total_on, total_off = total_on + with_check, total_off + without
        print(f"{path!s:<52} {rows:>5} {1e3 * with_check:>10.1f} {1e3 * without:>12.1f} "
              f"{with_check / without:>6.1f}")
    print(f"all {len(files)} files: {1e3 * total_on:.0f} ms with the check, {1e3 * total_off:.0f} ms without "
          f"(+{1e3 * (total_on - total_off):.0f} ms)")


if __name__ == "__main__":
    main()
