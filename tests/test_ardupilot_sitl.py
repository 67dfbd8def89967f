"""Flights with the real ArduPlane SITL (``$ARDUPILOT_ARDUPLANE`` or ``../shared/ardupilot/arduplane``)
through ``vtol-sitl fly --autopilot ardupilot``, skipped with the reason when there is none.

What ArduPilot flies today (docs/ardupilot.md): both vehicles fly the shipped plan to its end.
"""
import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.ardupilot.launcher import find_arduplane

ROOT = Path(__file__).resolve().parents[1]
BINARY = find_arduplane()
pytestmark = pytest.mark.skipif(BINARY is None, reason="no ArduPlane SITL binary: set ARDUPILOT_ARDUPLANE to "
                                "an ArduPilot build's build/sitl/bin/arduplane (or put one at "
                                "../shared/ardupilot/arduplane)")


def _free_instance() -> int:
    """An instance N in 4..9 whose ports are free: JSON 9002+10N, TCP 5760+10N, MAVSDK 14540+N."""
    for n in range(4, 10):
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


def _fly(tmp_path, vehicle: str, duration_s: float) -> tuple[int, dict, list[dict], dict[str, float]]:
    """One flight; flown again once if ArduPlane itself aborted ("Floating point exception": seen in
    2 of about 15 flights, about 25 s into the run, as MAVSDK connects; ArduPilot's side, cause not
    found yet: docs/ardupilot.md)."""
    for attempt in range(2):
        code, summary, rows, texts = _fly_once(tmp_path / f"try{attempt}", vehicle, duration_s)
        if "Floating point exception" not in summary.get("message", ""):
            break
    return code, summary, rows, texts


def _fly_once(tmp_path, vehicle: str, duration_s: float) -> tuple[int, dict, list[dict], dict[str, float]]:
    out = tmp_path / "fly"
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "fly", "--vehicle", vehicle, "--autopilot", "ardupilot",
                        "--ardupilot", str(BINARY), "--max-speed", "--instance", str(_free_instance()),
                        "--mission", "missions/vtol_mission.plan", "--duration", str(duration_s), "--out", str(out),
                        "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    summary = json.loads((out / "summary.json").read_text())
    lines = (out / "log.csv").read_text().splitlines()
    cols = lines[0].split(",")
    rows = [dict(zip(cols, map(float, ln.split(",")))) for ln in lines[1:]]
    texts = {t: ts for ts, t in reversed(summary["flight"]["statustext"])}     # text -> its first time (s)
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    return p.returncode, summary, rows, texts


def _after(rows, t0):
    return [r for r in rows if r["t_s"] >= t0]


def test_arduplane_flies_the_tailsitter_through_the_shipped_plan(tmp_path):
    """Take-off standing on its tail, the transition, the four legs wing-borne at 12-26 m/s
    (AIRSPEED_MIN..MAX), the back transition and the vertical landing: the plan's criteria (PX4's
    test bounds, fixed-wing reached) and the truth (landed upright where it took off)."""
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
    assert end["pitch_deg"] > 80.0                                             # standing on its tail again


def test_arduplane_takes_the_tiltwing_off_vertically(tmp_path):
    """Armed on the ground, the plan's VTOL take-off to 20 m: above 18 m within 15 s of arming; the
    lift-off pitches the nose up (measured 12 deg; 25-38 deg when the front rotors ran at 80 %), then
    level within 10 deg from 5 s after arming to the end of the take-off item (60 s of flight in all)."""
    code, s, rows, texts = _fly(tmp_path, "tiltwing", 60.0)
    assert code in (0, 1), s["message"]
    assert "Throttle armed" in texts
    t_arm = texts["Throttle armed"]             # ArduPilot's clock: the simulation's in lockstep
    t_done = texts["Mission: 3 WP"]             # the take-off item done, the next one begun
    assert t_done - t_arm < 15.0
    climb = [r for r in rows if t_arm <= r["t_s"] <= t_done]
    assert max(-r["down_m"] for r in climb) > 18.0
    assert max(max(abs(r["pitch_deg"]), abs(r["roll_deg"])) for r in climb) < 45.0
    settled = [r for r in climb if r["t_s"] >= t_arm + 5.0]
    assert settled and max(max(abs(r["pitch_deg"]), abs(r["roll_deg"])) for r in settled) < 10.0


def test_arduplane_flies_the_tiltwing_through_the_shipped_plan(tmp_path):
    """Take-off, transition, the four legs wing-borne, back transition and VTOL landing, judged by
    the truth and the plan's criteria (PX4's test bounds). ArduPilot flies the legs with its VTOL
    assist on (the front rotors carry the nose), so its VTOL state stays "transition to FW" most of
    the time and the plan's "fixed-wing flight reached" is not asked of it here (docs/ardupilot.md);
    the wing-borne flight is: 20+ m/s on every leg, within 5 m of the plan's 30 m."""
    code, s, rows, texts = _fly(tmp_path, "tiltwing", 400.0)
    crit = {c["name"]: c for c in s["mission"]["criteria"]}
    assert crit["mission finished"]["ok"] and crit["landed within 5 m of the landing item"]["ok"], s["message"]
    assert all(c["ok"] for n, c in crit.items() if n.startswith("altitude lost")), crit
    legs = [r for r in rows if texts["Mission: 4 WP"] <= r["t_s"] <= texts["Mission: 7 VTOLLand"]]
    assert legs and min(r["airspeed_m_s"] for r in legs) > 20.0
    assert max(abs(-r["down_m"] - 30.0) for r in legs) < 5.0
    assert "Land complete" in texts
    end = rows[-1]
    assert math.hypot(end["north_m"], end["east_m"]) < 5.0 and -end["down_m"] < 1.0
