"""Sensor models for the autopilot bridge: SI units in, SI units out (FRD body, NED earth).

Each sensor, sampled every ``dt`` seconds, adds white noise and a bias that follows a
first-order Gauss-Markov process, the model of PX4's Gazebo-classic plugins
(``gazebo_imu_plugin.cpp``)::

    sigma_d = density / sqrt(dt)                                   (white noise, per sample)
    bias <- exp(-dt/tau) bias + rw sqrt(tau/2 (1 - exp(-2 dt/tau))) N(0, 1)
    measured = true + bias + sigma_d N(0, 1)

All random numbers come from one ``numpy.random.Generator`` (the run's, seeded from the
scenario seed) through :class:`NormalStream`, in a fixed order, so a run is reproducible.
A sensor built with ``stream=None`` is noise-free.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from vehicle_models.atmosphere import isa
from vehicle_models.frames import rot_n2b

# --- noise figures -------------------------------------------------------------------------
# IMU: ADIS16448, the defaults of PX4's Gazebo-classic gazebo_imu_plugin.
GYRO_NOISE_DENSITY = 3.394e-4        # rad/s/sqrt(Hz)
GYRO_BIAS_RW = 3.8785e-5             # rad/s^2/sqrt(Hz)
GYRO_BIAS_TAU_S = 1000.0
ACCEL_NOISE_DENSITY = 4.0e-3         # m/s^2/sqrt(Hz)
ACCEL_BIAS_RW = 6.0e-3               # m/s^3/sqrt(Hz)
ACCEL_BIAS_TAU_S = 300.0
# Magnetometer: gazebo_magnetometer_plugin defaults (0.4 mG/sqrt(Hz), 6.4 uG sqrt(Hz), 600 s).
MAG_NOISE_DENSITY = 4.0e-8           # T/sqrt(Hz)
MAG_BIAS_RW = 6.4e-10                # T/s/sqrt(Hz)
MAG_BIAS_TAU_S = 600.0
# Barometer: 1 Pa RMS white noise as gazebo_barometer_plugin at its 50 Hz; the drift (zero in
# Gazebo) is our estimate: steady-state sigma rw sqrt(tau/2) = 1.2 Pa (about 0.1 m).
BARO_NOISE_DENSITY = 1.0 / math.sqrt(50.0)   # Pa/sqrt(Hz)
BARO_BIAS_RW = 0.1                   # Pa/sqrt(s)
BARO_BIAS_TAU_S = 300.0
# Differential pressure: 0.01 hPa white noise as gazebo_airspeed_plugin (at 50 Hz here); drift
# ours: steady-state sigma 0.6 Pa.
DIFF_NOISE_DENSITY = 1.0 / math.sqrt(50.0)   # Pa/sqrt(Hz)
DIFF_BIAS_RW = 0.05                  # Pa/sqrt(s)
DIFF_BIAS_TAU_S = 300.0
# GPS: white noise per 10 Hz fix (position 0.1 m / 0.2 m, velocity 0.05 m/s / 0.1 m/s: Gazebo's
# gps_vxy/vz noise density x sqrt(0.1 s)); a wandering position bias of steady-state sigma
# 0.5 m horizontal / 1.0 m vertical over 60 s (u-blox M8-class open sky; Gazebo's own defaults
# wander about 5 m, more than the eph it reports).
GPS_POS_NOISE_DENSITY = (0.1 * math.sqrt(0.1), 0.1 * math.sqrt(0.1), 0.2 * math.sqrt(0.1))  # m/sqrt(Hz)
GPS_VEL_NOISE_DENSITY = (0.05 * math.sqrt(0.1), 0.05 * math.sqrt(0.1), 0.1 * math.sqrt(0.1))  # m/s/sqrt(Hz)
GPS_BIAS_TAU_S = 60.0
GPS_BIAS_RW = (0.5 * math.sqrt(2.0 / 60.0), 0.5 * math.sqrt(2.0 / 60.0), 1.0 * math.sqrt(2.0 / 60.0))  # m/sqrt(s)
GPS_EPH_M = 1.0                      # reported accuracy, as Gazebo-classic (100 cm)
GPS_EPV_M = 1.0
GPS_SATELLITES = 12

# WGS-84, for the flat-earth conversion around home
_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


class NormalStream:
    """Standard normal deviates from one Generator, drawn in blocks, handed out in order."""

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self.rng, self.block = rng, block
        self.buf: list[float] = []
        self.i = 0

    def take(self, n: int) -> list[float]:
        if self.i + n > len(self.buf):
            self.buf = self.buf[self.i:] + self.rng.standard_normal(self.block).tolist()
            self.i = 0
        out = self.buf[self.i:self.i + n]
        self.i += n
        return out


class _Noise:
    """White noise plus Gauss-Markov bias per axis, sampled every ``dt`` s (module docstring).

    ``density``, ``bias_rw`` and ``tau_s`` are per-axis sequences (or one value for all ``n``).
    """

    def __init__(self, stream: NormalStream, dt: float, density, bias_rw, tau_s, n: int = 3):
        def per_axis(v) -> list[float]:
            return [float(v)] * n if isinstance(v, (int, float)) else [float(e) for e in v]

        self.stream, self.n = stream, n
        self.phi = [math.exp(-dt / tau) for tau in per_axis(tau_s)]
        self.bias_gain = [rw * math.sqrt(0.5 * tau * (1.0 - phi * phi))
                          for rw, tau, phi in zip(per_axis(bias_rw), per_axis(tau_s), self.phi)]
        self.white = [d / math.sqrt(dt) for d in per_axis(density)]
        self.bias = [0.0] * n

    def apply(self, values) -> list[float]:
        z = self.stream.take(2 * self.n)
        # bias first (even deviates), then value + bias + white noise (odd deviates): the same
        # draws in the same order as a per-axis loop, in two comprehensions (a third faster)
        self.bias = b = [p * bk + g * zk for p, bk, g, zk in zip(self.phi, self.bias, self.bias_gain, z[0::2])]
        return [v + bk + w * zk for v, bk, w, zk in zip(values, b, self.white, z[1::2])]


def _noise(stream: NormalStream | None, *args, **kw) -> _Noise | None:
    return None if stream is None else _Noise(stream, *args, **kw)


class Imu:
    """Accelerometer (specific force, m/s^2) and gyroscope (rad/s), body FRD, every ``dt`` s."""

    def __init__(self, dt: float, stream: NormalStream | None):
        self.noise = _noise(stream, dt, (ACCEL_NOISE_DENSITY,) * 3 + (GYRO_NOISE_DENSITY,) * 3,
                            (ACCEL_BIAS_RW,) * 3 + (GYRO_BIAS_RW,) * 3,
                            (ACCEL_BIAS_TAU_S,) * 3 + (GYRO_BIAS_TAU_S,) * 3, n=6)

    def sample(self, specific_force_B, rates_B) -> tuple[list[float], list[float]]:
        if self.noise is None:
            return list(specific_force_B), list(rates_B)
        m = self.noise.apply([*specific_force_B, *rates_B])
        return m[0:3], m[3:6]


def wmm_field_ned_T(lat_deg: float, lon_deg: float, alt_msl_m: float, decimal_year: float) -> tuple[float, float, float]:
    """Earth's main field (north, east, down), tesla, from the World Magnetic Model (pygeomag)."""
    from pygeomag import GeoMag

    r = GeoMag().calculate(glat=lat_deg, glon=lon_deg, alt=alt_msl_m / 1000.0, time=decimal_year,
                           allow_date_outside_lifespan=True)
    return r.x * 1e-9, r.y * 1e-9, r.z * 1e-9


class Magnetometer:
    """Body-frame magnetic field, tesla: the home WMM field rotated by the attitude, every ``dt`` s."""

    def __init__(self, field_ned_T: tuple[float, float, float], dt: float, stream: NormalStream | None):
        self.field = field_ned_T
        self.noise = _noise(stream, dt, MAG_NOISE_DENSITY, MAG_BIAS_RW, MAG_BIAS_TAU_S)

    def sample(self, q_NB) -> list[float]:
        m = list(rot_n2b(*q_NB, *self.field))
        return m if self.noise is None else self.noise.apply(m)


class Barometer:
    """ISA static pressure (Pa) and temperature (K) at the vehicle's altitude MSL, every ``dt`` s."""

    def __init__(self, dt: float, stream: NormalStream | None):
        self.noise = _noise(stream, dt, BARO_NOISE_DENSITY, BARO_BIAS_RW, BARO_BIAS_TAU_S, n=1)

    def sample(self, alt_msl_m: float) -> tuple[float, float]:
        t_k, p_pa, _ = isa(alt_msl_m)
        if self.noise is not None:
            p_pa = self.noise.apply((p_pa,))[0]
        return p_pa, t_k


class Airspeed:
    """Pitot-static differential pressure along the pitot axis, Pa: 0.5 rho u |u| (signed)."""

    def __init__(self, dt: float, stream: NormalStream | None):
        self.noise = _noise(stream, dt, DIFF_NOISE_DENSITY, DIFF_BIAS_RW, DIFF_BIAS_TAU_S, n=1)

    def sample(self, u_axis_m_s: float, rho_kg_m3: float) -> float:
        q = 0.5 * rho_kg_m3 * u_axis_m_s * abs(u_axis_m_s)
        return q if self.noise is None else self.noise.apply((q,))[0]


@dataclass(frozen=True)
class Home:
    """Geodetic position of the NED origin: degrees, metres above mean sea level."""
    lat_deg: float
    lon_deg: float
    alt_msl_m: float

    def geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Flat-earth (tangent plane) NED -> (lat deg, lon deg, alt m MSL), WGS-84 radii at home."""
        s = math.sin(math.radians(self.lat_deg))
        d = 1.0 - _WGS84_E2 * s * s
        r_meridian = _WGS84_A_M * (1.0 - _WGS84_E2) / d ** 1.5
        r_normal = _WGS84_A_M / math.sqrt(d)
        lat = self.lat_deg + math.degrees(north_m / r_meridian)
        lon = self.lon_deg + math.degrees(east_m / (r_normal * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_msl_m - down_m


@dataclass(frozen=True)
class GpsFix:
    """A GPS solution: measurement time (sim µs), lat/lon deg, alt m MSL, velocity NED m/s."""
    t_us: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    vel_ned_m_s: tuple[float, float, float]


class Gps:
    """GPS receiver: truth recorded every exchange, a fix every ``dt`` s measured ``delay`` earlier."""

    def __init__(self, home: Home, dt: float, delay_s: float, exchange_period_s: float,
                 stream: NormalStream | None):
        self.home = home
        self.history: deque = deque(maxlen=round(delay_s / exchange_period_s) + 1)
        self.pos_noise = _noise(stream, dt, GPS_POS_NOISE_DENSITY, GPS_BIAS_RW, GPS_BIAS_TAU_S)
        self.vel_noise = _noise(stream, dt, GPS_VEL_NOISE_DENSITY, (0.0, 0.0, 0.0), GPS_BIAS_TAU_S)

    def record(self, t_us: int, pos_ned, vel_ned) -> None:
        self.history.append((t_us, pos_ned, vel_ned))

    def sample(self) -> GpsFix | None:
        """The fix measured one delay ago (None until that much time has been recorded)."""
        if len(self.history) < self.history.maxlen:
            return None
        t_us, pos, vel = self.history[0]
        if self.pos_noise is not None:
            pos = self.pos_noise.apply(pos)
            vel = self.vel_noise.apply(vel)
        lat, lon, alt = self.home.geodetic(*pos)
        return GpsFix(t_us, lat, lon, alt, (vel[0], vel[1], vel[2]))
