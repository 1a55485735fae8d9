"""The synthetic pilot on several aircraft, with and without feeling them out first: how many of the demo
flights (every demo maneuver at every demo trim, two tremor seeds) meet the completion criteria.

    python benchmarks/pilot_airframes.py [--aircraft source,target,jsbsim:T38,...] [--params params.yaml]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from pilotcore import maneuvers
from pilotcore.aircraft.factory import make_aircraft
from pilotcore.control.pilot import fly
from pilotcore.stages.project import load_params


def completions(project, aircraft: str, adapt: bool, seeds: tuple[int, ...]) -> tuple[int, int, list[str]]:  # type: ignore[no-untyped-def]
    config = dataclasses.replace(project.demos.pilot, adapt=adapt)
    done, failures = 0, []
    flights = [(m, vt, h, s) for m in project.demos.maneuvers for vt, h in project.demos.trims() for s in seeds]
    for maneuver, vt, h, seed in flights:
        flight = fly(make_aircraft(aircraft, project.fleet), maneuvers.get(maneuver), vt, h, config, seed,
                     control_dt_s=project.demos.sample_dt_s)
        done += flight.assessment.completed
        if not flight.assessment.completed:
            failures.append(f"{maneuver} {vt:g}/{h:g} seed {seed}: {'; '.join(flight.assessment.reasons)}")
    return done, len(flights), failures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aircraft", default="source,target,jsbsim:T38,jsbsim:f15,jsbsim:A4,jsbsim:F4N")
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--seeds", default="5,11")
    args = parser.parse_args()
    project = load_params(args.params)
    seeds = tuple(int(s) for s in args.seeds.split(","))
    start = time.perf_counter()
    print("| aircraft | adapting | fixed gains |\n|---|---|---|")
    for aircraft in args.aircraft.split(","):
        adapted, n, failures = completions(project, aircraft, True, seeds)
        fixed, _, _ = completions(project, aircraft, False, seeds)
        print(f"| {aircraft} | {adapted}/{n} | {fixed}/{n} |")
        for line in failures:
            print(f"|   adapting, not completed: {line} | | |")
    print(f"\n{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
