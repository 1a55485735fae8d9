"""``pilot view``: layouts built from the entity paths in the recordings (every filter names real data), one
application id per stage, picking and comparing rollouts, layouts in the cache folder, Rerun analytics off, the
web viewer on loopback, bad paths refused in one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
from typer.testing import CliRunner

from flows import view
from flows.cli import app
from pilotcore.data.schema import N_OBSERVATION_COLUMNS, ObsIndex
from pilotcore.record import (
    application_id,
    entity_name,
    read_application_id,
    read_entity_rows,
    write_curves,
    write_recording,
)
from pilotcore.record.canonical import xxh32

pytestmark = pytest.mark.unit


def flight(n: int = 200, gain: float = 1.0) -> np.ndarray:
    """A climbing turn with sinusoidal body rates tracked at 90 % of the reference, lambda 1 after 5 s."""
    table = np.zeros((n, N_OBSERVATION_COLUMNS + 4))
    t = np.arange(n) * 0.05
    table[:, ObsIndex.T_S] = t
    table[:, ObsIndex.PN_FT], table[:, ObsIndex.PE_FT] = 3000 * np.sin(t / 10), 3000 * (1 - np.cos(t / 10))
    table[:, ObsIndex.H_FT], table[:, ObsIndex.PSI_RAD] = 15000 + 50 * t, t / 10
    table[:, ObsIndex.P_RPS] = 0.3 * gain * np.sin(t)
    table[:, ObsIndex.Q_RPS], table[:, ObsIndex.R_RPS] = 0.2 * np.cos(t / 2), 0.1 * np.sin(t / 3)
    table[:, N_OBSERVATION_COLUMNS:N_OBSERVATION_COLUMNS + 3] = 0.9 * table[:, ObsIndex.P_RPS:ObsIndex.P_RPS + 3]
    table[:, ObsIndex.ELEVATOR_DEG] = -3 + np.sin(t)
    table[:, N_OBSERVATION_COLUMNS + 3] = t > 5
    return table


def stage_files(root: Path) -> dict[str, Path]:
    """Two C-DAgger iterations (same trims), the adapt stage's training curves."""
    files = {}
    for k in (1, 2):
        files[f"it{k}"] = write_recording(
            root / "cdagger" / "chandelle" / f"iter_{k}.rrd", "cdagger",
            [("chandelle-vt750-h15000", flight(gain=k), f"iteration {k}"),
             ("chandelle-vt600-h10000", flight(gain=0.5), "other trim")], name=f"cdagger chandelle iteration {k}")
    files["curves"] = write_curves(root / "adapt_training.rrd", "adapt",
                                   {"chandelle/tl_td3/episode_reward": ([1, 2, 3], [1.0, 2.0, 1.5]),
                                    "chandelle/tl_td3/q0": ([1, 2, 3], [0.1, 0.2, 0.3])}, timeline="step")
    return files


def test_every_file_of_a_stage_has_the_stage_application_id(tmp_path: Path) -> None:
    import rerun.chunk as rc

    files = stage_files(tmp_path)
    assert read_application_id(files["it1"]) == read_application_id(files["it2"]) == application_id("cdagger")
    assert read_application_id(files["curves"]) == application_id("adapt")
    ids = {rc.RrdReader(str(files[k])).recordings()[0].recording_id for k in ("it1", "it2")}
    assert len(ids) == 2, "each iteration is its own recording of the one application"


def test_layout_filters_name_real_entity_paths_for_every_rollout(tmp_path: Path) -> None:
    files = stage_files(tmp_path)
    groups = view.read_contents([files["it1"], files["it2"], files["curves"]])
    cdagger = groups[application_id("cdagger")]
    assert cdagger.rollouts == ["/rollouts/chandelle-vt600-h10000", "/rollouts/chandelle-vt750-h15000"]
    for group in groups.values():
        layout = view.blueprint(group)
        assert view.layout_problems(layout, group.entity_paths) == []
        shown = {e for v in view.views(layout) for e in ([v.contents] if isinstance(v.contents, str)
                                                          else list(v.contents or []))}
        for root in group.rollouts:
            assert {f"+ {root}/path", f"+ {root}/pqr/**", f"+ {root}/controls/**", f"+ {root}/lambda"} <= shown
    training = {v.name: list(v.contents) for v in view.views(view.blueprint(groups[application_id("adapt")]))}
    assert training == {"episode reward": ["+ /training/chandelle/tl_td3/episode_reward"],
                        "q0": ["+ /training/chandelle/tl_td3/q0"]}


def test_the_layout_check_flags_filters_that_show_nothing() -> None:
    """The filter style Rerun parses but matches to nothing, and a path that is not in the recordings."""
    broken = rrb.Blueprint(rrb.Vertical(rrb.TimeSeriesView(name="pqr", contents=["+ /rollouts/**/pqr/**"]),
                                        rrb.TimeSeriesView(name="typo", contents=["+ /rollout/a/pqr/**"])))
    problems = view.layout_problems(broken, ["/rollouts/a/pqr/p"])
    assert len(problems) == 2 and "wildcard before the end" in problems[0] and "names no entity" in problems[1]


def test_a_layout_that_would_show_an_empty_view_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    files = stage_files(tmp_path)

    def broken(rrb, name, roots, with_lambda):  # type: ignore[no-untyped-def]
        return rrb.Vertical(rrb.TimeSeriesView(name="P/Q/R", contents=["+ /rollouts/**/pqr/**"]), name=name)

    monkeypatch.setattr(view, "rollout_panel", broken)
    result = CliRunner().invoke(app, ["view", str(files["it1"]), "--blueprint-out", str(tmp_path / "x.rbl")])
    assert result.exit_code == 2 and "'+ /rollouts/**/pqr/**' has a wildcard before the end" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "x.rbl").exists()


def test_two_picked_rollouts_from_two_iterations_are_copied_into_one_comparison(tmp_path: Path) -> None:
    from pilotcore.record import read_entity_rows

    files = stage_files(tmp_path)
    plan = view.plan([files["it1"], files["it2"]], ["chandelle-vt750-h15000"], tmp_path / "cache")
    assert len(plan.recordings) == 1 and plan.recordings[0].parent == tmp_path / "cache"
    rows = read_entity_rows(plan.recordings[0])
    for label in ("iter_1-chandelle-vt750-h15000", "iter_2-chandelle-vt750-h15000"):
        assert rows[f"/rollouts/{label}/pqr/p"] == 200 + 2  # the samples, the series style, its new colour
        assert rows[f"/rollouts/{label}/aircraft"] == 200
    assert read_application_id(plan.recordings[0]) == application_id("compare")
    names = [v.name for v in view.views(view.blueprint(view.read_contents(plan.recordings)["pilotcore-compare"]))]
    assert names[:4] == ["3D paths", "p (rad/s)", "q (rad/s)", "r (rad/s)"]


def test_compared_files_of_the_same_name_get_distinct_labels(tmp_path: Path) -> None:
    one = write_recording(tmp_path / "cdagger" / "chandelle" / "iter_2.rrd", "cdagger", [("r", flight(), "x")])
    two = write_recording(tmp_path / "dagger" / "chandelle" / "iter_2.rrd", "dagger", [("r", flight(), "y")])
    assert view.labels([(one, "/rollouts/r"), (two, "/rollouts/r")]) == ["cdagger-chandelle-iter_2-r",
                                                                       "dagger-chandelle-iter_2-r"]


def test_a_file_that_is_not_a_recording_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "bad.rrd").write_bytes(b"not a recording")
    result = CliRunner().invoke(app, ["view", str(tmp_path / "bad.rrd"), "--blueprint-out", str(tmp_path / "l.rbl")])
    assert result.exit_code == 2 and "not a readable Rerun recording" in result.output
    assert "Traceback" not in result.output


def test_one_picked_rollout_lays_out_that_rollout_only(tmp_path: Path) -> None:
    files = stage_files(tmp_path)
    groups = view.read_contents([files["it1"]])
    layout = view.blueprint(groups[application_id("cdagger")], ["/rollouts/chandelle-vt600-h10000"])
    filters = {e for v in view.views(layout) for e in list(v.contents or [])}
    assert filters and all("vt600-h10000" in e for e in filters if e.startswith("+ /rollouts"))


def test_a_glob_picks_and_an_unknown_rollout_is_one_line(tmp_path: Path) -> None:
    files = stage_files(tmp_path)
    groups = view.read_contents([files["it1"]])
    assert len(view.select(groups, ["chandelle-vt*"])) == 2
    result = CliRunner().invoke(app, ["view", str(files["it1"]), "--rollout", "split_s-*",
                                      "--blueprint-out", str(tmp_path / "x.rbl")])
    assert result.exit_code == 2 and "matches no rollout (these files hold: chandelle-vt600-h10000" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "x.rbl").exists()


def test_blueprint_is_saved_once_per_application(tmp_path: Path) -> None:
    import rerun.chunk as rc

    stage_files(tmp_path / "rec")
    result = CliRunner().invoke(app, ["view", str(tmp_path / "rec"), "--blueprint-out", str(tmp_path / "l.rbl")])
    assert result.exit_code == 0, result.output
    for app_id in ("pilotcore-adapt", "pilotcore-cdagger"):
        entries = rc.RrdReader(str(tmp_path / f"l.{app_id}.rbl")).blueprints()
        assert entries and entries[0].application_id == app_id


def test_layouts_go_to_the_cache_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    files = stage_files(tmp_path / "rec")
    plan = view.plan([files["it1"]], [], view.cache_folder())
    assert plan.layouts == [tmp_path / "cache" / "pilotcore" / "view" / "pilotcore-cdagger.rbl"]
    assert sorted(p.name for p in (tmp_path / "rec" / "cdagger" / "chandelle").iterdir()) == ["iter_1.rrd",
                                                                                           "iter_2.rrd"]


def test_entity_names_are_single_plain_segments() -> None:
    assert entity_name("tl@700/16000") == "tl_at_700_16000"
    assert entity_name("tl_weight+10%") == "tl_weight_p10pct"
    assert entity_name("chandelle-vt750-h15000") == "chandelle-vt750-h15000"


def _rerun_first_run_output(config_home: Path, tmp_path: Path) -> str:
    recording = write_recording(tmp_path / "r.rrd", "test", [("r1", flight(20), "x")])
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path / "home"), "XDG_CONFIG_HOME": str(config_home)}
    done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "stats", str(recording)], env=env,
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    return done.stdout + done.stderr


def test_rerun_from_the_project_prints_no_analytics_notice(tmp_path: Path) -> None:
    """A new user (no Rerun config): after the install step's switch, the real ``rerun`` prints no notice and
    keeps analytics off; without it, the same command greets with the notice (so the check can fail)."""
    assert "Welcome to Rerun" in _rerun_first_run_output(tmp_path / "bare", tmp_path)
    assert "analytics off" in view.rerun_analytics_off(tmp_path / "config")
    assert "Welcome to Rerun" not in _rerun_first_run_output(tmp_path / "config", tmp_path)
    settings = json.loads((tmp_path / "config" / "rerun" / "analytics.json").read_text())
    assert settings["analytics_enabled"] is False
    assert "left as chosen" in view.rerun_analytics_off(tmp_path / "config")


def test_the_viewer_pilot_view_starts_has_analytics_off(tmp_path: Path) -> None:
    env = view.viewer_environment(tmp_path / "cache")
    settings = Path(env["XDG_CONFIG_HOME"]) / "rerun" / "analytics.json"
    assert json.loads(settings.read_text())["analytics_enabled"] is False
    assert "Welcome to Rerun" not in _rerun_first_run_output(Path(env["XDG_CONFIG_HOME"]), tmp_path)


def test_web_viewer_binds_to_loopback(tmp_path: Path) -> None:
    line = view.command([tmp_path / "a.rrd"], [tmp_path / "b.rbl"], web=True, port=9091)
    assert line[:3] == [sys.executable, "-m", "rerun"]
    assert line[line.index("--bind") + 1] == "127.0.0.1" and "--web-viewer" in line
    assert line[line.index("--port") + 1] == "9092" and "127.0.0.1%3A9092" in view.web_url(9091)


def test_missing_recording_is_one_line_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["view", str(tmp_path / "nope.rrd")])
    assert result.exit_code == 2 and "not a .rrd file or a folder" in result.output
    assert "Traceback" not in result.output


_WRITE = """
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_view import flight
from pilotcore.record import write_curves, write_recording
out = Path(sys.argv[1])
rollouts = [(f"split_s/r{{i}}", flight(gain=1 + i / 10), f"trim {{i}}") for i in range(6)]
write_recording(out / "sweep.rrd", "sweep", rollouts)
write_curves(out / "curves.rrd", "adapt", {{"chandelle/tl_td3/return": ([1, 2, 3], [0.5, 0.7, 0.9])}})
"""


def test_the_same_rollouts_give_the_same_recording_bytes_in_two_processes(tmp_path: Path) -> None:
    """Recordings are DVC outputs: two processes logging the same rollouts write the same bytes (no wall-clock
    time, random ids or hash-map order in the file), and the file reads back whole."""
    script = _WRITE.format(tests=str(Path(__file__).parent))
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        subprocess.run([sys.executable, "-c", script, str(tmp_path / name)], check=True, capture_output=True)
    for file in ("sweep.rrd", "curves.rrd"):
        assert (tmp_path / "a" / file).read_bytes() == (tmp_path / "b" / file).read_bytes(), file
    rows = read_entity_rows(tmp_path / "a" / "sweep.rrd")
    assert rows["/rollouts/split_s/r5/pqr/p"] == 1 + 200 and rows["/rollouts/split_s/r0/info"] == 1  # style + samples
    assert read_application_id(tmp_path / "a" / "sweep.rrd") == "pilotcore-sweep"
    assert read_entity_rows(tmp_path / "a" / "curves.rrd")["/training/chandelle/tl_td3/return"] == 1 + 3


def test_the_footer_checksum_is_xxhash32() -> None:
    """The checksum Rerun verifies after the footer, against the specification's published test values."""
    assert xxh32(b"", 0) == 0x02CC5D05
    assert xxh32(b"a", 0) == 0x550D7456
    assert xxh32(b"Nobody inspects the spammish repetition", 0) == 0xE2293B2F
