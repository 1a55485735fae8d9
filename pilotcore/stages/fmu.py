"""Stage ``fmu``: the Stevens & Lewis F-16 as an FMI 2.0 co-simulation FMU, built from the repository's C source
with this machine's compiler, and checked against the source model it implements.

:func:`run` builds the FMU (and its mapping file) in a scratch folder and flies it through the FMU backend
against the source F-16 (:mod:`pilotcore.evaluate.equivalence`: the trims at three points, each surface's
doublet); :func:`write` puts the FMU and its mapping at the output path atomically, with the equivalence numbers
as the stage's metrics and the table as its report. A profile whose target is ``fmu:build/fmu/f16.fmu``
(``params-fmu.yaml``) flies it; the tl and adapt stages depend on it, so a changed FMU retrains them.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pilotcore.aircraft.fmu_backend import FmuParams, mapping_path
from pilotcore.aircraft.fmu_build import SOURCE_DIR, build_f16_fmu
from pilotcore.data.io import atomic_path, write_json
from pilotcore.evaluate import equivalence
from pilotcore.stages.project import ProjectParams, source_params

MAPPING_NAME = "f16.mapping.yaml"
"""The mapping file in the source folder, copied beside the FMU as ``<fmu without .fmu>.mapping.yaml``."""
CHECK_POINTS = ((600.0, 10000.0), (750.0, 15000.0), (900.0, 20000.0))
"""The trims the equivalence compares: two corners of the envelope and the demo trim between them."""


def build(out: Path, source: Path = SOURCE_DIR) -> Path:
    """The F-16 FMU at ``out`` and its mapping beside it, each written atomically; returns ``out``."""
    build_f16_fmu(out, source_dir=source)
    with atomic_path(mapping_path(out)) as tmp:
        shutil.copyfile(source / MAPPING_NAME, tmp)
    return out


@dataclass(frozen=True)
class FmuInputs:
    """What the stage reads besides params.yaml."""

    source: Path = SOURCE_DIR
    """The source FMU: ``modelDescription.xml``, ``sources/`` and the mapping file (``infra/fmu/f16``)."""


@dataclass(frozen=True)
class FmuOutputs:
    """What the stage writes."""

    fmu: Path
    """The compiled FMU (``build/fmu/f16.fmu``); its mapping goes beside it."""
    metrics: Path
    """The equivalence numbers (``metrics/fmu.json``)."""
    report: Path
    """The equivalence table (``reports/fmu.md``)."""


@dataclass(frozen=True)
class FmuBuildResult:
    """The built FMU, its mapping and how closely it flies as the source F-16."""

    fmu: bytes
    """The FMU archive."""
    mapping: bytes
    """Its mapping file."""
    equivalence: dict[str, Any]
    """:func:`pilotcore.evaluate.equivalence.compare` of the FMU against the source."""

    def metrics(self) -> dict[str, Any]:
        """``metrics/fmu.json``: the FMU's SHA-256, the largest trim and rate differences, every row."""
        found = self.equivalence
        return {"sha256": hashlib.sha256(self.fmu).hexdigest(), "bytes": len(self.fmu),
                "max_trim_difference": found["max_trim_difference"],
                "max_rate_difference_rps": found["max_rate_difference_rps"],
                "trims": found["trims"], "doublets": found["doublets"], "probe": found["probe"]}


def run(project: ProjectParams, inputs: FmuInputs = FmuInputs()) -> FmuBuildResult:
    """Build the FMU in a scratch folder and compare it with the source aircraft of ``project``."""
    with tempfile.TemporaryDirectory(prefix="pilotcore-fmu-stage-") as tmp:
        fmu = build(Path(tmp) / "f16.fmu", inputs.source)
        found = equivalence.compare(FmuParams.from_mapping({"model": f"fmu:{fmu}"}, "stage fmu"),
                                    source_params(project), CHECK_POINTS)
        return FmuBuildResult(fmu.read_bytes(), mapping_path(fmu).read_bytes(), found)


def write(project: ProjectParams, result: FmuBuildResult, outputs: FmuOutputs) -> dict[str, Any]:
    """The FMU, its mapping, the metrics and the report, each atomically; returns the metrics."""
    with atomic_path(outputs.fmu) as tmp:
        tmp.write_bytes(result.fmu)
    with atomic_path(mapping_path(outputs.fmu)) as tmp:
        tmp.write_bytes(result.mapping)
    metrics = result.metrics()
    write_json(metrics, outputs.metrics)
    with atomic_path(outputs.report) as tmp:  # named as written, not as built (in a scratch folder)
        tmp.write_text(equivalence.markdown({**result.equivalence, "fmu": str(outputs.fmu)}, "pilot fmu build"))
    return metrics
