"""The whole pipeline with an FMU as the target: ``params-fmu.yaml`` on a tiny budget, through ``dvc repro``.

The fmu stage builds the F-16 FMU from the repository's C source; the demonstrations of ``datasets/demos-fmu``
were flown on it; transfer learning fine-tunes on one of them and residual TD3 trains on the FMU's updated
design, both flying the FMU through fmpy only.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
import yaml
from conftest import BIN, TINY_PROFILE, project_copy, run_cmd

from pilotcore.stages.project import overlaid


@pytest.mark.system
@pytest.mark.slow
def test_the_pipeline_runs_with_an_fmu_target(prefect_harness, repo_root: Path,  # type: ignore[no-untyped-def]
                                              tmp_path: Path) -> None:
    from prefect.settings import PREFECT_API_URL

    project = project_copy(repo_root, tmp_path)
    raw = yaml.safe_load((project / "params.yaml").read_text())
    raw = overlaid(overlaid(raw, TINY_PROFILE), yaml.safe_load((project / "params-fmu.yaml").read_text()))
    (project / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "PILOT_WORKERS": "1",
           "PREFECT_API_URL": str(PREFECT_API_URL.value())}
    run_cmd([str(BIN / "dvc"), "pull", "-q", "datasets.dvc"], project)
    done = subprocess.run([str(BIN / "dvc"), "repro"], cwd=project, env=env, capture_output=True, text=True,
                          timeout=1200)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    equivalence = json.loads((project / "metrics/fmu.json").read_text())
    assert equivalence["max_trim_difference"] < 1e-6 and equivalence["max_rate_difference_rps"] < 1e-8
    tl = json.loads((project / "metrics/tl.json").read_text())["split_s"]["tl"]
    assert tl["aircraft"] == "target" and tl["pqr_mse"] >= 0.0
    card = json.loads((project / "models/tl/split_s/card.json").read_text())
    assert "demos-fmu" in json.dumps(card)
    adapt = json.loads((project / "metrics/adapt.json").read_text())["split_s"]
    assert adapt["tl_td3"]["pqr_mse"] >= 0.0 and adapt["deviation"] > 0.1
    assert (project / "recordings/adapt.rrd").stat().st_size > 0
