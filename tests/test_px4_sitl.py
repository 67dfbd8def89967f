"""Flights with the real PX4 SITL build (``$PX4_BUILD_DIR`` or ``../shared/px4/px4_sitl_default``),
skipped with the reason when there is none.

Each flight runs ``vtol-sitl fly`` at max speed (PX4 is then the limit, about 13-15x real time) on
an instance whose ports are all free, and judges it twice: by the mission script's own criteria
(PX4's test cases) and by the simulator's ground truth in ``log.csv``.
"""
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl.fly import FlyOptions, fly
from sitl.scenario import parse_override
from sitl.px4.launcher import find_build

ROOT = Path(__file__).resolve().parents[1]
BUILD = find_build()
pytestmark = pytest.mark.skipif(BUILD is None, reason="no PX4 SITL build: set PX4_BUILD_DIR to a PX4 "
                                "build/px4_sitl_default folder (or put one at ../shared/px4/px4_sitl_default)")


def _free(port: int, kind: int) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_instance() -> int:
    """An instance N whose ports are free: simulator 4560+N (TCP) / 14560+N (UDP), PX4's MAVLink
    18570+N, 14580+N, 14280+N, 13030+N and MAVSDK's 14540+N (UDP), N in 3..9 (PX4 gives instances
    above 9 one shared MAVSDK port)."""
    for n in range(3, 10):
        if _free(4560 + n, socket.SOCK_STREAM) and all(
                _free(p + n, socket.SOCK_DGRAM) for p in (14560, 18570, 14580, 14280, 13030, 14540)):
            return n
    pytest.skip("no PX4 instance with free ports")


def _fly(tmp_path, vehicle, **kw):
    opts = FlyOptions(vehicle=vehicle, px4_build=str(BUILD.root), instance=free_instance(), max_speed=True,
                      out=tmp_path / "fly", quiet=True, **kw)
    code = fly(opts)
    summary = json.loads((opts.out / "summary.json").read_text())
    return code, summary, opts


def _rows(path: Path) -> list[dict]:
    lines = path.read_text().splitlines()
    names = lines[0].split(",")
    return [dict(zip(names, map(float, line.split(",")))) for line in lines[1:]]


@pytest.mark.parametrize("vehicle", ["tailsitter", "tiltwing"])
def test_px4_takes_off_transitions_returns_and_lands(tmp_path, vehicle):
    code, s, opts = _fly(tmp_path, vehicle, script=ROOT / "missions" / "vtol_takeoff_transition_rtl.py")
    crit = s["mission"].get("criteria", [])
    failed = {c["name"] for c in crit if not c["ok"]}
    assert len(crit) >= 7 and not failed, f"{s['message']}; failed: {failed}"
    assert s["flight"]["px4_exit_code"] == 0 and s["flight"]["ulog"]
    rows = _rows(opts.out / "log.csv")
    top = max(-r["down_m"] for r in rows)
    assert top > 15.0                                            # it flew
    assert max(r["airspeed_m_s"] for r in rows) > 12.0           # on the wing
    end = rows[-1]
    assert math.hypot(end["north_m"], end["east_m"]) < 5.0       # truth: landed at home
    assert all(math.isfinite(v) for v in end.values())
    assert s["source"]["reply_timeouts"] == 0 and s["source"]["stale_replies"] == 0
    # --max-speed is not paced at real time (PX4 the limit: 13-15x idle, 2x seen on a loaded machine;
    # the speed itself is bench/bench_px4_lockstep.py's)
    assert s["real_time_factor"] > 1.2
    assert code == 0, s["message"]


def test_px4_over_udp_reaches_lockstep_and_stops_cleanly(tmp_path):
    code, s, _ = _fly(tmp_path, "tailsitter", transport="udp", duration_s=15.0)
    assert code == 0, s["message"]
    src = s["source"]
    assert src["transport"] == "udp" and src["lockstep_exchanges"] > 2000 and src["reply_timeouts"] == 0
    assert s["flight"]["ready_to_arm_t_s"] is not None and s["flight"]["px4_exit_code"] == 0


def test_ctrl_c_stops_px4_and_leaves_no_process(tmp_path):
    """Interrupting an open-ended flight is how it is meant to end: exit 0, log and summary written,
    PX4 gone."""
    out = tmp_path / "fly"
    n = free_instance()
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "fly", "--vehicle", "tailsitter", "--px4-build",
                             str(BUILD.root), "--instance", str(n), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    lines = []
    deadline = time.monotonic() + 120.0
    try:
        for line in proc.stdout:
            lines.append(line)
            if "ready to arm" in line or time.monotonic() > deadline:
                break
        assert any("ready to arm" in x for x in lines), "".join(lines)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(lines) + rest
    assert "Traceback" not in rest
    s = json.loads((out / "summary.json").read_text())
    assert "interrupted" in s["message"]
    workdir = str(out / "px4")
    left = subprocess.run(["pgrep", "-f", workdir], capture_output=True, text=True).stdout.split()
    assert not left, f"processes left behind: {left}"


def test_fly_rejects_bad_input_before_starting(tmp_path, capsys):
    from sitl.cli import main
    bad_plan = tmp_path / "bad.plan"
    bad_plan.write_text('{"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem", '
                        '"complexItemType": "survey"}]}}')
    for argv, expect in ((["--mission", str(bad_plan)], "survey"),
                         (["--px4-build", str(tmp_path)], "no executable bin/px4"),
                         (["--param", "MC_ROLL_P"], "NAME=VALUE"),
                         (["--param", "MPC_USE_HTE=0"], "it has no MPC_USE_HTE"),
                         (["--instance", "10"], "0..9"),
                         (["--mission", str(tmp_path / "none.plan")], "no such file")):
        code = main(["fly", "--px4-build", str(BUILD.root), "--out", str(tmp_path / "o")] + argv)
        err = capsys.readouterr().err
        assert code == 2 and expect in err and "Traceback" not in err, (argv, err)


def test_px4_sees_the_bridges_gps_loss_and_its_return(tmp_path):
    """A GPS that is off from 30 s to 40 s (``[[faults]]``, through ``fly --set``): PX4's last 3D fix
    is the one measured before 30 s, it reports no fix after (its own GPS timeout), and a fix again
    once the GPS is back."""
    faults = ('faults=[{t_s = 30, unit = "sensor_gps", type = "off"}, '
              '{t_s = 40, unit = "sensor_gps", type = "ok"}]')
    code, s, opts = _fly(tmp_path, "tailsitter", script=ROOT / "tests" / "px4_gps_probe.py", duration_s=60.0,
                         sets=dict([parse_override(faults)]))
    log = (opts.out / "script.log").read_text()
    assert code == 0, log[-2000:]
    seen = json.loads(log.strip().splitlines()[-1])
    assert seen["fix_s"] < 30.0
    # PX4 stamps a fix when it receives it: the last one is the bridge's 10 Hz fix of 29.9 s
    assert seen["last_fix_s"] == pytest.approx(29.9, abs=0.01)
    assert 30.0 < seen["lost_s"] < 33.0                 # PX4's GPS timeout: within a few 10 Hz fixes
    assert 40.0 - 1e-6 <= seen["back_s"] < 42.0         # the first fix sent at 40 s (or soon after)
    assert [f["t_s"] for f in s["faults"]] == [30.0, 40.0]
