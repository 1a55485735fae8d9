"""Bad input to the learning stages: one line naming what and where, exit status 2, nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from flows.cli import app
from pilotcore.errors import ConfigError
from pilotcore.stages.project import load_params

pytestmark = pytest.mark.unit

runner = CliRunner()


def _refused(args: list[str], expected: str) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert expected in result.stderr and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1


def test_tl_without_source_policies_is_refused(tmp_path: Path) -> None:
    _refused(["tl", "--source-models", str(tmp_path / "none"), "--metrics", str(tmp_path / "tl.json"),
              "--models", str(tmp_path / "models")], "no split_s policy in")
    assert not (tmp_path / "tl.json").exists() and not (tmp_path / "models").exists()


def test_adapt_without_tl_policies_is_refused(tmp_path: Path) -> None:
    _refused(["adapt", "--tl-models", str(tmp_path / "none"), "--metrics", str(tmp_path / "adapt.json")],
             "run the tl stage first")
    assert not (tmp_path / "adapt.json").exists()


def test_unknown_dagger_method_is_refused(tmp_path: Path) -> None:
    _refused(["cdagger", "--method", "dager", "--metrics", str(tmp_path / "m.json")], "--method: unknown 'dager'")
    assert not (tmp_path / "m.json").exists()


def test_change_sweep_and_bench_adapt_refuse_bad_options_in_one_line(tmp_path: Path) -> None:
    _refused(["change-sweep", "--sizes", "0,half"], "--sizes: expected comma-separated numbers")
    _refused(["change-sweep", "--sizes", "0,3"], "--sizes: every size must be in [0, 2]")
    _refused(["change-sweep", "--tl-models", str(tmp_path / "none")], "no split_s policy in")
    _refused(["bench", "adapt", "--timesteps", "0"], "--timesteps: must be >= 1")
    _refused(["bench", "adapt", "--maneuver", "loop"], "loop")


def test_airframes_refuses_a_bad_tl_setting_in_one_line() -> None:
    _refused(["airframes", "--aircraft", "target", "--tl", "stopon"], "--tl: expected NAME=VALUE, got 'stopon'")
    _refused(["airframes", "--aircraft", "target", "--tl", "stop_on=flite"],
             "tl.stop_on: expected one of tail, flight, got 'flite'")
    _refused(["airframes", "--aircraft", "target", "--tl", "stop_onn=flight"], "did you mean 'stop_on'")


def test_report_refuses_a_missing_metrics_folder(tmp_path: Path) -> None:
    _refused(["report", "--metrics", str(tmp_path / "nothing")], "is not a folder")


@pytest.mark.parametrize(("section", "change", "message"), [
    ("adapt", {"env": {"c_rl": 0.0}}, "adapt.env.c_rl: must be in (0, 1]"),
    ("adapt", {"timestep": 10}, "did you mean 'timesteps'"),
    ("adapt", {"aircraft": "updated"}, "adapt.aircraft: expected target or updated_target"),
    ("adapt", {"eval_every": 1001}, "adapt.eval_every: must be a multiple of n_envs"),
    ("adapt", {"change_sweep": [0.0, 3.0]}, "adapt.change_sweep: sizes must be in [0, 2]"),
    ("adapt", {"updates_per_step": 0.0}, "adapt.updates_per_step: must be in (0, 16]"),
    ("adapt", {"maneuver_timesteps": {"chandelle": -1}}, "adapt.maneuver_timesteps.chandelle: must be >= 0"),
    ("adapt", {"maneuver_timesteps": {"loop": 1000}}, "adapt.maneuver_timesteps.loop: unknown key"),
    ("tl", {"stop_on": "loss"}, "tl.stop_on: expected one of tail, flight"),
    ("tl", {"adapter": "both"}, "tl.adapter: expected one of none, output, tied"),
    ("aircraft", {"updated_target": {"aileron_authority": 0.0}},
     "aircraft.updated_target.aileron_authority: must be in [0.1, 2]"),
    ("aircraft", {"updated_target": {"cg_aft_in": 40.0}}, "aircraft.updated_target.cg_aft_in: must be within +-24"),
    ("tl", {"epochs": 0}, "tl.epochs: must be >= 1"),
    ("tl", {"weight_sweep": [0.1, 2.0]}, "tl.weight_sweep: fractions must be in [0, 1]"),
    ("evaluate", {"envelope_vt_fps": [900.0, 600.0]}, "evaluate.envelope_vt_fps: expected [low, high]"),
    ("evaluate", {"off_grid_trims": -1}, "evaluate.off_grid_trims: must be in [0, 256]"),
    ("cdagger", {"dagger_beta": 1.5}, "cdagger.dagger_beta: must be in (0, 1)"),
])
def test_learning_params_are_checked(repo_root: Path, tmp_path: Path, section: str, change: dict,  # type: ignore[type-arg]
                                     message: str) -> None:
    raw = yaml.safe_load((repo_root / "params.yaml").read_text())
    for key, value in change.items():
        raw[section][key] = {**raw[section][key], **value} if isinstance(value, dict) else value
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError) as error:
        load_params(tmp_path / "params.yaml")
    assert message in str(error.value)


@pytest.mark.parametrize("stage", ["trim-grid", "references", "sweep", "bc", "cdagger", "tl", "adapt"])
def test_a_params_typo_stops_every_stage_before_it_runs(repo_root: Path, tmp_path: Path, stage: str,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole params.yaml is checked first, whatever section the stage reads: a typo in ``bc`` stops
    ``trim-grid`` too, in one line with a did-you-mean, before any flow, server or output."""
    raw = yaml.safe_load((repo_root / "params.yaml").read_text())
    raw["bc"]["learning_rte"] = raw["bc"].pop("learning_rate")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    monkeypatch.chdir(tmp_path)  # the stages' default outputs (data/, models/, metrics/) would land here
    before = set(tmp_path.rglob("*"))
    _refused([stage, "--params", str(tmp_path / "params.yaml")],
             "bc.learning_rte: unknown key (did you mean 'learning_rate'?)")
    assert set(tmp_path.rglob("*")) == before


def test_a_one_trim_grid_is_refused_by_behaviour_cloning_in_one_line(tmp_path: Path, repo_root: Path) -> None:
    """One rollout cannot be split into training and validation: one line naming sweep.grid, no traceback."""
    import numpy as np

    from pilotcore.data.demos import demo_table
    from pilotcore.data.io import write_parquet
    from pilotcore.learn import bc

    lake = tmp_path / "lake" / "maneuver=split_s" / "vt=750" / "h=15000"
    table = np.zeros((60, 22))
    columns = demo_table(table[:, :18], "split_s-vt750-h15000")
    write_parquet(columns, lake / "part-0.parquet", {"maneuver": "split_s"})
    with pytest.raises(ConfigError, match=r"sweep\.grid: 1 completed split_s rollout\(s\) in .*needs at least 2"):
        bc.train_policy(tmp_path / "lake", "split_s", bc.BCConfig())
