"""[[assert]] checks and [[faults]] in a scenario: judged against closed forms (free fall in a
vacuum), reported with figure and margin, and a motor failure reported by the checks (exit 1),
never a traceback."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl.runner import run_scenario
from sitl.scenario import parse_scenario
from vehicle_models import ConfigError

ROOT = Path(__file__).resolve().parents[1]
G = 9.80665


def _run(table, tmp_path):
    sc = parse_scenario(table, tmp_path / "s.toml")
    return run_scenario(sc, tmp_path / "out")


def test_checks_of_a_free_fall_in_a_vacuum_are_its_closed_form(tmp_path):
    res = _run({"vehicle": "tailsitter", "duration_s": 3.0, "log_rate_hz": 50,
                "environment": {"air_density_kg_m3": 0.0},
                "initial": {"position_ned_m": [0.0, 0.0, -100.0]}, "controller": {"kind": "open_loop"},
                "assert": [{"kind": "altitude_band", "min_m": 70.0, "max_m": 120.0, "to_s": 2.0},
                           {"kind": "reach", "point_ned_m": [0.0, 0.0, -80.0], "radius_m": 0.5, "by_s": 3.0},
                           {"kind": "reach", "point_ned_m": [0.0, 0.0, -80.0], "radius_m": 0.5, "by_s": 1.0},
                           {"kind": "max_rate_deg_s", "limit": 1.0}]}, tmp_path)
    band, reach, early, rate = res.summary["checks"]
    assert band["ok"] and band["value"][0] == pytest.approx(100.0 - 0.5 * G * 4.0, abs=1e-3)   # reported to 1 mm
    assert band["margin"] == pytest.approx(100.0 - 0.5 * G * 4.0 - 70.0, abs=1e-3)
    assert reach["ok"] and not early["ok"]                   # 20 m down takes sqrt(40 / g) = 2.02 s
    assert early["value"] == pytest.approx(20.0 - 0.5 * G * 1.0, abs=1e-3)      # closest by 1 s: 4.9 m fallen
    assert rate["ok"] and rate["value"] == 0.0
    assert res.exit_code == 1 and "checks not met" in res.message and early["name"] in res.message


def test_a_motor_out_in_hover_is_reported_by_the_checks(tmp_path):
    table = {"vehicle": "tailsitter", "duration_s": 12.0,
             "initial": {"position_ned_m": [0.0, 0.0, -50.0]},
             "controller": {"kind": "builtin", "speed_m_s": 0.0, "altitude_m": 50.0},
             "faults": [{"t_s": 5.0, "unit": "motor", "instance": "motor_left", "type": "off"}],
             "assert": [{"kind": "altitude_band", "min_m": 45.0, "max_m": 55.0},
                        {"kind": "altitude_band", "min_m": 49.0, "max_m": 51.0, "to_s": 4.9}]}
    res = _run(table, tmp_path)
    whole, before = res.summary["checks"]
    assert before["ok"] and not whole["ok"] and whole["margin"] < -10.0
    assert res.exit_code == 1 and res.summary["faults"] == [{"t_s": 5.0, "fault": "motor motor_left off"}]


def test_a_degraded_motor_and_a_jammed_servo_reach_the_physics(tmp_path):
    table = {"vehicle": "tailsitter", "duration_s": 2.0, "log_rate_hz": 50,
             "initial": {"position_ned_m": [0.0, 0.0, -50.0]},
             "controller": {"kind": "open_loop", "commands": {"motor_left": 0.6, "motor_right": 0.6}},
             "faults": [{"t_s": 0.5, "unit": "motor", "instance": "motor_right", "type": "wrong",
                         "thrust_fraction": 0.25},
                        {"t_s": 0.5, "unit": "servo", "instance": "elevon_left", "type": "wrong", "position": 0.5}]}
    _run(table, tmp_path)
    import csv
    rows = list(csv.DictReader(open(tmp_path / "out" / "log.csv")))
    last = rows[-1]
    cols = [c for c in last if c.startswith("omega_") or c.startswith("motor_")]
    left = float(next(last[c] for c in last if "motor_left" in c and not c.startswith("cmd_")))
    right = float(next(last[c] for c in last if "motor_right" in c and not c.startswith("cmd_")))
    assert right / left == pytest.approx(0.5, rel=0.02), cols      # speed sqrt(1/4) of the healthy one
    elevon = float(next(last[c] for c in last if "elevon_left" in c and not c.startswith("cmd_")))
    assert elevon != 0.0 and float(last["cmd_elevon_left"]) == 0.0     # jammed, whatever was commanded


@pytest.mark.parametrize("bad,key", [
    ({"assert": [{"kind": "nope"}]}, "assert[0].kind"),
    ({"assert": [{"kind": "reach", "radius_m": 1.0, "by_s": 2.0}]}, "assert[0].point_ned_m"),
    ({"assert": [{"kind": "vtol_state", "state": "HOVER", "by_s": 2.0}]}, "assert[0].state"),
    ({"faults": [{"unit": "motor", "type": "off"}]}, "faults[0].instance"),
    ({"faults": [{"unit": "sensor_gps", "type": "off"}]}, "faults.unit"),     # an open loop reads no sensors
    ({"faults": [{"unit": "motor", "type": "stuck", "instance": "motor_left"}]}, "faults[0].type"),
])
def test_bad_checks_and_faults_are_named(bad, key):
    with pytest.raises(ConfigError) as e:
        parse_scenario(dict({"vehicle": "tailsitter", "controller": {"kind": "open_loop"}}, **bad), "x.toml")
    assert e.value.key == key


def test_a_fault_on_an_actuator_the_vehicle_lacks_is_exit_2(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('vehicle = "tailsitter"\n[controller]\nkind = "open_loop"\n'
                 '[[faults]]\nunit = "motor"\ninstance = "motor_3"\ntype = "off"\n')
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "run", str(f), "--out", str(tmp_path / "o")],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "faults[0].instance" in p.stderr and "motor_left" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize("euler_deg, bank_deg", [
    ((0.0, 90.0, 0.0), 0.0),          # a tailsitter on its tail: Euler's roll is undefined, its wing is level
    ((0.0, 90.0, 40.0), 0.0),         # ... facing any way
    ((20.0, 0.0, 0.0), 20.0),         # level flight: Euler's roll
    ((-20.0, 30.0, 70.0), math.degrees(math.asin(math.sin(math.radians(20)) * math.cos(math.radians(30))))),
])
def test_max_roll_is_the_wings_bank_defined_at_any_pitch(euler_deg, bank_deg):
    from sitl.ci.checks import CheckMonitor, parse_checks
    from sitl.runner import BASE_COLUMNS
    from vehicle_models.frames import euler_to_quat
    q = euler_to_quat(*np.radians(euler_deg))
    row = [0.0] * len(BASE_COLUMNS)
    c = {n: i for i, n in enumerate(BASE_COLUMNS)}
    row[c["qw"]:c["qz"] + 1] = list(q)
    row[c["roll_deg"]] = 180.0          # what ZYX Euler angles may give at 90 deg of pitch
    checks = CheckMonitor(parse_checks([{"kind": "max_roll_deg", "limit": 10.0}], "x.toml"), BASE_COLUMNS, "x.toml")
    checks.update(row)
    (r,) = checks.results()
    assert r["value"] == pytest.approx(abs(bank_deg), abs=1e-3)
    assert r["ok"] == (abs(bank_deg) <= 10.0)
