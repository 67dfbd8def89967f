"""Sensor faults (``[[faults]]`` with a sensor unit) in what the PX4 bridge sends, against the PX4
stand-in of test_bridge: off clears PX4's field group (as SimulatorMavlink's own blocking does),
stuck repeats, wrong scales and offsets in the sensor's axes, garbage adds noise, delayed sends
the past, and a GPS that is off sends no HIL_GPS until it is restored."""
from __future__ import annotations

import json

import numpy as np
import pytest

from sitl.px4.bridge import GPS_EPOCH_UNIX_US
from sitl.scenario import parse_scenario
from vehicle_models import ConfigError
from test_bridge import Bridge, Peer, compiled_physics  # noqa: F401 (the fixture: compile first)

FIELDS_ACCEL, FIELDS_GYRO, FIELDS_MAG, FIELDS_BARO = 0x7, 0x38, 0x1C0, 0x1A00


def collect(br: Bridge, hello: bool = False):
    peer = Peer.tcp(br.port)
    sensors, gps, truth = [], [], []
    try:
        if hello:
            peer.hello()
        for m in peer.messages():
            t = m.get_type()
            if t == "HIL_SENSOR":
                sensors.append(m)
                peer.controls(m.time_usec, [0.0] * 16, armed=False)
            elif t == "HIL_GPS":
                gps.append(m)
            elif t == "HIL_STATE_QUATERNION":
                truth.append(m)
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 0, res.message
    return sensors, gps, truth


def test_off_stuck_wrong_garbage_and_gps_loss_at_their_times(tmp_path):
    faults = [{"t_s": 0.5, "unit": "sensor_accel", "type": "off"},
              {"t_s": 0.5, "unit": "sensor_gyro", "type": "wrong", "bias": [0.1, -0.2, 0.0], "scale": 2.0},
              {"t_s": 0.5, "unit": "sensor_baro", "type": "stuck"},
              {"t_s": 0.5, "unit": "sensor_mag", "type": "garbage", "sigma": 2e-5},
              {"t_s": 1.0, "unit": "sensor_gps", "type": "off"},
              {"t_s": 1.5, "unit": "sensor_gps", "type": "ok"},
              {"t_s": 1.5, "unit": "sensor_accel", "type": "ok"}]
    br = Bridge(tmp_path, max_speed=True, duration_s=2.0, noise=("baro",), gps_delay_s=0.0, faults=faults)
    sensors, gps, _ = collect(br)
    t = np.array([m.time_usec for m in sensors]) * 1e-6
    before, during, after = t < 0.5 - 1e-9, (t >= 0.504) & (t < 1.5), t >= 1.504
    fields = np.array([m.fields_updated for m in sensors])
    assert np.all(fields[before] & FIELDS_ACCEL == FIELDS_ACCEL)
    assert np.all(fields[during] & FIELDS_ACCEL == 0)             # off: PX4 gets no accelerometer
    assert np.all(fields[after] & FIELDS_ACCEL == FIELDS_ACCEL)   # restored
    assert np.all(fields & FIELDS_GYRO == FIELDS_GYRO)
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in sensors])
    assert np.abs(gyro[before]).max() < 1e-3                       # at rest on its tail, no IMU noise
    assert gyro[during | after] == pytest.approx(np.tile([0.1, -0.2, 0.0], (np.sum(during | after), 1)), abs=2e-3)
    baro = np.array([m.abs_pressure for m in sensors])[fields & FIELDS_BARO == FIELDS_BARO]
    tb = t[fields & FIELDS_BARO == FIELDS_BARO]
    assert np.std(baro[tb < 0.5]) > 0.003                         # hPa: the 1 Pa noise before
    stuck = baro[tb >= 0.5]
    assert stuck.size >= 70 and np.all(stuck == stuck[0])         # then one value, sent at its 50 Hz
    assert stuck[0] == baro[tb < 0.5][-1]                         # the last one sent before
    mag = np.array([[m.xmag, m.ymag, m.zmag] for m in sensors])[fields & FIELDS_MAG == FIELDS_MAG]
    tm = t[fields & FIELDS_MAG == FIELDS_MAG]
    assert np.std(mag[tm < 0.5], axis=0).max() < 1e-6             # gauss: no mag noise before
    spread = np.std(mag[tm >= 0.5], axis=0) * 1e-4                # tesla
    assert spread == pytest.approx([2e-5] * 3, rel=0.25)          # 150 samples: the std within 25 %
    measured = [round((g.time_usec - GPS_EPOCH_UNIX_US) * 1e-5) for g in gps]      # 0.1 s
    expected = [k for k in range(1, 21) if not 10 <= k <= 14]       # 10 Hz, none from 1.0 to 1.4 s
    assert measured in (expected, expected[:-1])
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [f["t_s"] for f in summary["faults"]] == [0.5, 0.5, 0.5, 0.5, 1.0, 1.5, 1.5]
    assert "sensor_gyro wrong (scale 2, bias (0.1, -0.2, 0.0))" in [f["fault"] for f in summary["faults"]]


def test_delayed_baro_and_gps_send_the_past_of_a_falling_vehicle(tmp_path):
    """Falling from 50 m with the motors off: the delayed barometer's altitude is the truth of
    0.3 s earlier, not now; a delayed GPS is 0.5 s behind its own (zero) delay."""
    faults = [{"t_s": 0.2, "unit": "sensor_baro", "type": "delayed", "delay_s": 0.3},
              {"t_s": 0.2, "unit": "sensor_gps", "type": "delayed", "delay_s": 0.5}]
    br = Bridge(tmp_path, max_speed=True, duration_s=1.5, noise=(), gps_delay_s=0.0, faults=faults,
                initial={"position_ned_m": [0.0, 0.0, -50.0], "euler_deg": [0.0, 90.0, 0.0]})
    sensors, gps, truth = collect(br, hello=True)
    truth_t = np.array([m.time_usec for m in truth]) * 1e-6
    truth_alt = np.array([m.alt for m in truth]) * 1e-3
    baro = [(m.time_usec * 1e-6, m.pressure_alt) for m in sensors if m.fields_updated & FIELDS_BARO == FIELDS_BARO]
    late = [(t, h) for t, h in baro if t >= 0.8]
    assert len(late) >= 30
    for t, h in late:
        # the CG is 0.22 m above what the pressure altitude reads at the NED origin: compare changes
        then = np.interp(t - 0.3, truth_t, truth_alt) - truth_alt[0]
        now = np.interp(t, truth_t, truth_alt) - truth_alt[0]
        assert h - baro[0][1] == pytest.approx(then, abs=0.05)
        assert abs(now - then) > 1.0                              # falling: 0.3 s is metres
    # a fix carries its measurement time: 0.1 s, then none until the delayed fixes are newer than
    # it (a receiver does not go back in time), then 0.5 s behind their sending (1.4 s: 0.9 s)
    measured = [(g.time_usec - GPS_EPOCH_UNIX_US) * 1e-6 for g in gps]
    assert measured[:9] == pytest.approx([0.1 * k for k in range(1, 10)], abs=1e-6)
    assert len(measured) in (9, 10)


@pytest.mark.parametrize("fault, key, words", [
    ({"unit": "sensor_gyro", "type": "garbage"}, "sigma", "standard deviation"),
    ({"unit": "sensor_gps", "type": "wrong", "scale": 2.0}, "scale", "no scale for a GPS"),
    ({"unit": "sensor_mag", "type": "wrong", "bias": [1, 2]}, "bias", "one number or 3"),
    ({"unit": "sensor_baro", "type": "delayed", "delay_s": 5.0}, "delay_s", "<= 2.0"),
    ({"unit": "sensor_baro", "type": "jammed"}, "type", "garbage, delayed"),
    ({"unit": "sensor_gps", "type": "off", "instance": "x"}, "instance", "not a key of a sensor fault"),
])
def test_bad_sensor_faults_name_the_key(tmp_path, fault, key, words):
    raw = {"vehicle": "tailsitter", "duration_s": 1.0, "controller": {"kind": "external"}, "faults": [fault]}
    with pytest.raises(ConfigError) as e:
        parse_scenario(raw, tmp_path / "s.toml")
    assert key in str(e.value) and words in str(e.value)


def test_sensor_faults_are_refused_for_the_builtin_controller(tmp_path):
    raw = {"vehicle": "tailsitter", "duration_s": 1.0, "controller": {"kind": "builtin"},
           "faults": [{"t_s": 1.0, "unit": "sensor_gps", "type": "off"}]}
    with pytest.raises(ConfigError, match="flies the true state"):
        parse_scenario(raw, tmp_path / "s.toml")


def test_a_wrong_gps_is_offset_by_its_bias_in_metres(tmp_path):
    """At rest with no noise: fixes after a ``wrong`` fault with bias [10, -5, 2] m (N, E, D) sit
    10 m north, 5 m west and 2 m lower than before (metres from degrees with the WGS-84 radii of
    curvature at the home latitude, an independent closed form), to 1 cm (HIL_GPS carries 1e-7 deg
    and mm)."""
    import math
    faults = [{"t_s": 0.55, "unit": "sensor_gps", "type": "wrong", "bias": [10.0, -5.0, 2.0]}]
    br = Bridge(tmp_path, max_speed=True, duration_s=1.2, noise=(), gps_delay_s=0.0, faults=faults)
    _, gps, _ = collect(br)
    before = [g for g in gps if (g.time_usec - GPS_EPOCH_UNIX_US) * 1e-6 < 0.55]
    after = [g for g in gps if (g.time_usec - GPS_EPOCH_UNIX_US) * 1e-6 > 0.55]
    assert before and after
    a, b = before[-1], after[-1]
    lat = math.radians(a.lat * 1e-7)
    e2, a_m = 6.69437999014e-3, 6378137.0
    r_m = a_m * (1 - e2) / (1 - e2 * math.sin(lat) ** 2) ** 1.5
    r_n = a_m / math.sqrt(1 - e2 * math.sin(lat) ** 2)
    north = math.radians((b.lat - a.lat) * 1e-7) * r_m
    east = math.radians((b.lon - a.lon) * 1e-7) * r_n * math.cos(lat)
    assert north == pytest.approx(10.0, abs=0.02) and east == pytest.approx(-5.0, abs=0.02)
    assert (b.alt - a.alt) * 1e-3 == pytest.approx(-2.0, abs=0.002)


# --- the compiled kernel, one exchange at a time -------------------------------------------------
def _kernel(faults, period_s=0.004):
    """A fault table for ``faults`` ((t_s, unit, type, {params})) and a function that runs one
    exchange at ``t_s`` on the measurements ``meas``, returning what is sent and the bits off."""
    from sitl.disturbances.faults import Fault
    from sitl.disturbances.sensor_faults import DEVIATES, T_SENT, SensorFaults, apply_sensor_faults
    from sitl.sensors import M_N
    sf = SensorFaults([Fault(t, u, ty, **kw) for t, u, ty, kw in faults], period_s)
    z = np.random.default_rng(0).standard_normal(DEVIATES)

    def exchange(t_s, meas):
        sf.update(t_s)
        _, off = apply_sensor_faults(sf.table, np.asarray(meas, dtype=float), z, 0)
        return sf.table[T_SENT:T_SENT + M_N].copy(), off
    return exchange


def _meas(k: int) -> np.ndarray:
    """Measurements that differ on every channel and at every exchange ``k``."""
    from sitl.sensors import M_N, M_PRESSURE, M_PRESSURE_ALT
    from vehicle_models.atmosphere import pressure_altitude_m
    m = np.arange(1.0, M_N + 1.0) * (1.0 + 0.01 * k)
    m[M_PRESSURE] = 101325.0 - 12.0 * k
    m[M_PRESSURE_ALT] = pressure_altitude_m(m[M_PRESSURE])
    return m


def test_a_stuck_sensor_holds_each_axis_at_its_own_last_value():
    from sitl.sensors import M_ACCEL, M_GYRO, M_MAG, M_PRESSURE
    ex = _kernel([(0.1, u, "stuck", {}) for u in ("sensor_accel", "sensor_gyro", "sensor_mag", "sensor_baro")])
    for k in range(25):
        sent, _ = ex(k * 0.004, _meas(k))
    last = _meas(24)
    for k in range(25, 40):
        sent, off = ex(k * 0.004, _meas(k))
        assert off == 0
        for i0, n in ((M_ACCEL, 3), (M_GYRO, 3), (M_MAG, 3), (M_PRESSURE, 1)):
            assert sent[i0:i0 + n].tolist() == last[i0:i0 + n].tolist(), (k, i0)


def test_a_wrong_sensor_is_scale_times_the_measurement_plus_its_bias_per_axis():
    from sitl.sensors import M_ACCEL, M_GYRO, M_PRESSURE, M_PRESSURE_ALT
    from vehicle_models.atmosphere import pressure_altitude_m
    ex = _kernel([(0.0, "sensor_accel", "wrong", {"scale": 1.5, "bias": (0.5, -1.0, 2.0)}),
                  (0.0, "sensor_baro", "wrong", {"bias": 120.0})])
    m = _meas(3)
    sent, _ = ex(0.0, m)
    assert sent[M_ACCEL:M_ACCEL + 3] == pytest.approx(1.5 * m[M_ACCEL:M_ACCEL + 3] + [0.5, -1.0, 2.0], rel=1e-15)
    assert sent[M_GYRO:M_GYRO + 3].tolist() == m[M_GYRO:M_GYRO + 3].tolist()        # the others untouched
    assert sent[M_PRESSURE] == m[M_PRESSURE] + 120.0
    # the altimeter reads the wrong pressure: 120 Pa more is rho g dh lower, about 10 m at sea level
    assert sent[M_PRESSURE_ALT] == pytest.approx(pressure_altitude_m(m[M_PRESSURE] + 120.0), abs=1e-9)
    assert sent[M_PRESSURE_ALT] - m[M_PRESSURE_ALT] == pytest.approx(-120.0 / (1.225 * 9.80665), rel=0.01)


def test_a_delayed_sensor_sends_the_measurement_of_exactly_its_delay_earlier():
    from sitl.sensors import M_GYRO, M_PRESSURE
    period = 0.004
    ex = _kernel([(0.2, "sensor_gyro", "delayed", {"delay_s": 0.1})], period)
    delay = round(0.1 / period)
    for k in range(120):
        sent, _ = ex(k * period, _meas(k))
        if k * period >= 0.2:
            assert sent[M_GYRO:M_GYRO + 3].tolist() == _meas(k - delay)[M_GYRO:M_GYRO + 3].tolist(), k
        else:
            assert sent[M_GYRO:M_GYRO + 3].tolist() == _meas(k)[M_GYRO:M_GYRO + 3].tolist(), k
        assert sent[M_PRESSURE] == _meas(k)[M_PRESSURE]
