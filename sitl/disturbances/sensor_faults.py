"""Sensor faults at a time: what the autopilot bridge sends instead of what its sensors measured.

``[[faults]]`` with a sensor unit (MAVLink's ``FAILURE_UNIT_SENSOR_*``: ``sensor_accel``,
``sensor_gyro``, ``sensor_mag``, ``sensor_baro``, ``sensor_airspeed``, ``sensor_gps``) and a type
from ``FAILURE_TYPE`` (the names MAVSDK's Failure plugin uses):

* ``off``: nothing sent. The sensor's HIL_SENSOR field bits are cleared, as PX4's own
  ``SimulatorMavlink`` does when it blocks a sensor; for the GPS no HIL_GPS goes out (GPS loss).
* ``stuck``: the value last sent, sent again at the sensor's rate.
* ``wrong``: ``scale * measured + bias``, in the sensor's own axes and SI unit: accelerometer
  m/s^2, gyroscope rad/s, magnetometer tesla (1 gauss = 1e-4 T), barometer Pa (the pressure
  altitude follows), airspeed the differential pressure, Pa; GPS a position offset, m NED (no scale).
* ``garbage``: extra white noise of standard deviation ``sigma`` (the same units) on every sample,
  from the run's seeded stream.
* ``delayed``: the measurement of ``delay_s`` earlier (the GPS: that much later than its own delay).
* ``ok``: restored.

The inertial, magnetic, barometric and airspeed faults act in the compiled per-exchange kernel
(:func:`apply_sensor_faults`) on a copy of the measurements, so a fault never feeds back into the
sensor models; the GPS faults act in :class:`GpsFaults`. Only an external autopilot reads these
sensors (the built-in controller flies the true state).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from vehicle_models.atmosphere import pressure_altitude_m
from vehicle_models.jit import jit_inline

from ..sensors import M_ACCEL, M_DIFF_PRESSURE, M_GYRO, M_MAG, M_N, M_PRESSURE, M_PRESSURE_ALT, flat_earth_geodetic

SENSOR_TYPES = ("ok", "off", "stuck", "wrong", "garbage", "delayed")
MODE = {t: i for i, t in enumerate(SENSOR_TYPES)}
OK, OFF, STUCK, WRONG, GARBAGE, DELAYED = range(6)
# the suite's sensors, in the order of the table's rows: (unit, first measurement, channels)
GROUPS = (("sensor_accel", M_ACCEL, 3), ("sensor_gyro", M_GYRO, 3), ("sensor_mag", M_MAG, 3),
          ("sensor_baro", M_PRESSURE, 1), ("sensor_airspeed", M_DIFF_PRESSURE, 1))
GROUP_OF = {g[0]: i for i, g in enumerate(GROUPS)}
G_ACCEL, G_GYRO, G_MAG, G_BARO, G_AIRSPEED, N_GROUPS = range(6)
# one row per group: mode, scale, bias x3, sigma, delay (exchanges), held x3
C_MODE, C_SCALE, C_BIAS, C_SIGMA, C_DELAY, C_HELD, N_COLS = 0, 1, 2, 5, 6, 7, 10
# the flat table: exchange count, ring rows, any fault active, the rows, the sent measurements,
# then the ring of past (true) measurements
T_COUNT, T_RING_N, T_ACTIVE, T_ROWS = 0, 1, 2, 3
T_SENT = T_ROWS + N_GROUPS * N_COLS
T_RING = T_SENT + M_N
DEVIATES = 3 * N_GROUPS            # the most one call draws (garbage on every channel)


def table(ring_rows: int) -> np.ndarray:
    """An empty fault table whose ring holds ``ring_rows`` exchanges (1: no delayed fault)."""
    t = np.zeros(T_RING + max(1, ring_rows) * M_N)
    t[T_RING_N] = max(1, ring_rows)
    for g in range(N_GROUPS):
        t[T_ROWS + g * N_COLS + C_SCALE] = 1.0
    return t


@jit_inline
def apply_sensor_faults(t: np.ndarray, meas: np.ndarray, z: np.ndarray, iz: int) -> tuple[int, int]:
    """Write what is sent into ``t[T_SENT:]`` from the measurements ``meas`` under the table's
    faults; returns (next deviate index, bits ``1 << G_*`` of the sensors that are off).

    The ring keeps every exchange's true measurements for the delayed faults (when it has
    more than one row)."""
    sent = t[T_SENT:T_SENT + M_N]
    k = int(t[T_COUNT])
    n_ring = int(t[T_RING_N])
    if n_ring > 1:
        r0 = T_RING + (k % n_ring) * M_N
        for i in range(M_N):
            t[r0 + i] = meas[i]
    t[T_COUNT] = k + 1
    for i in range(M_N):
        sent[i] = meas[i]
    if t[T_ACTIVE] == 0.0:
        return iz, 0
    off = 0
    for g in range(N_GROUPS):
        row = T_ROWS + g * N_COLS
        mode = int(t[row + C_MODE])
        if mode == OK:
            continue
        i0 = M_ACCEL if g == G_ACCEL else M_GYRO if g == G_GYRO else M_MAG if g == G_MAG else \
            M_PRESSURE if g == G_BARO else M_DIFF_PRESSURE
        n = 3 if g <= G_MAG else 1
        if mode == OFF:
            off |= 1 << g
        for j in range(n):
            if mode == STUCK:
                sent[i0 + j] = t[row + C_HELD + j]
            elif mode == WRONG:
                sent[i0 + j] = t[row + C_SCALE] * meas[i0 + j] + t[row + C_BIAS + j]
            elif mode == GARBAGE:
                sent[i0 + j] = meas[i0 + j] + t[row + C_SIGMA] * z[iz]
                iz += 1
            elif mode == DELAYED:
                back = max(k - int(t[row + C_DELAY]), 0)
                sent[i0 + j] = t[T_RING + (back % n_ring) * M_N + i0 + j]
        if g == G_BARO and mode != OFF:
            sent[M_PRESSURE_ALT] = pressure_altitude_m(sent[M_PRESSURE])
    return iz, off


def _vector(v, n: int) -> tuple[float, ...]:
    if v is None:
        return (0.0,) * n
    if isinstance(v, (int, float)):
        return (float(v),) * n
    return tuple(float(c) for c in v)


class SensorFaults:
    """The scenario's sensor faults against the bridge's suite: ``table`` is what the compiled
    kernel reads; :meth:`update` fires the faults due by ``t_s`` (once per exchange)."""

    def __init__(self, faults, exchange_period_s: float):
        self.faults = sorted((f for f in faults if f.unit in GROUP_OF), key=lambda f: f.t_s)
        self.period_s = exchange_period_s
        delays = [f.delay_s for f in self.faults if f.type == "delayed"]
        self.table = table(self._steps(max(delays)) + 1 if delays else 1)
        self.gps = GpsFaults([f for f in faults if f.unit == "sensor_gps"])
        self.k_next = 0
        self.applied: list[dict] = []

    def _steps(self, delay_s: float) -> int:
        return max(1, round(delay_s / self.period_s))

    def update(self, t_s: float) -> None:
        while self.k_next < len(self.faults) and self.faults[self.k_next].t_s <= t_s + 1e-12:
            self.fire(self.faults[self.k_next], t_s)
            self.k_next += 1
        self.gps.update(t_s, self.applied)

    def imu_off(self) -> str | None:
        """"gyroscope" or "accelerometer" if it is off now (PX4 then stops answering), else None."""
        for g, name in ((G_GYRO, "gyroscope"), (G_ACCEL, "accelerometer")):
            if self.table[T_ROWS + g * N_COLS + C_MODE] == OFF:
                return name
        return None

    def fire(self, f, t_s: float) -> None:
        g, i0, n = GROUP_OF[f.unit], GROUPS[GROUP_OF[f.unit]][1], GROUPS[GROUP_OF[f.unit]][2]
        row = self.table[T_ROWS + g * N_COLS:T_ROWS + (g + 1) * N_COLS]
        row[:] = 0.0
        row[C_MODE], row[C_SCALE] = MODE[f.type], 1.0
        if f.type == "wrong":
            row[C_SCALE] = 1.0 if f.scale is None else f.scale
            row[C_BIAS:C_BIAS + n] = _vector(f.bias, n)
        elif f.type == "garbage":
            row[C_SIGMA] = f.sigma
        elif f.type == "delayed":
            row[C_DELAY] = self._steps(f.delay_s)
        elif f.type == "stuck":
            row[C_HELD:C_HELD + n] = self.table[T_SENT + i0:T_SENT + i0 + n]
        self.table[T_ACTIVE] = float(any(self.table[T_ROWS + h * N_COLS + C_MODE] != OK for h in range(N_GROUPS)))
        self.applied.append({"t_s": round(t_s, 6), "fault": f.describe()})


class GpsFaults:
    """The GPS's faults (module docstring), applied to each fix in Python (10 Hz)."""

    def __init__(self, faults):
        self.faults = sorted(faults, key=lambda f: f.t_s)
        self.k_next = 0
        self.active = None
        self.last = None           # the last fix sent, for ``stuck``
        self.last_t_us = -1        # its measurement time: a delayed fix never goes back in time
        self.max_delay_s = max((f.delay_s for f in self.faults if f.type == "delayed"), default=0.0)

    def update(self, t_s: float, applied: list) -> None:
        while self.k_next < len(self.faults) and self.faults[self.k_next].t_s <= t_s + 1e-12:
            f = self.faults[self.k_next]
            self.active = None if f.type == "ok" else f
            applied.append({"t_s": round(t_s, 6), "fault": f.describe()})
            self.k_next += 1

    @property
    def extra_delay_s(self) -> float:
        f = self.active
        return f.delay_s if f is not None and f.type == "delayed" else 0.0

    def fix(self, fix, stream):
        """The fix to send instead of ``fix`` (a :class:`sitl.sensors.GpsFix` or None), or None."""
        f = self.active
        if fix is not None and fix.t_us <= self.last_t_us and (f is None or f.type != "stuck"):
            return None
        if f is None or f.type == "delayed":
            if fix is not None:
                self.last, self.last_t_us = fix, fix.t_us
            return fix
        if f.type == "off" or fix is None:
            return None
        if f.type == "stuck":
            return None if self.last is None else replace(self.last, t_us=fix.t_us)
        if f.type == "wrong":
            dn, de, dd = _vector(f.bias, 3)
        else:                       # garbage
            dn, de, dd = (f.sigma * v for v in stream.take(3))
        # the fix moved by (north, east, down) about itself (the sensors' WGS-84 tangent plane)
        lat, lon, alt = flat_earth_geodetic(fix.lat_deg, fix.lon_deg, fix.alt_msl_m, dn, de, dd)
        out = replace(fix, lat_deg=lat, lon_deg=lon, alt_msl_m=alt)
        self.last, self.last_t_us = out, fix.t_us
        return out


def check_sensor_fault(f) -> str | None:
    """What is wrong with a sensor fault's parameters (None: nothing); "key: expected"."""
    if f.type == "wrong":
        if f.unit == "sensor_gps" and f.scale is not None:
            return "scale: no scale for a GPS (its wrong fault is a position offset: bias = [north, east, down] m)"
        if f.scale is None and f.bias is None:
            return "bias: a bias and/or a scale for a wrong sensor"
        n = 3 if f.unit in ("sensor_accel", "sensor_gyro", "sensor_mag", "sensor_gps") else 1
        if f.bias is not None and not isinstance(f.bias, (int, float)) and len(f.bias) != n:
            return f"bias: one number or {n} (the sensor's axes), got {list(f.bias)}"
    if f.type == "garbage" and not (f.sigma is not None and f.sigma > 0):
        return "sigma: the added noise's standard deviation (> 0, the sensor's SI unit)"
    if f.type == "delayed" and not (f.delay_s is not None and 0 < f.delay_s <= 2.0):
        return "delay_s: the delay, in (0, 2] s"
    return None
