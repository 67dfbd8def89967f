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
from vehicle_models.battery import CELL_V_PTS, MIN_CELL_V, SOC_PTS, cell_rest_voltage, pack_operating_point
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
    # collapsed (below the 4-cell pack's current floor, 4 x MIN_CELL_V): the current is the power
    # over that floor, and the charge goes on being its integral, to the end of the run
    volts, power = data[:, cols.index("battery_V")], data[:, cols.index("power_W")]
    collapsed = volts < 4 * MIN_CELL_V
    assert collapsed.sum() > 10 and power[collapsed].min() > 0.0
    assert amps[collapsed] == pytest.approx(power[collapsed] / (4 * MIN_CELL_V), rel=1e-6)
    assert np.trapezoid(amps, t) / 3.6 == pytest.approx(q[-1], rel=0.05)


@pytest.mark.parametrize("soc", [1.0, 0.5, 0.0, -0.05, -0.099, -0.1, -0.3])
def test_a_pack_is_its_cells_in_series_full_empty_or_collapsed(soc):
    """n cells in series with n times the resistance delivering n times the power are n cells of
    one: n times the voltage, the same current, whatever the state of charge; collapsed (past
    10 % over-discharge: no rest voltage) the current is P / (n MIN_CELL_V)."""
    cap, r, p = 2000.0, 0.01, 60.0
    v1, i1 = pack_operating_point((1.0 - soc) * cap, cap, 1.0, r, p)
    for n in (4.0, 6.0):
        vn, i_n = pack_operating_point((1.0 - soc) * cap, cap, n, n * r, n * p)
        assert vn == pytest.approx(n * v1, rel=1e-12, abs=1e-12) and i_n == pytest.approx(i1, rel=1e-12)
        if vn < n * MIN_CELL_V:
            assert i_n == pytest.approx(n * p / (n * MIN_CELL_V), rel=1e-12)
        else:
            assert vn * i_n == pytest.approx(n * p, rel=1e-12)
    assert (v1 == 0.0) == (soc <= -0.1) and (v1 < MIN_CELL_V) == (soc < -0.09)


@pytest.mark.parametrize("soc", [1.0, 0.3])
def test_the_load_line_at_no_load_and_past_the_packs_maximum_power(soc):
    """No load: the rest voltage and no current.  Past the maximum power V_oc^2 / (4 R) (no
    operating point) the pack sits at the load line's apex V_oc / 2 and the current is P / V."""
    cap, n, r = 2000.0, 4.0, 0.05
    e = n * cell_rest_voltage(soc)
    assert pack_operating_point((1.0 - soc) * cap, cap, n, r, 0.0) == (pytest.approx(e, rel=1e-15), 0.0)
    p_max = e * e / (4.0 * r)
    v, i = pack_operating_point((1.0 - soc) * cap, cap, n, r, 0.99 * p_max)
    assert e / 2 < v < e and v * i == pytest.approx(0.99 * p_max, rel=1e-12)
    for over in (1.01, 3.0):
        v, i = pack_operating_point((1.0 - soc) * cap, cap, n, r, over * p_max)
        assert v == pytest.approx(e / 2, rel=1e-15) and i == pytest.approx(over * p_max / (e / 2), rel=1e-12)


def test_a_battery_fault_sags_the_pack_and_ok_restores_it(ts):
    """``wrong`` with resistance_factor k: the load line with k R (V = V_oc - k R I, V I = P), the
    voltage lower; ``off``: every motor stopped, servos not; ``ok``: the healthy pack's voltage
    and the motors' commands again."""
    from sitl.disturbances.faults import Fault, FaultSchedule
    p = ts.params[0]
    r0 = float(p[P_RINT])
    u = ts.command_vector({"motor_left": 0.6, "motor_right": 0.6, "elevon_left": 0.3})
    x = _state(ts, u, 500.0)
    healthy = ts.outputs(0.0, x, u)[S.OUT_BATT_V]
    sched = FaultSchedule((Fault(1.0, "battery", "wrong", resistance_factor=3.0), Fault(2.0, "battery", "off"),
                           Fault(3.0, "battery", "ok")), ts)
    try:
        sched.apply(1.0, u)
        out = ts.outputs(0.0, x, u)
        v, i, power = out[S.OUT_BATT_V], out[S.OUT_BATT_A], out[S.OUT_POWER]
        e = p[P_CELLS] * cell_rest_voltage(1.0 - 500.0 / ts.capacity_mAh)
        assert v == pytest.approx(e - 3.0 * r0 * i, rel=1e-12) and v * i == pytest.approx(power, rel=1e-12)
        assert healthy - v > 1.0
        names = [a.name for a in ts.actuators]
        off = sched.apply(2.0, u)
        assert [off[names.index(m)] for m in ("motor_left", "motor_right")] == [0.0, 0.0]
        assert off[names.index("elevon_left")] == u[names.index("elevon_left")]
        back = sched.apply(3.0, u)
        assert ts.outputs(0.0, x, u)[S.OUT_BATT_V] == healthy
        assert back.tolist() == u.tolist()
    finally:
        p[P_RINT] = r0


def test_a_stuck_servo_holds_the_command_it_had_until_ok(ts):
    from sitl.disturbances.faults import Fault, FaultSchedule
    names = [a.name for a in ts.actuators]
    i = names.index("elevon_left")
    sched = FaultSchedule((Fault(1.0, "servo", "stuck", instance="elevon_left"),
                           Fault(3.0, "servo", "ok", instance="elevon_left")), ts)
    u = ts.command_vector({"elevon_left": 0.3, "elevon_right": -0.2})
    assert sched.apply(0.5, u)[i] == pytest.approx(0.3)
    assert sched.apply(1.0, u)[i] == pytest.approx(0.3)
    for t, cmd in ((1.5, 0.9), (2.0, -0.7)):
        u2 = ts.command_vector({"elevon_left": cmd, "elevon_right": cmd})
        out = sched.apply(t, u2)
        assert out[i] == pytest.approx(0.3) and out[names.index("elevon_right")] == pytest.approx(cmd)
    assert sched.apply(3.0, u2)[i] == pytest.approx(-0.7)
