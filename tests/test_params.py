"""Parameters and params.yaml: typed, validated as a whole, one clear error naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pilotcore.aircraft.params import AircraftParams
from pilotcore.errors import ConfigError
from pilotcore.stages.project import load_params, source_params

pytestmark = pytest.mark.unit


def test_content_hash_is_stable_and_sensitive() -> None:
    # A literal: the hash must not change between processes, Python versions or field reordering.
    assert AircraftParams().content_hash() == "a3e8c400f27446aa"
    assert AircraftParams(weight_lbf=24_000.0).content_hash() != AircraftParams().content_hash()
    assert AircraftParams().replace(xcg_cbar=0.3) == AircraftParams(xcg_cbar=0.3)


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ({"wieght_lbf": 21_000}, "aircraft.source.wieght_lbf: unknown key (did you mean 'weight_lbf'?)"),
        ({"jy_slugft2": -5.0}, "aircraft.source.jy_slugft2: must be > 0"),
        ({"xcg_cbar": 1.3}, "aircraft.source.xcg_cbar: must lie on the chord"),
        ({"weight_lbf": "heavy"}, "aircraft.source.weight_lbf: expected a number, got str"),
        ({"weight_lbf": True}, "aircraft.source.weight_lbf: expected a number, got bool"),
        ({"jxz_slugft2": 30_000.0}, "aircraft.source.jxz_slugft2: inertia tensor not positive definite"),
        ({"thrust_scale": float("nan")}, "aircraft.source.thrust_scale: must be finite"),
    ],
)
def test_bad_aircraft_parameters_name_the_key(mapping: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        AircraftParams.from_mapping(mapping)
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)


def _write(tmp_path: Path, payload: object) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(payload))
    return path


def test_project_params_yaml_is_valid(repo_root: Path) -> None:
    project = load_params(repo_root / "params.yaml")
    assert source_params(project) == AircraftParams()  # the file spells out the book's F-16
    assert project.sim.dt_s == 0.01
    assert len(project.sweep.grid.points()) == len(project.sweep.grid.vt_fps) * len(project.sweep.grid.h_ft)


def test_paper_profile_is_valid_and_is_the_papers_grid_and_model(repo_root: Path) -> None:
    from pilotcore.learn.policy import PolicyArchitecture

    project = load_params(repo_root / "params.yaml", overlay=repo_root / "params-paper.yaml")
    assert len(project.sweep.grid.points()) == 56  # 7 airspeeds x 8 altitudes, as the paper's Step 0
    assert project.bc.architecture == PolicyArchitecture()  # the paper-sized composite autoencoder
    assert project.adapt.env.c_rl == 0.1 and project.tl.epochs == 2000 and project.tl.learning_rate == 5e-5


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        ({"sweeep": {}}, "unknown key (did you mean 'sweep'?)"),
        ({"sim": {"dt_s": "fast"}}, "sim.dt_s: expected a number, got str"),
        ({"sim": {"dt_s": 1.0}}, "sim.dt_s: must be in (0, 0.05] s"),
        ({"sweep": {"grid": {"vt_fps": [800.0, 700.0]}}}, "sweep.grid.vt_fps: grid values must be increasing"),
        ({"sweep": {"grid": {"h_ft": [15000.0, 15000.0]}}}, "sweep.grid.h_ft: duplicate grid values"),
        ({"sweep": {"grid": {"vt_fps": [50.0]}}}, "sweep.grid.vt_fps[0]: 50.0 is outside [100, 2000]"),
        ({"sweep": {"grid": {"vt_fps": []}}}, "sweep.grid.vt_fps: expected a non-empty list"),
        ({"aircraft": {"sorce": {}}}, "aircraft.sorce: unknown key (did you mean 'source'?)"),
        ({"aircraft": {"source": {"span_ft": 0}}}, "aircraft.source.span_ft: must be > 0"),
        ({"bench": {"batch_sizes": [1, 0]}}, "bench.batch_sizes[1]: must be >= 1"),
        ({"bench": {"batch_sizes": [1.5]}}, "bench.batch_sizes[0]: expected an integer"),
    ],
)
def test_bad_params_yaml_is_one_clear_error(tmp_path: Path, payload: object, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_params(_write(tmp_path, payload))
    assert message in str(info.value)


def test_params_yaml_that_is_not_yaml(tmp_path: Path) -> None:
    path = tmp_path / "params.yaml"
    path.write_text("sim: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_params(path)
