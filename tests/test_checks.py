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


def _judge(specs, rows):
    """The checks ``specs`` judged on log rows given as {column: value} (the rest 0), in order."""
    from sitl.ci.checks import CheckMonitor, parse_checks
    from sitl.runner import BASE_COLUMNS
    cols = BASE_COLUMNS + ["ap_vtol_state"]
    mon = CheckMonitor(parse_checks(specs, "x.toml"), cols, "x.toml")
    for r in rows:
        row = [0.0] * len(cols)
        row[cols.index("qw")] = 1.0
        for k, v in r.items():
            row[cols.index(k)] = v
        mon.update(row)
    return mon.results()


def _descent(t_end, vd_end, h_end, n_end=0.0):
    """Down from 20 m to the ground (h = 0) by t = 10 s, then rows to ``t_end`` ending at
    ``h_end`` with vertical speed ``vd_end`` (NED: > 0 down) at ``n_end`` north."""
    rows = [{"t_s": 0.5 * k, "down_m": -20.0 + k, "vd_m_s": 2.0} for k in range(21)]
    rows += [{"t_s": 10.0 + 0.5 * k, "down_m": 0.0} for k in range(1, 2 * int(t_end - 10.0))]
    rows.append({"t_s": t_end, "down_m": -h_end, "vd_m_s": vd_end, "north_m": n_end})
    return rows


@pytest.mark.parametrize("vd_end, h_end, n_end, ok", [
    (0.0, 0.0, 1.0, True),          # at rest on the ground, 1 m from the point
    (0.2, 0.1, 0.0, True),          # settling on its gear
    (-2.0, 0.0, 0.0, False),        # climbing away from the ground (the speed's size counts)
    (2.0, 0.0, 0.0, False),         # still sinking
    (0.0, 10.0, 0.0, False),        # hovering 10 m up: at rest, not on the ground
    (0.0, 0.0, 4.0, False)])        # at rest outside the radius
def test_landed_within_is_at_rest_on_the_ground_inside_the_radius(vd_end, h_end, n_end, ok):
    (r,) = _judge([{"kind": "landed_within", "point_ne_m": [0.0, 0.0], "radius_m": 3.0}],
                  _descent(20.0, vd_end, h_end, n_end))
    assert r["ok"] is ok, r
    assert r["value"] == pytest.approx(n_end) and r["margin"] == pytest.approx(3.0 - n_end)


def test_sideslip_counts_only_above_5_m_s_and_pitch_is_taken_from_its_reference():
    rows = [{"t_s": 0.0, "airspeed_m_s": 3.0, "beta_deg": -40.0, "pitch_deg": 88.0},    # hover: no sideslip
            {"t_s": 1.0, "airspeed_m_s": 12.0, "beta_deg": -4.0, "pitch_deg": 95.0},
            {"t_s": 2.0, "airspeed_m_s": 15.0, "beta_deg": 2.5, "pitch_deg": 84.0}]
    beta, pitch, early = _judge([{"kind": "max_sideslip_deg", "limit": 5.0},
                                 {"kind": "max_pitch_deg", "limit": 5.0, "pitch_ref_deg": 90.0},
                                 {"kind": "max_pitch_deg", "limit": 5.0, "pitch_ref_deg": 90.0, "to_s": 1.5}], rows)
    assert beta["ok"] and beta["value"] == pytest.approx(4.0) and beta["margin"] == pytest.approx(1.0)
    assert not pitch["ok"] and pitch["value"] == pytest.approx(6.0) and pitch["margin"] == pytest.approx(-1.0)
    assert early["ok"] and early["value"] == pytest.approx(5.0)          # the window ends before 2 s


def test_vtol_state_must_be_reached_by_its_time_and_energy_is_the_most_drawn():
    rows = [{"t_s": t, "ap_vtol_state": s, "charge_used_mAh": q}
            for t, s, q in ((0.0, 3, 0.0), (5.0, 1, 100.0), (9.0, 4, 250.0), (12.0, 4, 400.0))]
    late, in_time, budget = _judge([{"kind": "vtol_state", "state": "FW", "by_s": 8.0},
                                    {"kind": "vtol_state", "state": "FW", "by_s": 10.0},
                                    {"kind": "energy_budget", "max_mAh": 350.0}], rows)
    assert not late["ok"] and late["value"] is None
    assert in_time["ok"] and in_time["value"] == 9.0 and in_time["margin"] == pytest.approx(1.0)
    assert not budget["ok"] and budget["value"] == 400.0 and budget["margin"] == pytest.approx(-50.0)
