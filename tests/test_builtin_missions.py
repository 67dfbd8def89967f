"""Scenario-level checks of the built-in controller: the shipped missions parse, fly through the
runner, log the scheduler and meet their criteria; a missed criterion is exit code 1."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from sitl.cli import main
from sitl.scenario import load_scenario

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def test_tailsitter_mission_through_the_runner(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", str(MISSIONS / "tailsitter_hover_forward_hover.toml"), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["ok"] and s["altitude_lost_m"] <= 5.0 and s["criteria_failed"] == []
    assert s["final"]["airspeed_m_s"] < 0.5 and abs(s["final"]["pitch_deg"] - 90.0) < 2.0
    assert s["horizontal_distance_m"] > 300.0                    # it did fly forward
    header = (out / "log.csv").read_text().splitlines()[0].split(",")
    assert "ref_speed_m_s" in header
    assert (out / "corridor.csv").read_text().startswith("speed_m_s,pitch_deg,")
    assert "altitude lost" in capsys.readouterr().out


def test_tiltwing_mission_parses_with_paper_criteria():
    sc = load_scenario(MISSIONS / "tiltwing_transition_0_30.toml")
    assert sc.controller_kind == "builtin" and sc.builtin.speed_m_s == ((0.0, 0.0), (5.0, 30.0))
    assert sc.criteria.paper_tolerance == 0.30 and sc.criteria.max_altitude_error_m == 3.0


def test_missed_criterion_is_exit_1_with_summary(tmp_path, capsys):
    text = (MISSIONS / "tailsitter_hover_forward_hover.toml").read_text()
    assert "max_altitude_error_m = 10.0" in text
    text = text.replace("max_altitude_error_m = 10.0", "max_altitude_error_m = 0.01").replace(
        "duration_s = 100.0", "duration_s = 25.0")
    sc = tmp_path / "strict.toml"
    sc.write_text(text)
    out = tmp_path / "o"
    assert main(["run", str(sc), "--out", str(out)]) == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["ok"] is False and s["exit_code"] == 1 and "max_altitude_error_m" in s["message"]
    assert "criterion not met" in capsys.readouterr().out


@pytest.mark.parametrize("edit, key", [
    (('speed_m_s = [[0.0, 0.0], [5.0, 0.0]', 'speed_m_s = [[5.0, 0.0], [1.0, 0.0]'), "controller.speed_m_s"),
    (("heading_deg = 0.0", 'heading_deg = "north"'), "controller.heading_deg"),
    (("heading_deg = 0.0", "heading_deg = 0.0\ncontrol_rate_hz = 300"), "controller.control_rate_hz"),
    (("max_altitude_lost_m = 5.0", "max_altitude_lots_m = 5.0"), "criteria.max_altitude_lots_m"),
])
def test_bad_builtin_keys_exit_2(tmp_path, capsys, edit, key):
    text = (MISSIONS / "tailsitter_hover_forward_hover.toml").read_text()
    assert edit[0] in text
    sc = tmp_path / "bad.toml"
    sc.write_text(text.replace(*edit))
    assert main(["run", str(sc), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert key in err and "Traceback" not in err


@pytest.mark.parametrize("kind", ["open_loop", "external"])
def test_criteria_without_the_builtin_controller_exit_2(tmp_path, capsys, kind):
    """Criteria measure the built-in controller's tracking of its setpoints: with another kind
    they are refused, not silently ignored (a run would pass that nothing checked)."""
    sc = tmp_path / "crit.toml"
    sc.write_text(f'[controller]\nkind = "{kind}"\n\n[criteria]\nmax_altitude_error_m = 2.0\n')
    assert main(["run", str(sc), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "criteria.max_altitude_error_m" in err and kind in err and "Traceback" not in err
