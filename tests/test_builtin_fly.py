"""``vtol-sitl fly --autopilot builtin``, end to end: the project's MAVSDK-Python scripts and its
QGroundControl plan, unchanged from the PX4 flights, against the built-in autopilot at full speed
(each flight a few seconds of wall time), judged by the scripts' own criteria (PX4's test bounds)
and by the run's outputs."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from ports import free_instance

ROOT = Path(__file__).resolve().parents[1]


def _free_instance() -> int:
    """An instance N whose MAVSDK port 14540+N is free (N in 3..9)."""
    return free_instance(14540, range(3, 10), "0.0.0.0")


def _fly(tmp_path, vehicle: str, *args: str) -> tuple[int, dict, str]:
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "fly", "--vehicle", vehicle, "--autopilot", "builtin",
                        "--max-speed", "--instance", str(_free_instance()), "--out", str(out), *args],
                       cwd=ROOT, capture_output=True, text=True, timeout=400)
    summary = json.loads((out / "summary.json").read_text())
    return p.returncode, summary, p.stdout + p.stderr


@pytest.mark.parametrize("vehicle", ["tailsitter", "tiltwing"])
def test_waypoint_mission_script_flies_to_its_end(tmp_path, vehicle):
    code, s, text = _fly(tmp_path, vehicle, "--script", "missions/vtol_waypoints_rtl.py")
    assert code == 0, text[-3000:]
    m = s["mission"]
    assert m["ok"] and m["exit_code"] == 0
    names = [c["name"] for c in m["criteria"]]
    assert all(c["ok"] for c in m["criteria"]), [c for c in m["criteria"] if not c["ok"]]
    for needed in ("fixed-wing within 5 s", "mission finished", "landed within 5 m of home",
                   "disarmed within 120 s of RTL"):
        assert needed in names
    xt = [f["value"] for k, f in m["figures"].items() if k.startswith("cross-track error")]
    assert len(xt) == 3 and max(xt) <= 15.0             # the built-in autopilot stays within 15 m of its legs
    assert s["flight"]["autopilot"] == "builtin" and s["flight"]["mavlink"]["received"] > 0
    assert s["flight"]["mavlink"]["handler_errors"] == []
    assert not s["source"]["armed"] and s["source"]["landed_state"] == "ON_GROUND"


def test_the_shipped_plan_flies_to_its_end(tmp_path):
    code, s, text = _fly(tmp_path, "tiltwing", "--mission", "missions/vtol_mission.plan")
    assert code == 0, text[-3000:]
    crit = {c["name"]: c for c in s["mission"]["criteria"]}
    assert crit["landed within 5 m of the landing item"]["ok"]
    assert crit["mission finished"]["ok"]


def test_an_unknown_builtin_parameter_is_a_user_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "fly", "--autopilot", "builtin", "--param", "NOPE=1",
                        "--out", str(tmp_path / "o"), "--duration", "1"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 2
    assert "NOPE" in p.stderr and "Traceback" not in p.stderr


def test_a_flight_takes_checks_and_faults_from_set(tmp_path):
    """``fly --set``: the flight is judged by ``[[assert]]`` checks too (one met, one missed: exit 1,
    the missed one named), and a physics fault from ``faults`` reaches it (a sagging pack, in the
    summary's faults at its time)."""
    code, s, text = _fly(tmp_path, "tailsitter", "--script", "missions/vtol_takeoff_transition_rtl.py",
                         "--set", 'assert=[{kind = "landed_within", point_ne_m = [0, 0], radius_m = 5},'
                                  ' {kind = "max_roll_deg", limit = 0.5}]',
                         "--set", 'faults=[{t_s = 5, unit = "battery", type = "wrong", resistance_factor = 1.5}]')
    assert code == 1, text[-3000:]
    checks = {c["name"]: c for c in s["checks"]}
    assert len(checks) == 2
    landed = next(c for c in checks.values() if c["kind"] == "landed_within")
    roll = next(c for c in checks.values() if c["kind"] == "max_roll_deg")
    assert landed["ok"] and landed["value"] < 5.0
    assert not roll["ok"] and roll["value"] > 0.5               # it banks in its fixed-wing turns
    assert roll["name"] in s["message"] and landed["name"] not in s["message"]
    assert s["mission"]["ok"]                                    # the script's own criteria still met
    assert s["faults"] == [{"t_s": 5.0, "fault": "battery internal resistance x1.5"}]


def test_set_outside_the_flights_keys_is_a_user_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "fly", "--autopilot", "builtin", "--set",
                        "controller.kind=open_loop", "--out", str(tmp_path / "o"), "--duration", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2
    assert "--set" in p.stderr and "environment, faults, assert" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "fly", "--autopilot", "builtin", "--set",
                        'faults=[{unit = "sensor_gps", type = "off"}]', "--out", str(tmp_path / "o"),
                        "--duration", "1"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "vtol-sitl fly --set faults" in p.stderr and "true state" in p.stderr
