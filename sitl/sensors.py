"""Sensor models for the autopilot bridge: SI units in, SI units out (NED earth).

The inertial and magnetic sensors read in the autopilot's body frame ``A`` (its board), which is
the vehicle's FRD frame ``B`` unless the vehicle file says otherwise (a tailsitter's PX4 flies in
its hover frame): ``v_A = R(q_BA)^T v_B``, with ``q_BA`` the board's attitude in the vehicle.

Each sensor channel, sampled every ``dt`` seconds, adds white noise and a bias that follows a
first-order Gauss-Markov process, the model of PX4's Gazebo-classic plugins
(``gazebo_imu_plugin.cpp``)::

    sigma_d = density / sqrt(dt)                                   (white noise, per sample)
    bias <- exp(-dt/tau) bias + rw sqrt(tau/2 (1 - exp(-2 dt/tau))) N(0, 1)
    measured = true + bias + sigma_d N(0, 1)

so the bias has the steady-state standard deviation ``rw sqrt(tau/2)`` at any sample rate.

All random numbers come from one ``numpy.random.Generator`` (the run's, seeded from the
scenario seed) through :class:`NormalStream`, in a fixed order (IMU, magnetometer, barometer,
airspeed, GPS; per channel the bias deviate, then the white one), so a run is reproducible.
A sensor whose noise is off draws nothing.

The IMU, magnetometer, barometer and airspeed sensors are sampled together, once per lockstep
exchange, by one compiled function (:func:`sample_suite`, used through :class:`SensorSuite`):
the bridge's exchange rate is bounded by the Python work per exchange, and this was half of it.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from vehicle_models import state as S
from vehicle_models.atmosphere import isa, pressure_altitude_m
from vehicle_models.frames import rot_n2b
from vehicle_models.integrator import clip
from vehicle_models.jit import jit, jit_inline

# --- noise figures -------------------------------------------------------------------------
# IMU: ADIS16448, the defaults of PX4's Gazebo-classic gazebo_imu_plugin.
GYRO_NOISE_DENSITY = 3.394e-4        # rad/s/sqrt(Hz)
GYRO_BIAS_RW = 3.8785e-5             # rad/s^2/sqrt(Hz)
GYRO_BIAS_TAU_S = 1000.0
ACCEL_NOISE_DENSITY = 4.0e-3         # m/s^2/sqrt(Hz)
ACCEL_BIAS_RW = 6.0e-3               # m/s^3/sqrt(Hz)
ACCEL_BIAS_TAU_S = 300.0
# IMU ranges: what PX4's simulated IMU 0 stores (SimulatorMavlink.cpp: accel FIFO int16 counts of
# g/2048, +-16 g; gyro of 2000/32768 deg/s, +-2000 deg/s), where a real MEMS IMU saturates too;
# a larger reading would wrap around in PX4's int16 FIFO, so it is clipped here.
ACCEL_RANGE_M_S2 = 32767 * 9.80665 / 2048.0          # 15.9995 g
GYRO_RANGE_RAD_S = 32767 * math.radians(2000.0 / 32768.0)   # 1999.94 deg/s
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



# --- the noise table -----------------------------------------------------------------------
# one row per scalar channel; columns:
PHI, GAIN, WHITE, BIAS, ON = range(5)   # exp(-dt/tau), bias deviate gain, white sigma, bias, 1 = noisy
N_COLS = 5


def noise_rows(dt: float, density, bias_rw, tau_s, n: int, on: bool) -> np.ndarray:
    """Rows of the noise table for ``n`` channels sampled every ``dt`` s (module docstring).

    ``density`` (unit/sqrt(Hz)), ``bias_rw`` (unit/s/sqrt(Hz)) and ``tau_s`` are per-channel
    sequences or one value for all; ``on=False`` gives noise-free channels that draw nothing.
    """
    def per(v) -> np.ndarray:
        return np.full(n, float(v)) if np.isscalar(v) else np.asarray(v, dtype=float)

    rows = np.zeros((n, N_COLS))
    tau = per(tau_s)
    rows[:, PHI] = np.exp(-dt / tau)
    rows[:, GAIN] = per(bias_rw) * np.sqrt(0.5 * tau * (1.0 - rows[:, PHI] ** 2))
    rows[:, WHITE] = per(density) / math.sqrt(dt)
    rows[:, ON] = 1.0 if on else 0.0
    return rows


@jit_inline
def gauss_markov(noise: np.ndarray, row: int, n: int, v: np.ndarray, i0: int, z: np.ndarray, iz: int) -> int:
    """Add noise rows ``row..row+n`` to ``v[i0:i0+n]`` in place, updating their biases; deviates
    from ``z[iz:]``, two per channel (bias, then white).  Returns the next unused index of ``z``."""
    if noise[row, ON] == 0.0:
        return iz
    for k in range(n):
        r = row + k
        b = noise[r, PHI] * noise[r, BIAS] + noise[r, GAIN] * z[iz]
        noise[r, BIAS] = b
        v[i0 + k] += b + noise[r, WHITE] * z[iz + 1]
        iz += 2
    return iz


@jit
def apply_noise(noise: np.ndarray, v: np.ndarray, z: np.ndarray, iz: int) -> int:
    """:func:`gauss_markov` over all rows of ``noise`` and all of ``v`` (Python entry point)."""
    return gauss_markov(noise, 0, noise.shape[0], v, 0, z, iz)


class NormalStream:
    """Standard normal deviates from one Generator, drawn in blocks, handed out in order.

    ``z[i:]`` are the deviates not yet used; a compiled consumer reads them from there and
    returns the new ``i`` (:meth:`ensure` first guarantees it will not run out).
    """

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self.rng, self.block = rng, block
        self.z = np.empty(0)
        self.i = 0

    def ensure(self, n: int) -> None:
        if self.i + n > self.z.size:
            self.z = np.concatenate((self.z[self.i:], self.rng.standard_normal(max(self.block, n))))
            self.i = 0

    def take(self, n: int) -> np.ndarray:
        self.ensure(n)
        out = self.z[self.i:self.i + n]
        self.i += n
        return out


# --- the per-exchange sensors ----------------------------------------------------------------
# rows of the suite's noise table
ROW_ACCEL, ROW_GYRO, ROW_MAG, ROW_BARO, ROW_DIFF, SUITE_ROWS = 0, 3, 6, 9, 10, 11
SUITE_DEVIATES = 2 * SUITE_ROWS            # the most one sample_suite call draws
# the measurement vector (SI): the last value of every sensor, held between its samples
M_ACCEL, M_GYRO, M_MAG, M_PRESSURE, M_TEMPERATURE, M_DIFF_PRESSURE, M_PRESSURE_ALT, M_N = 0, 3, 6, 9, 10, 11, 12, 13
# bits of what one call sampled (the IMU every call)
SAMPLED_IMU, SAMPLED_MAG, SAMPLED_BARO, SAMPLED_DIFF = 1, 2, 4, 8
# rows of the schedule: (period µs, next due µs) of the slower sensors
SCHED_MAG, SCHED_BARO, SCHED_DIFF, SCHED_N = 0, 1, 2, 3
# the suite's one flat float64 array (one argument to the compiled code instead of five):
SU_FIELD = 0                              # 0..2  home WMM field, NED, tesla
SU_HOME_ALT = 3                           # altitude MSL of the NED origin, m
SU_BOARD_Q = 4                            # 4..7  q_BA: the autopilot's body frame A in the vehicle's B
SU_MEAS = 8                               # M_N measurements
SU_SCHED = SU_MEAS + M_N                  # SCHED_N x 2 (period, next), µs (exact below 2^53)
SU_NOISE = SU_SCHED + 2 * SCHED_N         # SUITE_ROWS x N_COLS noise table
SU_N = SU_NOISE + SUITE_ROWS * N_COLS


@jit_inline
def due(sched: np.ndarray, k: int, t_us: int) -> bool:
    """True once per period of row ``k`` of ``sched`` ((period, next due) rows, µs), without
    drift; a late call never bursts to catch up."""
    if t_us < sched[k, 1]:
        return False
    sched[k, 1] += sched[k, 0]
    if sched[k, 1] <= t_us:
        sched[k, 1] = t_us + sched[k, 0]
    return True


@jit_inline
def sample_suite(t_us: int, x: np.ndarray, out: np.ndarray, suite: np.ndarray, z: np.ndarray, iz: int
                 ) -> tuple[int, int]:
    """Sample the IMU and whichever of magnetometer, barometer and airspeed are due at ``t_us``
    into the suite's measurements (``SU_*``, ``M_*`` layouts); returns (next deviate index,
    ``SAMPLED_*`` bits).

    * accelerometer: the specific force at the IMU, ``out[OUT_SF_B]``, m/s^2;
      gyroscope: ``w_B``, rad/s; both in the board frame (``R(q_BA)^T v_B``) and saturating at
      their range (``ACCEL_RANGE_M_S2``, ``GYRO_RANGE_RAD_S``);
    * magnetometer: the home WMM field ``B_N`` rotated into the board, ``R(q_BA)^T R(q_NB)^T B_N``, tesla;
    * barometer: ISA static pressure (Pa) and temperature (K) at ``home_alt - down``, and the
      pressure altitude (m) of the measured pressure;
    * airspeed: pitot-static differential pressure along body x, ``0.5 rho u |u|`` (Pa, signed),
      ``u = V cos(alpha) cos(beta)`` the air-relative velocity's body-x component.
    """
    meas = suite[SU_MEAS:SU_MEAS + M_N]
    sched = suite[SU_SCHED:SU_NOISE].reshape((SCHED_N, 2))
    noise = suite[SU_NOISE:SU_N].reshape((SUITE_ROWS, N_COLS))
    bw, bx, by, bz = suite[SU_BOARD_Q], suite[SU_BOARD_Q + 1], suite[SU_BOARD_Q + 2], suite[SU_BOARD_Q + 3]
    meas[M_ACCEL], meas[M_ACCEL + 1], meas[M_ACCEL + 2] = rot_n2b(
        bw, bx, by, bz, out[S.OUT_SF_B], out[S.OUT_SF_B + 1], out[S.OUT_SF_B + 2])
    meas[M_GYRO], meas[M_GYRO + 1], meas[M_GYRO + 2] = rot_n2b(
        bw, bx, by, bz, x[S.I_W0], x[S.I_W0 + 1], x[S.I_W0 + 2])
    iz = gauss_markov(noise, ROW_ACCEL, 6, meas, M_ACCEL, z, iz)
    for k in range(3):
        meas[M_ACCEL + k] = clip(meas[M_ACCEL + k], -ACCEL_RANGE_M_S2, ACCEL_RANGE_M_S2)
        meas[M_GYRO + k] = clip(meas[M_GYRO + k], -GYRO_RANGE_RAD_S, GYRO_RANGE_RAD_S)
    sampled = SAMPLED_IMU
    if due(sched, SCHED_MAG, t_us):
        m0, m1, m2 = rot_n2b(x[S.I_Q0], x[S.I_Q0 + 1], x[S.I_Q0 + 2], x[S.I_Q0 + 3],
                             suite[SU_FIELD], suite[SU_FIELD + 1], suite[SU_FIELD + 2])
        meas[M_MAG], meas[M_MAG + 1], meas[M_MAG + 2] = rot_n2b(bw, bx, by, bz, m0, m1, m2)
        iz = gauss_markov(noise, ROW_MAG, 3, meas, M_MAG, z, iz)
        sampled |= SAMPLED_MAG
    if due(sched, SCHED_BARO, t_us):
        t_k, p_pa, _ = isa(suite[SU_HOME_ALT] - x[S.I_P0 + 2])
        meas[M_PRESSURE], meas[M_TEMPERATURE] = p_pa, t_k
        iz = gauss_markov(noise, ROW_BARO, 1, meas, M_PRESSURE, z, iz)
        meas[M_PRESSURE_ALT] = pressure_altitude_m(meas[M_PRESSURE])
        sampled |= SAMPLED_BARO
    if due(sched, SCHED_DIFF, t_us):
        u = out[S.OUT_AIRSPEED] * math.cos(out[S.OUT_ALPHA]) * math.cos(out[S.OUT_BETA])
        meas[M_DIFF_PRESSURE] = 0.5 * out[S.OUT_RHO] * u * abs(u)
        iz = gauss_markov(noise, ROW_DIFF, 1, meas, M_DIFF_PRESSURE, z, iz)
        sampled |= SAMPLED_DIFF
    return iz, sampled


@jit
def _sample_suite(t_us, x, out, suite, z, iz):
    return sample_suite(t_us, x, out, suite, z, iz)


class SensorSuite:
    """IMU every exchange; magnetometer, barometer and airspeed at their own periods.

    ``noise_on`` names the sensors with noise ("imu", "mag", "baro", "airspeed"); ``stream`` may be
    None when none has.  ``data`` is the flat array the compiled code works on (``SU_*``);
    ``meas``, ``sched`` and ``noise`` are views of it.  After :meth:`sample`, ``meas`` holds the
    latest value of every sensor.  ``board_q_BA``: the autopilot's body frame in the vehicle's
    (module docstring; identity: the vehicle's own FRD).
    """

    def __init__(self, field_ned_T: tuple[float, float, float], home_alt_msl_m: float, imu_dt_s: float,
                 mag_period_us: int, baro_period_us: int, diff_period_us: int,
                 stream: NormalStream | None, noise_on: tuple[str, ...] = (),
                 board_q_BA: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)):
        if stream is None and noise_on:
            raise ValueError("noisy sensors need a NormalStream")
        self.data = np.zeros(SU_N)
        self.data[SU_FIELD:SU_FIELD + 3] = field_ned_T
        self.data[SU_HOME_ALT] = home_alt_msl_m
        self.data[SU_BOARD_Q:SU_BOARD_Q + 4] = board_q_BA
        self.meas = self.data[SU_MEAS:SU_MEAS + M_N]
        self.sched = self.data[SU_SCHED:SU_NOISE].reshape(SCHED_N, 2)
        self.noise = self.data[SU_NOISE:SU_N].reshape(SUITE_ROWS, N_COLS)
        periods = (mag_period_us, baro_period_us, diff_period_us)
        self.sched[:, 0] = self.sched[:, 1] = periods
        mag_dt, baro_dt, diff_dt = (p * 1e-6 for p in periods)
        imu = "imu" in noise_on
        self.noise[:] = np.vstack([
            noise_rows(imu_dt_s, ACCEL_NOISE_DENSITY, ACCEL_BIAS_RW, ACCEL_BIAS_TAU_S, 3, imu),
            noise_rows(imu_dt_s, GYRO_NOISE_DENSITY, GYRO_BIAS_RW, GYRO_BIAS_TAU_S, 3, imu),
            noise_rows(mag_dt, MAG_NOISE_DENSITY, MAG_BIAS_RW, MAG_BIAS_TAU_S, 3, "mag" in noise_on),
            noise_rows(baro_dt, BARO_NOISE_DENSITY, BARO_BIAS_RW, BARO_BIAS_TAU_S, 1, "baro" in noise_on),
            noise_rows(diff_dt, DIFF_NOISE_DENSITY, DIFF_BIAS_RW, DIFF_BIAS_TAU_S, 1, "airspeed" in noise_on)])
        self.stream = stream
        self._no_deviates = np.zeros(0)

    def reset_schedules(self) -> None:
        """Slower sensors due again one period from time 0 (a new autopilot connection)."""
        self.sched[:, 1] = self.sched[:, 0]

    def sample(self, t_us: int, x: np.ndarray, out: np.ndarray) -> int:
        """Sample at ``t_us`` from the state ``x`` and the vehicle outputs ``out``; ``SAMPLED_*`` bits."""
        st = self.stream
        if st is None:
            return _sample_suite(t_us, x, out, self.data, self._no_deviates, 0)[1]
        st.ensure(SUITE_DEVIATES)
        st.i, sampled = _sample_suite(t_us, x, out, self.data, st.z, st.i)
        return sampled


def wmm_field_ned_T(lat_deg: float, lon_deg: float, alt_msl_m: float, decimal_year: float) -> tuple[float, float, float]:
    """Earth's main field (north, east, down), tesla, from the World Magnetic Model (pygeomag)."""
    from pygeomag import GeoMag

    r = GeoMag().calculate(glat=lat_deg, glon=lon_deg, alt=alt_msl_m / 1000.0, time=decimal_year,
                           allow_date_outside_lifespan=True)
    return r.x * 1e-9, r.y * 1e-9, r.z * 1e-9


@jit_inline
def flat_earth_geodetic(lat0_deg: float, lon0_deg: float, alt0_msl_m: float, north_m: float, east_m: float,
                        down_m: float) -> tuple[float, float, float]:
    """Flat-earth (tangent plane) NED about a home -> (lat deg, lon deg, alt m MSL), with the
    WGS-84 meridian and normal radii of curvature at the home latitude."""
    s = math.sin(math.radians(lat0_deg))
    d = 1.0 - _WGS84_E2 * s * s
    r_meridian = _WGS84_A_M * (1.0 - _WGS84_E2) / d ** 1.5
    r_normal = _WGS84_A_M / math.sqrt(d)
    lat = lat0_deg + math.degrees(north_m / r_meridian)
    lon = lon0_deg + math.degrees(east_m / (r_normal * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_msl_m - down_m


@dataclass(frozen=True)
class Home:
    """Geodetic position of the NED origin: degrees, metres above mean sea level."""
    lat_deg: float
    lon_deg: float
    alt_msl_m: float

    def geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """NED -> (lat deg, lon deg, alt m MSL): :func:`flat_earth_geodetic` about this home."""
        return flat_earth_geodetic(self.lat_deg, self.lon_deg, self.alt_msl_m, north_m, east_m, down_m)


@dataclass(frozen=True)
class GpsFix:
    """A GPS solution: measurement time (sim µs), lat/lon deg, alt m MSL, velocity NED m/s."""
    t_us: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    vel_ned_m_s: tuple[float, float, float]


class Gps:
    """GPS receiver: truth recorded every exchange, a fix every ``dt`` s measured ``delay`` earlier.

    The fix's position wanders with a Gauss-Markov bias and white noise; its velocity has white
    noise only (``GPS_*`` figures above).
    """

    def __init__(self, home: Home, dt: float, delay_s: float, exchange_period_s: float,
                 stream: NormalStream | None, max_extra_delay_s: float = 0.0):
        self.home = home
        self.period_s = exchange_period_s
        self.delay_steps = round(delay_s / exchange_period_s)
        self.history: deque = deque(maxlen=self.delay_steps + round(max_extra_delay_s / exchange_period_s) + 1)
        on = stream is not None
        self.stream = stream
        self.noise = np.vstack([noise_rows(dt, GPS_POS_NOISE_DENSITY, GPS_BIAS_RW, GPS_BIAS_TAU_S, 3, on),
                                noise_rows(dt, GPS_VEL_NOISE_DENSITY, 0.0, GPS_BIAS_TAU_S, 3, on)])

    def record(self, t_us: int, pos_vel_ned: list[float]) -> None:
        """The true position (m) and velocity (m/s), NED, at ``t_us``: six numbers."""
        self.history.append((t_us, pos_vel_ned))

    def sample(self, extra_delay_s: float = 0.0) -> GpsFix | None:
        """The fix measured one delay (plus ``extra_delay_s``, a delayed-GPS fault, at most the
        constructor's ``max_extra_delay_s``) ago; None until that much time has been recorded."""
        back = min(self.delay_steps + round(extra_delay_s / self.period_s), self.history.maxlen - 1)
        if len(self.history) <= back:
            return None
        t_us, pv = self.history[len(self.history) - 1 - back]
        if self.stream is not None:
            v = np.array(pv, dtype=float)
            st = self.stream
            st.ensure(2 * v.size)
            st.i = apply_noise(self.noise, v, st.z, st.i)
            pv = v.tolist()
        lat, lon, alt = self.home.geodetic(pv[0], pv[1], pv[2])
        return GpsFix(t_us, lat, lon, alt, (pv[3], pv[4], pv[5]))
