"""The pack: rest voltage, sag under load (the load line's closed form), charge counted at the
terminal voltage, thrust lost to sag near full command, and a pack flown empty."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from sitl import cli
from vehicle_models import state as S
from vehicle_models.battery import CELL_V_PTS, SOC_PTS, cell_rest_voltage
from vehicle_models.frames import euler_to_quat
from vehicle_models.tailsitter import DEFAULT_FILE, P_CELLS, P_OMEGA_MAX, P_RINT, Tailsitter

HOVER_Q = euler_to_quat(0.0, 0.5 * math.pi, 0.0)


@pytest.fixture(scope="module")
def ts():
    return Tailsitter()


def _state(v, u, used_mAh=0.0):
    x = v.initial_state((0.0, 0.0, -50.0), HOVER_Q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), v.steady_actuator_states(u))
    x[S.I_CHARGE] = used_mAh
    return x


def test_the_rest_curve_is_a_lipo_s_and_falls_monotonically():
    assert cell_rest_voltage(1.0) == pytest.approx(4.20) and cell_rest_voltage(0.0) == pytest.approx(3.27)
    assert np.all(np.diff(CELL_V_PTS) > 0) and np.all(np.diff(SOC_PTS) > 0)
    soc = np.linspace(-0.2, 1.2, 141)
    v = np.array([cell_rest_voltage(s) for s in soc])
    assert np.all(np.diff(v) >= 0) and v[0] == 0.0 and v[-1] == pytest.approx(4.20)


@pytest.mark.parametrize("used_mAh", [0.0, 1100.0, 2000.0])
def test_the_terminal_voltage_sits_on_the_load_line(ts, used_mAh):
    """V = V_oc - R I and V I = P at the operating point, on the stable (upper) root V > V_oc / 2."""
    p = ts.params[0]
    u = ts.command_vector({"motor_left": 0.8, "motor_right": 0.8})
    x = _state(ts, u, used_mAh)
    out = ts.outputs(0.0, x, u)
    v, i, power = out[S.OUT_BATT_V], out[S.OUT_BATT_A], out[S.OUT_POWER]
    e = p[P_CELLS] * cell_rest_voltage(1.0 - used_mAh / ts.capacity_mAh)
    assert power > 100.0 and i > 5.0
    assert v * i == pytest.approx(power, rel=1e-12)
    assert v == pytest.approx(e - p[P_RINT] * i, rel=1e-12)
    assert e / 2 < v < e
    dx = ts.derivatives(0.0, x, u)
    assert dx[S.I_CHARGE] == pytest.approx(i / 3.6, rel=1e-12)      # A -> mAh/s
    assert dx[S.I_ENERGY] == pytest.approx(power, rel=1e-12)


def test_the_motors_reach_their_speed_while_the_pack_has_the_headroom(ts):
    """The ESC reaches Omega_max at the nominal voltage V_nom: a motor can turn at most
    Omega_max V / V_nom.  A fresh pack holds 0.7 of full speed; full command draws the pack
    below V_nom (the model's 1.5 kW static peak), and a pack past empty cannot hold 0.7."""
    p = ts.params[0]
    i_m = S.I_ACT0 + [a.name for a in ts.actuators].index("motor_left")
    tau = ts.actuators[0].tau_s

    def rate(command, used_mAh):
        u = ts.command_vector({"motor_left": command, "motor_right": command})
        x = _state(ts, u, used_mAh)
        v = ts.outputs(0.0, x, u)[S.OUT_BATT_V]
        reach = p[P_OMEGA_MAX] * min(command, v / ts.nominal_voltage_V)
        return ts.derivatives(0.0, x, u)[i_m], (reach - x[i_m]) / tau, v

    got, expected, v = rate(0.7, 0.0)
    assert v > ts.nominal_voltage_V and got == pytest.approx(0.0, abs=1e-9)
    for command, used in ((1.0, 0.0), (0.7, 1.05 * ts.capacity_mAh)):
        got, expected, v = rate(command, used)
        assert v < command * ts.nominal_voltage_V
        assert got == pytest.approx(expected, rel=1e-9) and got < 0.0


SMALL_PACK = """
vehicle = "{vehicle}"
duration_s = 40.0
physics_rate_hz = 500
log_rate_hz = 10
[initial]
position_ned_m = [0.0, 0.0, 0.0]
euler_deg = [0.0, 90.0, 0.0]
[controller]
kind = "open_loop"
commands = {{ motor_left = 0.35, motor_right = 0.35 }}
"""


def test_a_pack_flown_past_empty_is_reported_and_loses_its_thrust(tmp_path: Path, capsys):
    """A 20 mAh pack, standing on its tail at a third of full command: empty when the charge reaches the
    rated capacity (about I t / 3.6 mAh), reported once, and the rotors slow as the voltage collapses."""
    text, n = re.subn(r"capacity_mAh = \{ value = [0-9.]+", "capacity_mAh = { value = 20.0", DEFAULT_FILE.read_text())
    assert n == 1
    (tmp_path / "small.toml").write_text(text)
    sc = tmp_path / "s.toml"
    sc.write_text(SMALL_PACK.format(vehicle=(tmp_path / "small.toml").as_posix()))
    code = cli.main(["run", str(sc), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    b = s["battery"]
    assert b["empty"] is True and 0.0 < b["empty_at_s"] < 40.0
    assert err.count("battery empty at t = ") == 1
    rows = (tmp_path / "o" / "log.csv").read_text().splitlines()
    cols = rows[0].split(",")
    data = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    t, q, amps = data[:, 0], data[:, cols.index("charge_used_mAh")], data[:, cols.index("battery_A")]
    assert np.all(np.diff(q) >= 0)
    k = int(np.searchsorted(t, b["empty_at_s"]))
    assert q[k] >= 20.0 > q[k - 1]
    # the charge is the current's integral (trapezoid over the 10 Hz log, to a few per cent)
    assert np.trapezoid(amps[:k + 1], t[:k + 1]) / 3.6 == pytest.approx(q[k], rel=0.05)
    om = data[:, cols.index("act_motor_left")]
    assert om[-1] < 0.5 * om[k]                  # past empty the motors lose their speed
    assert b["min_voltage_V"] < 4 * 3.27 and b["remaining_pct"] == 0.0
