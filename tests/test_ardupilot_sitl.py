"""Flights with the real ArduPlane SITL (``$ARDUPILOT_ARDUPLANE`` or ``../shared/ardupilot/arduplane``)
through ``vtol-sitl fly --autopilot ardupilot``, skipped with the reason when there is none.

What ArduPilot flies (docs/ardupilot.md): both vehicles fly the shipped plan to its end and the
take-off / transition / return-to-launch script, unchanged from PX4's; and it survives MAVLink's NaN
in an unused command parameter, which aborted its SITL before SIM_FLOAT_EXCEPT 0.
"""
import json
import math
import os
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from sitl.ardupilot.launcher import find_arduplane

ROOT = Path(__file__).resolve().parents[1]
BINARY = find_arduplane()
pytestmark = pytest.mark.skipif(BINARY is None, reason="no ArduPlane SITL binary: set ARDUPILOT_ARDUPLANE to "
                                "an ArduPilot build's build/sitl/bin/arduplane (or put one at "
                                "../shared/ardupilot/arduplane)")


def _free_instance() -> int:
    """An instance N in 4..9 (from $VTOLSITL_ARDUPILOT_FIRST_INSTANCE, where others fly the lower
    ones) whose ports are free: JSON 9002+10N, TCP 5760+10N, MAVSDK 14540+N."""
    for n in range(int(os.environ.get("VTOLSITL_ARDUPILOT_FIRST_INSTANCE", "4")), 10):
        ok = True
        for kind, port in ((socket.SOCK_DGRAM, 9002 + 10 * n), (socket.SOCK_STREAM, 5760 + 10 * n),
                           (socket.SOCK_DGRAM, 14540 + n)):
            s = socket.socket(socket.AF_INET, kind)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                ok = False
            finally:
                s.close()
        if ok:
            return n
    pytest.skip("no ArduPilot instance with free ports")


def _fly(tmp_path, vehicle: str, duration_s: float | None, what: tuple[str, str] = ("--mission", "missions/vtol_mission.plan"),
         extra: tuple[str, ...] = ()) -> tuple[int, dict, list[dict], dict[str, float]]:
    out = tmp_path / "fly"
    cmd = [sys.executable, "-m", "sitl.cli", "fly", "--vehicle", vehicle, "--autopilot", "ardupilot",
           "--ardupilot", str(BINARY), "--max-speed", "--instance", str(_free_instance()), *what,
           *(("--duration", str(duration_s)) if duration_s else ()), *extra, "--out", str(out), "--quiet"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    return (p.returncode, *_outputs(out))


def _outputs(out: Path) -> tuple[dict, list[dict], dict[str, float]]:
    summary = json.loads((out / "summary.json").read_text())
    lines = (out / "log.csv").read_text().splitlines()
    cols = lines[0].split(",")
    rows = [dict(zip(cols, map(float, ln.split(",")))) for ln in lines[1:]]
    texts = {t: ts for ts, t in reversed(summary["flight"]["statustext"])}     # text -> its first time (s)
    return summary, rows, texts


def _touchdown(rows):
    """The first row back on the ground (below 0.35 m after having been above 5 m): the attitude it
    touched down with (a tailsitter that touched down leaning, drifting, tipped over after it:
    docs/ardupilot.md, Q_A_RAT_PIT_D)."""
    up = False
    for r in rows:
        up = up or -r["down_m"] > 5.0
        if up and -r["down_m"] < 0.35:
            return r
    raise AssertionError("never back on the ground")


def test_arduplane_flies_the_tailsitter_through_the_shipped_plan(tmp_path):
    """Take-off standing on its tail, the transition, the four legs wing-borne at 12-26 m/s
    (AIRSPEED_MIN..MAX), the back transition and the vertical landing: the plan's criteria (PX4's
    test bounds, fixed-wing reached) and the truth (down on its tail where it took off, and staying
    there)."""
    code, s, rows, texts = _fly(tmp_path, "tailsitter", 400.0)
    assert code == 0, s["message"]
    assert s["source"]["frame_rate_hz"] == 1000 and s["source"]["restarts"] == 0 and s["source"]["bad_packets"] == 0
    assert all(c["ok"] for c in s["mission"]["criteria"]), s["mission"]["criteria"]
    assert "Transition FW done" in texts and "Transition VTOL done" in texts and "Land complete" in texts
    legs = [r for r in rows if texts["Mission: 4 WP"] <= r["t_s"] <= texts["Mission: 7 VTOLLand"]]
    assert legs and 12.0 < min(r["airspeed_m_s"] for r in legs) and max(r["airspeed_m_s"] for r in legs) < 26.0
    assert max(abs(r["pitch_deg"]) for r in legs) < 30.0                       # on the wing, nose near the horizon
    end = rows[-1]
    assert math.hypot(end["north_m"], end["east_m"]) < 5.0 and -end["down_m"] < 1.0
    assert _touchdown(rows)["pitch_deg"] > 80.0 and end["pitch_deg"] > 80.0    # down on its tail, and stays


@pytest.mark.parametrize("wind_ned_m_s", [None, (-5.0, 0.0, 0.0)], ids=["calm", "5 m/s from the north"])
def test_arduplane_flies_the_tiltwing_through_the_shipped_plan(tmp_path, wind_ned_m_s):
    """Take-off, transition, the four legs, back transition and VTOL landing, in calm air and in a
    5 m/s wind against the transition (the plan's first leg goes north): the plan's criteria (each
    transition losing at most 5 m, landed at the landing item) and the truth. One forward
    transition, completed ("Transition done") with the front rotors the Lua script's, and no angle
    assist after it: every leg flown with the wing fully forward, nose within 10 deg of the horizon,
    at 20+ m/s and above 20 m (the plan's 30 m). Before the script's angle-of-attack limiter the
    plan's climb and turns pitched the nose up after the hand-over and ArduPilot's assist began the
    transition again, 5-13 times a flight; with it but the script's output slewed at 3.3/s, the
    headwind's hand-over (at -8 deg of angle of attack) cycled +-60 deg down to 0.2 m above the
    ground (docs/ardupilot.md)."""
    extra = ("--set", "environment.wind_ned_m_s=[%g, %g, %g]" % wind_ned_m_s) if wind_ned_m_s else ()
    code, s, rows, texts = _fly(tmp_path, "tiltwing", 400.0, extra=extra)
    assert code == 0, s["message"]
    assert all(c["ok"] for c in s["mission"]["criteria"]), s["mission"]["criteria"]
    said = [t for _, t in s["flight"]["statustext"]]
    assert said.count("Transition done") == 1 and not any(t.startswith("Angle assist") for t in said), said
    assert "vtolsitl_tiltwing_front.lua running" in texts and "front rotors: fixed-wing, from 0.08" in texts
    legs = [r for r in rows if texts["Mission: 4 WP"] <= r["t_s"] <= texts["Mission: 7 VTOLLand"]]
    assert legs and max(r["act_wing_tilt"] for r in legs) < math.radians(13.0)   # fully forward: 12 deg
    assert min(r["airspeed_m_s"] for r in legs) > 20.0 and max(abs(r["pitch_deg"]) for r in legs) < 10.0
    assert min(-r["down_m"] for r in legs) > 20.0
    assert "Land complete" in texts
    if wind_ned_m_s:
        # the descent holds the landing point against the wind by tilting the wing forward, the nose
        # near level (Q_FWD_THR_USE, the nose within Q_FWD_PIT_LIM 3 deg): without it the whole
        # vehicle leaned into the wind, its vertical wing broadside to it (docs/ardupilot.md)
        down = [r for r in rows if texts["Land descend started"] <= r["t_s"] <= texts["Land final started"]]
        assert down and min(r["pitch_deg"] for r in down) > -10.0, min(r["pitch_deg"] for r in down)
        tilt = sorted(r["act_wing_tilt"] for r in down)
        assert tilt[len(tilt) // 2] < math.radians(86.0), math.degrees(tilt[len(tilt) // 2])
    end = rows[-1]
    assert math.hypot(end["north_m"], end["east_m"]) < 5.0 and -end["down_m"] < 1.0
    assert abs(_touchdown(rows)["pitch_deg"]) < 10.0


@pytest.mark.parametrize("vehicle", ["tailsitter", "tiltwing"])
def test_arduplane_flies_the_takeoff_transition_rtl_script(tmp_path, vehicle):
    """missions/vtol_takeoff_transition_rtl.py, unchanged from PX4's: take-off to 20 m (MAVSDK's
    takeoff: GUIDED), the transition (CRUISE, fixed-wing within ArduPilot's Q_TRANS_FAIL), 20 s of
    fixed-wing flight, RTL (wing-borne home, then QRTL: back transition and landing): the script's
    criteria, each transition losing at most 5 m, and the truth: at home, down on its tail (the
    tailsitter) or level (the tilt-wing)."""
    code, s, rows, texts = _fly(tmp_path, vehicle, None, ("--script", "missions/vtol_takeoff_transition_rtl.py"))
    assert code == 0, s["message"]
    crit = {c["name"]: c for c in s["mission"]["criteria"]}
    assert all(c["ok"] for c in crit.values()), crit
    assert crit["fixed-wing within 20 s"]["value"] > 0.0
    assert any(n.startswith("altitude lost in the back transition") for n in crit)
    fw = [r for r in rows if r["t_s"] >= texts.get("Transition FW done", texts.get("Transition done", math.inf))]
    assert fw and max(r["airspeed_m_s"] for r in fw) > (14.0 if vehicle == "tailsitter" else 22.0)
    end = rows[-1]
    assert math.hypot(end["north_m"], end["east_m"]) < 5.0 and -end["down_m"] < 1.0
    td = _touchdown(rows)
    if vehicle == "tailsitter":
        assert td["pitch_deg"] > 80.0 and end["pitch_deg"] > 80.0                  # on its tail, and stays
    else:
        assert abs(td["pitch_deg"]) < 10.0 and abs(end["pitch_deg"]) < 10.0


@contextmanager
def _ground_station(tmp_path, vehicle: str, pace: tuple[str, ...], duration_s: float):
    """ArduPlane flying nothing under ``vtol-sitl fly`` while a pymavlink ground station listens on
    MAVSDK's port (14540 + N): yields (the fly process, the connection, heartbeat seen); the process
    is killed if still running, and its stderr must hold no traceback."""
    from pymavlink import mavutil
    inst = _free_instance()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + inst}", source_system=245)
    err = open(tmp_path / "stderr.txt", "w")
    p = subprocess.Popen([sys.executable, "-m", "sitl.cli", "fly", "--vehicle", vehicle, "--autopilot", "ardupilot",
                          "--ardupilot", str(BINARY), *pace, "--instance", str(inst), "--duration", f"{duration_s:g}",
                          "--out", str(tmp_path / "fly"), "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
    try:
        yield p, gcs, gcs.wait_heartbeat(timeout=120) is not None
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        gcs.close()
        err.close()
    assert "Traceback" not in (tmp_path / "stderr.txt").read_text()


def _nan_command(tmp_path) -> tuple[int, dict, object]:
    """ArduPlane flying nothing for 40 s while the ground station sends MAV_CMD_SET_MESSAGE_INTERVAL
    with MAVLink's NaN in the unused param3..7, as MAVSDK does."""
    ack = None
    with _ground_station(tmp_path, "tailsitter", ("--max-speed",), 40.0) as (p, gcs, heard):
        if heard:
            nan = math.nan
            deadline = time.monotonic() + 20.0
            while ack is None and time.monotonic() < deadline and p.poll() is None:
                gcs.mav.command_long_send(gcs.target_system, 1, 511, 0, 245, 50000, nan, nan, nan, nan, nan)
                ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
        code = p.wait(timeout=300)
    return code, json.loads((tmp_path / "fly" / "summary.json").read_text()), ack


def test_arduplane_survives_nan_in_unused_command_parameters(tmp_path):
    """The project's parameters (SIM_FLOAT_EXCEPT 0): ArduPlane answers the request (DENIED: it
    tests param3 with is_zero) and flies on to the end of the 40 s. Without that parameter its SITL,
    trapping floating-point exceptions, aborts on the comparison ("Floating point exception",
    reproduced by hand: a --param cannot turn the trap back on once a file has turned it off)."""
    code, s, ack = _nan_command(tmp_path)
    assert code == 0, s["message"]
    assert ack is not None and ack.command == 511 and ack.result == 2      # MAV_RESULT_DENIED



@pytest.mark.parametrize("vehicle", ["tailsitter", "tiltwing"])
def test_every_parameter_the_files_set_is_arduplanes_and_took(tmp_path, vehicle):
    """ArduPilot loads a defaults file without a word about a name it does not have (a renamed
    parameter is silently no setting at all): each name in the vehicle's files is asked of the
    running ArduPlane (PARAM_REQUEST_READ) and must come back with the file's value."""
    from sitl.ardupilot.params import load_for
    from vehicle_models import load_vehicle
    _, want = load_for(load_vehicle(vehicle))
    got: dict[str, float] = {}
    with _ground_station(tmp_path, vehicle, ("--speed-factor", "1"), 600.0) as (_, gcs, heard):
        assert heard, "no HEARTBEAT from ArduPlane"
        for name in want:
            for _ in range(3):
                gcs.mav.param_request_read_send(gcs.target_system, 1, name.encode(), -1)
                deadline = time.monotonic() + 1.0
                while name not in got and time.monotonic() < deadline:
                    m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
                    if m is not None:
                        got[m.param_id] = m.param_value
                if name in got:
                    break
    missing = sorted(set(want) - set(got))
    assert not missing, f"not ArduPlane's (or not answered): {missing}"
    differ = {n: (want[n], got[n]) for n in want if not math.isclose(got[n], want[n], rel_tol=1e-6, abs_tol=1e-6)}
    assert not differ, differ
