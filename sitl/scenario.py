"""Scenario files: parsing and validation, with one message naming the file, key and expectation.

A :class:`Scenario` is plain data (picklable, self-contained): the vehicle is a name or a
resolved path, so a run can be shipped to another process or machine as it is.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vehicle_models.errors import ConfigError, read_toml

US_PER_S = 1_000_000

# PX4's default SITL home (Zurich), as its simulators use when PX4_HOME_LAT/LON are not set
PX4_DEFAULT_HOME_LAT_DEG = 47.397742
PX4_DEFAULT_HOME_LON_DEG = 8.545594
TCP_BASE_PORT = 4560                # PX4 simulator_mavlink: 4560 + instance
ARDUPILOT_JSON_BASE_PORT = 9002     # ArduPilot SIM_JSON.h control_port; SITL adds 10 x instance
UDP_BASE_PORT = 14560               # PX4 simulator_mavlink start -u (default port) + instance
SENSORS = ("imu", "mag", "baro", "airspeed", "gps")


@dataclass(frozen=True)
class ExternalConfig:
    """``[controller] kind = "external"``: an autopilot over PX4's simulator MAVLink interface
    (``protocol = "px4"``) or ArduPilot's JSON SITL backend (``protocol = "ardupilot"``: UDP, we
    listen on 9002 + 10 x instance, one exchange per physics frame of ``exchange_rate_hz``)."""
    protocol: str = "px4"                   # "px4" or "ardupilot"
    transport: str = "tcp"                  # "tcp": listen, PX4 connects; "udp": send to PX4's port
    host: str = "127.0.0.1"                 # TCP: address to listen on; UDP: PX4's address
    port: int = TCP_BASE_PORT               # resolved: base + instance unless given
    instance: int = 0                       # px4 -i N
    exchange_rate_hz: int = 250             # HIL_SENSOR / HIL_ACTUATOR_CONTROLS lockstep rate
    speed_factor: float = 1.0               # wall-clock pacing: simulated s per wall s
    max_speed: bool = False                 # no pacing at all
    reply_timeout_s: float = 1.0            # wall time to wait for one HIL_ACTUATOR_CONTROLS
    max_timeouts: int = 5                   # consecutive reply timeouts before the run fails
    connect_timeout_s: float = 60.0         # wall time to wait for PX4 to connect at the start
    boot_timeout_s: float = 60.0            # wall time in freewheel before HIL_ACTUATOR_CONTROLS must come
    gps_delay_s: float = 0.12               # GPS measurement delay (Gazebo-classic: 120 ms)
    noise: tuple[str, ...] = SENSORS        # sensors with noise on


@dataclass(frozen=True)
class BuiltinConfig:
    """``[controller] kind = "builtin"``: the vehicle's reference controller and its setpoints.

    Each setpoint is a number or ``((t_s, value), ...)`` pairs (linear between, held after).
    """
    speed_m_s: float | tuple = 0.0
    altitude_m: float | tuple = 100.0
    heading_deg: float | tuple = 0.0
    control_rate_hz: int = 250
    from_trim: bool = True       # start on the trim corridor at the first setpoints


@dataclass(frozen=True)
class DisturbanceConfig:
    """``[environment.turbulence]``, ``[[environment.gust]]`` and ``environment.shear_alpha``
    (:mod:`sitl.disturbances.turbulence`)."""
    intensity: str | None = None                    # "light", "moderate", "severe" (MIL-F-8785C W20)
    w20_m_s: float | None = None                    # the wind at 20 ft instead of an intensity
    sigma_m_s: tuple[float, float, float] | None = None     # explicit intensities (u, v, w)
    scale_m: tuple[float, float, float] | None = None       # explicit scale lengths (u, v, w)
    min_airspeed_m_s: float = 5.0
    angular: bool = True                            # the p, q, r components too
    gusts: tuple[tuple[float, float, float, tuple[float, float, float]], ...] = ()
    shear_alpha: float | None = None
    shear_ref_m: float = 10.0

    @property
    def turbulent(self) -> bool:
        return self.intensity is not None or self.w20_m_s is not None or self.sigma_m_s is not None

    @property
    def any(self) -> bool:
        return self.turbulent or bool(self.gusts) or self.shear_alpha is not None


@dataclass(frozen=True)
class Criteria:
    """``[criteria]``: what ``ok`` in the summary requires besides a completed run."""
    max_altitude_error_m: float | None = None
    max_altitude_lost_m: float | None = None
    max_sideslip_deg: float | None = None
    paper_tolerance: float | None = None    # tilt-wing transitions: time, distance, energy vs Table 2
    require_transition: bool = False


@dataclass(frozen=True)
class Scenario:
    path: str
    vehicle: str                                   # built-in name or absolute path to a TOML
    duration_s: float = 10.0
    physics_rate_hz: int = 1000
    log_rate_hz: int = 50
    seed: int = 0
    gravity_m_s2: float = 9.80665
    air_density_kg_m3: float | None = None
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home_alt_msl_m: float = 0.0
    home_lat_deg: float = PX4_DEFAULT_HOME_LAT_DEG
    home_lon_deg: float = PX4_DEFAULT_HOME_LON_DEG
    position_ned_m: tuple[float, float, float] = (0.0, 0.0, -100.0)
    euler_deg: tuple[float, float, float] | None = (0.0, 90.0, 0.0)
    quaternion_wxyz: tuple[float, float, float, float] | None = None
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rates_frd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    on_ground: bool = False
    initial_actuators: dict[str, float] = field(default_factory=dict)
    controller_kind: str = "open_loop"
    commands: dict[str, float] = field(default_factory=dict)
    trim: str | None = None                        # "hover": open-loop commands from a hover trim
    external: ExternalConfig | None = None         # kind "external"
    builtin: BuiltinConfig | None = None           # kind "builtin"
    criteria: Criteria = field(default_factory=Criteria)
    disturbances: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    faults: tuple = ()                             # sitl.disturbances.faults.Fault, by time
    checks: tuple = ()                             # [[assert]]: sitl.ci.checks.Check (parsed)


_TOP = {"vehicle", "duration_s", "physics_rate_hz", "log_rate_hz", "seed", "environment",
        "initial", "controller", "criteria", "faults", "assert"}
_FAULT = {"t_s", "unit", "type", "instance", "thrust_fraction", "position", "resistance_factor", "bias", "scale",
          "sigma", "delay_s"}
_ENV = {"gravity_m_s2", "air_density_kg_m3", "wind_ned_m_s", "home_alt_msl_m", "home_lat_deg", "home_lon_deg",
        "turbulence", "gust", "shear_alpha", "shear_ref_m"}
_TURB = {"intensity", "w20_m_s", "sigma_m_s", "scale_m", "min_airspeed_m_s", "angular"}
_GUST = {"t0_s", "amplitude_m_s", "half_length_s", "direction_ned"}
_INIT = {"position_ned_m", "euler_deg", "quaternion_wxyz", "velocity_ned_m_s", "rates_frd_rad_s",
         "on_ground", "actuators", "from_trim"}
_CTRL_OPEN = {"kind", "commands", "trim"}
_CTRL_EXTERNAL = {"kind", "protocol", "transport", "host", "port", "instance", "exchange_rate_hz", "speed_factor",
                  "max_speed", "reply_timeout_s", "max_timeouts", "connect_timeout_s", "boot_timeout_s",
                  "gps_delay_s", "noise"}
_CTRL_BUILTIN = {"kind", "speed_m_s", "altitude_m", "heading_deg", "control_rate_hz"}
_CRITERIA_LIMITS = ("max_altitude_error_m", "max_altitude_lost_m", "max_sideslip_deg", "paper_tolerance")
_INTENSITIES = ("light", "moderate", "severe")
_CRITERIA = {*_CRITERIA_LIMITS, "require_transition", "calm_air_only", *_INTENSITIES}
_CRITERIA_WEATHER = {*_CRITERIA_LIMITS, "not_judged"}
CONTROLLER_KINDS = ("open_loop", "external", "builtin")


class _Reader:
    def __init__(self, path: Path, table: dict, prefix: str = ""):
        self.path, self.t, self.prefix = path, table, prefix

    def err(self, key: str, expected: str) -> ConfigError:
        return ConfigError(self.path, self.prefix + key, expected)

    def check_keys(self, allowed: set[str]) -> None:
        for k in self.t:
            if k not in allowed:
                raise self.err(k, f"a known key (one of {', '.join(sorted(allowed))})")

    def sub(self, key: str) -> "_Reader":
        v = self.t.get(key, {})
        if not isinstance(v, dict):
            raise self.err(key, "a table")
        return _Reader(self.path, v, f"{self.prefix}{key}.")

    def number(self, key: str, default: float | None, lo: float = -math.inf, hi: float = math.inf,
               strict_lo: bool = False) -> float | None:
        if key not in self.t:
            return default
        v = self.t[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(key, f"a finite number, got {v!r}")
        if v < lo or v > hi or (strict_lo and v <= lo):
            lo_s = f"> {lo}" if strict_lo else f">= {lo}"
            raise self.err(key, f"a number {lo_s} and <= {hi}, got {v!r}")
        return float(v)

    def integer(self, key: str, default: int, lo: int) -> int:
        if key not in self.t:
            return default
        v = self.t[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise self.err(key, f"an integer >= {lo}, got {v!r}")
        return v

    def vector(self, key: str, default: tuple | None, n: int) -> tuple | None:
        if key not in self.t:
            return default
        v = self.t[key]
        if (not isinstance(v, list) or len(v) != n
                or not all(isinstance(e, (int, float)) and not isinstance(e, bool) and math.isfinite(e) for e in v)):
            raise self.err(key, f"a list of {n} finite numbers, got {v!r}")
        return tuple(float(e) for e in v)

    def boolean(self, key: str, default: bool) -> bool:
        v = self.t.get(key, default)
        if not isinstance(v, bool):
            raise self.err(key, f"true or false, got {v!r}")
        return v

    def string(self, key: str, default: str | None) -> str | None:
        v = self.t.get(key, default)
        if v is not None and not isinstance(v, str):
            raise self.err(key, f"a string, got {v!r}")
        return v

    def number_table(self, key: str) -> dict[str, float]:
        v = self.t.get(key, {})
        if not isinstance(v, dict):
            raise self.err(key, "a table of name = number")
        out = {}
        for name, val in v.items():
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise self.err(f"{key}.{name}", f"a finite number, got {val!r}")
            out[name] = float(val)
        return out


def load_scenario(path: str | Path, overrides: dict[str, Any] | None = None) -> Scenario:
    """Parse and validate a scenario TOML (see README, *Scenario keys*); ``overrides`` set dotted
    keys (``{"controller.speed_m_s": 20}``) before validation, as ``vtol-sitl run --set`` does."""
    path = Path(path)
    return parse_with_overrides(read_toml(path, "scenario"), path, overrides, "vtol-sitl run")


def parse_with_overrides(raw: dict[str, Any], path: Path, overrides: dict[str, Any] | None, command: str) -> Scenario:
    """:func:`parse_scenario` of ``raw`` with dotted ``overrides`` set first; an error in an
    overridden key names ``COMMAND --set KEY``."""
    for key, value in (overrides or {}).items():
        table = raw
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = table.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{command} --set", key, f"a key inside a table, but {part!r} is a value")
            table = nxt
        table[parts[-1]] = value
    try:
        return parse_scenario(raw, path)
    except ConfigError as e:
        hit = overrides and (e.key in overrides or e.key.split("[")[0].split(".")[0] in overrides)
        if hit:       # the value came from the command line: say so
            raise ConfigError(f"{command} --set {e.key}", "", e.expected) from None
        raise


def parse_override(text: str, command: str = "vtol-sitl run") -> tuple[str, Any]:
    """``KEY=VALUE`` with a TOML value (``20``, ``[1, 2, 0]``, ``"hover"``; a bare word is a string)."""
    import tomllib
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or not all(p and all(c.isalnum() or c == "_" for c in p) for p in key.split(".")):
        raise ConfigError(command, "--set", f"KEY=VALUE with a dotted scenario key, got {text!r}")
    try:
        return key, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value.strip()


def parse_scenario(raw: dict[str, Any], path: Path) -> Scenario:
    r = _Reader(path, raw)
    r.check_keys(_TOP)
    vehicle = r.string("vehicle", "tailsitter")
    if vehicle not in ("tailsitter", "tiltwing"):
        p = Path(vehicle)
        if not p.is_absolute():
            p = (path.parent / p).resolve()
        if not p.is_file():
            raise r.err("vehicle", f"a built-in vehicle (tailsitter, tiltwing) or an existing vehicle .toml file, got {vehicle!r}")
        vehicle = str(p)
    phys = r.integer("physics_rate_hz", 1000, 1)
    if US_PER_S % phys:
        raise r.err("physics_rate_hz", f"a rate that divides 1000000 (a whole number of microseconds per step), got {phys}")
    log = r.integer("log_rate_hz", 50, 1)
    if log > phys or phys % log:
        raise r.err("log_rate_hz", f"a divisor of physics_rate_hz ({phys}), got {log}")
    duration = r.number("duration_s", 10.0, 0.0, 1e7, strict_lo=True)
    if duration * phys < 1.0:
        raise r.err("duration_s", f"at least one physics step ({1.0 / phys:g} s at physics_rate_hz {phys}), "
                                  f"got {duration:g}")

    env = r.sub("environment")
    env.check_keys(_ENV)
    init = r.sub("initial")
    init.check_keys(_INIT)
    if "euler_deg" in init.t and "quaternion_wxyz" in init.t:
        raise init.err("quaternion_wxyz", "either euler_deg or quaternion_wxyz, not both")
    quat = init.vector("quaternion_wxyz", None, 4)
    if quat is not None and not (0.5 < math.sqrt(sum(c * c for c in quat)) < 2.0):
        raise init.err("quaternion_wxyz", f"a unit quaternion [w, x, y, z], got norm {math.sqrt(sum(c * c for c in quat)):.3g}")
    ctrl = r.sub("controller")
    kind = ctrl.string("kind", "open_loop")
    if kind not in CONTROLLER_KINDS:
        raise ctrl.err("kind", f"one of {', '.join(CONTROLLER_KINDS)}, got {kind!r}")
    ctrl.check_keys({"external": _CTRL_EXTERNAL, "builtin": _CTRL_BUILTIN}.get(kind, _CTRL_OPEN))
    if "from_trim" in init.t and kind != "builtin":
        raise init.err("from_trim", "only with [controller] kind = \"builtin\"")
    trim = ctrl.string("trim", None)
    if trim not in (None, "hover"):
        raise ctrl.err("trim", f"\"hover\" or absent, got {trim!r}")
    external = _external(ctrl, phys) if kind == "external" else None
    builtin = _builtin(ctrl, init, phys) if kind == "builtin" else None
    crit = r.sub("criteria")
    crit.check_keys(_CRITERIA)
    if crit.t and kind != "builtin":
        # they measure the built-in controller's tracking of its setpoints: elsewhere they would
        # be silently ignored and a run could pass that nothing checked
        raise ConfigError(path, f"criteria.{next(iter(crit.t))}", f"no [criteria] with controller kind "
                          f"\"{kind}\" (they measure how the built-in controller tracks its setpoints)")
    disturbances = _disturbances(env)
    wind = env.vector("wind_ned_m_s", (0.0, 0.0, 0.0), 3)
    criteria = _criteria(crit, disturbances, calm=not disturbances.any and not any(wind))
    if any("paper_tolerance" in t for t in (crit.t, *(crit.t.get(n, {}) for n in _INTENSITIES))):
        from vehicle_models import vehicle_kind
        if vehicle_kind(vehicle, str(path)) != "tiltwing":
            raise ConfigError(path, "criteria.paper_tolerance", "a tilt-wing scenario (the paper's Table 2 has "
                              "figures for the tilt-wing's 0->30 and 30->0 m/s transitions only)")
    # PX4's simulators take home from PX4_HOME_LAT/LON/ALT; the scenario's own keys win
    home = {}
    for key, var, default, lo, hi in (("home_lat_deg", "PX4_HOME_LAT", PX4_DEFAULT_HOME_LAT_DEG, -90.0, 90.0),
                                      ("home_lon_deg", "PX4_HOME_LON", PX4_DEFAULT_HOME_LON_DEG, -180.0, 180.0),
                                      ("home_alt_msl_m", "PX4_HOME_ALT", 0.0, -500.0, 9000.0)):
        from_env = _env_number(path, var) if external and key not in env.t else None
        if from_env is not None and not lo <= from_env <= hi:
            raise ConfigError(path, f"${var}", f"a number in [{lo:g}, {hi:g}], got {from_env:g}")
        home[key] = env.number(key, default if from_env is None else from_env, lo, hi)

    faults = _faults(r)
    for f in faults:
        if f.unit.startswith("sensor_") and external and external.protocol == "ardupilot":
            raise ConfigError(path, "faults.unit", f"a fault of the physics (motor, servo, battery) with ArduPilot: "
                              f"its SITL makes its own sensors from the JSON state (its SIM_* failure parameters, "
                              f"e.g. SIM_GPS_DISABLE 1, fail them), got {f.unit}")
        if f.unit.startswith("sensor_") and not external:
            raise ConfigError(path, "faults.unit", f"a fault of the physics (motor, servo, battery) with this "
                              f"controller: {f.unit} acts on the sensors an external autopilot reads (the "
                              f"{kind} controller flies the true state)")
    return Scenario(
        disturbances=disturbances, faults=faults, checks=tuple(_checks(r)),
        path=str(path), vehicle=vehicle, duration_s=duration, physics_rate_hz=phys,
        log_rate_hz=log, seed=r.integer("seed", 0, 0),
        gravity_m_s2=env.number("gravity_m_s2", 9.80665, 0.0, 100.0),
        air_density_kg_m3=env.number("air_density_kg_m3", None, 0.0, 10.0),
        wind_ned_m_s=env.vector("wind_ned_m_s", (0.0, 0.0, 0.0), 3),
        home_alt_msl_m=home["home_alt_msl_m"], home_lat_deg=home["home_lat_deg"],
        home_lon_deg=home["home_lon_deg"],
        position_ned_m=init.vector("position_ned_m", (0.0, 0.0, -100.0), 3),
        euler_deg=None if quat is not None else init.vector("euler_deg", (0.0, 90.0, 0.0), 3),
        quaternion_wxyz=quat,
        velocity_ned_m_s=init.vector("velocity_ned_m_s", (0.0, 0.0, 0.0), 3),
        rates_frd_rad_s=init.vector("rates_frd_rad_s", (0.0, 0.0, 0.0), 3),
        on_ground=init.boolean("on_ground", False),
        initial_actuators=init.number_table("actuators"),
        controller_kind=kind, commands=ctrl.number_table("commands"), trim=trim, external=external,
        builtin=builtin, criteria=criteria,
    )


def _setpoint(ctrl: _Reader, key: str, default: float, lo: float, hi: float):
    """A number, or ``[[t_s, value], ...]`` with increasing times, each value in [lo, hi]."""
    v = ctrl.t.get(key, default)
    expected = f"a number in [{lo:g}, {hi:g}] or a list of [time_s, value] pairs with increasing times"
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ctrl.err(key, f"{expected}, got {v!r}")
        return float(v)
    ok = (isinstance(v, list) and v and all(
        isinstance(p, list) and len(p) == 2
        and all(isinstance(e, (int, float)) and not isinstance(e, bool) and math.isfinite(e) for e in p)
        for p in v))
    if not ok or any(not lo <= p[1] <= hi for p in v) or any(b[0] <= a[0] for a, b in zip(v, v[1:])):
        raise ctrl.err(key, f"{expected}, got {v!r}")
    return tuple((float(a), float(b)) for a, b in v)


def _builtin(ctrl: _Reader, init: _Reader, physics_rate_hz: int) -> BuiltinConfig:
    """The ``[controller]`` keys of kind "builtin" (see README, *Built-in controller*)."""
    rate = ctrl.integer("control_rate_hz", 250, 1)
    if physics_rate_hz % rate:
        raise ctrl.err("control_rate_hz", f"a divisor of physics_rate_hz ({physics_rate_hz}), got {rate}")
    return BuiltinConfig(
        speed_m_s=_setpoint(ctrl, "speed_m_s", 0.0, 0.0, 100.0),
        altitude_m=_setpoint(ctrl, "altitude_m", 100.0, -500.0, 10000.0),
        heading_deg=_setpoint(ctrl, "heading_deg", 0.0, -3600.0, 3600.0),
        control_rate_hz=rate, from_trim=init.boolean("from_trim", True))


def _checks(r: _Reader) -> list:
    from .ci.checks import parse_checks
    return parse_checks(r.t.get("assert"), r.path)


def _faults(r: _Reader) -> tuple:
    """``[[faults]]`` (:mod:`sitl.disturbances.faults`)."""
    from .disturbances.faults import SENSOR_UNITS, TYPES, UNITS, Fault
    raw = r.t.get("faults", [])
    if not isinstance(raw, list) or not all(isinstance(f, dict) for f in raw):
        raise r.err("faults", "an array of tables ([[faults]])")
    out = []
    for i, fr in enumerate(raw):
        f = _Reader(r.path, fr, f"faults[{i}].")
        f.check_keys(_FAULT)
        unit = f.string("unit", None)
        if unit in SENSOR_UNITS:
            out.append(_sensor_fault(f, unit))
            continue
        if unit not in UNITS:
            raise f.err("unit", f"one of {', '.join(UNITS + SENSOR_UNITS)}, got {unit!r}")
        ftype = f.string("type", None)
        if ftype not in TYPES[unit]:
            raise f.err("type", f"for a {unit}: one of {', '.join(TYPES[unit])}, got {ftype!r}")
        inst = f.string("instance", None)
        if unit in ("motor", "servo") and inst is None:
            raise f.err("instance", f"the {unit}'s actuator name")
        frac = f.number("thrust_fraction", None, 0.0, 1.0)
        rfac = f.number("resistance_factor", None, 0.0, 1000.0, strict_lo=True)
        if ftype == "wrong" and unit == "motor" and frac is None:
            raise f.err("thrust_fraction", "the degraded motor's thrust fraction, 0..1")
        if ftype == "wrong" and unit == "battery" and rfac is None:
            raise f.err("resistance_factor", "the sagging pack's internal resistance factor, > 0")
        if ftype == "wrong" and unit == "servo" and "position" not in f.t:
            raise f.err("position", "the jammed servo's normalised command")
        out.append(Fault(f.number("t_s", 0.0, 0.0), unit, ftype, inst, frac, f.number("position", None),
                         rfac))
    return tuple(sorted(out, key=lambda x: x.t_s))


def _sensor_fault(f: _Reader, unit: str):
    from .disturbances.faults import Fault
    from .disturbances.sensor_faults import SENSOR_TYPES, check_sensor_fault
    ftype = f.string("type", None)
    if ftype not in SENSOR_TYPES:
        raise f.err("type", f"for a {unit}: one of {', '.join(SENSOR_TYPES)}, got {ftype!r}")
    for key in ("instance", "thrust_fraction", "position", "resistance_factor"):
        if key in f.t:
            raise f.err(key, "not a key of a sensor fault (bias, scale, sigma, delay_s)")
    bias = f.t.get("bias")
    if bias is not None:
        ok = (isinstance(bias, (int, float)) and not isinstance(bias, bool) and math.isfinite(bias)) or (
            isinstance(bias, list) and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                           and math.isfinite(c) for c in bias))
        if not ok:
            raise f.err("bias", f"a finite number or a list of them, got {bias!r}")
        bias = float(bias) if not isinstance(bias, list) else tuple(float(c) for c in bias)
    fault = Fault(f.number("t_s", 0.0, 0.0), unit, ftype, bias=bias, scale=f.number("scale", None, -1e6, 1e6),
                  sigma=f.number("sigma", None, 0.0, 1e9), delay_s=f.number("delay_s", None, 0.0, 2.0))
    why = check_sensor_fault(fault)
    if why is not None:
        key, _, expected = why.partition(": ")
        raise f.err(key, expected)
    return fault


def _criteria(crit: _Reader, d: DisturbanceConfig, calm: bool) -> Criteria:
    """``[criteria]`` for the scenario's weather.  ``calm_air_only`` names limits judged in calm air
    only (no steady wind, turbulence, gust or shear: the paper's Table 2 ground distance cannot
    hold in a wind); ``[criteria.light]``, ``.moderate``, ``.severe`` replace limits in that
    MIL-F-8785C turbulence intensity (``not_judged``: limits that intensity does not judge)."""
    lim = {"max_altitude_error_m": (0.0, math.inf), "max_altitude_lost_m": (0.0, math.inf),
           "max_sideslip_deg": (0.0, math.inf), "paper_tolerance": (0.0, 10.0)}
    vals = {k: crit.number(k, None, *lim[k]) for k in _CRITERIA_LIMITS}
    calm_only = crit.t.get("calm_air_only", [])
    if not isinstance(calm_only, list) or any(k not in _CRITERIA_LIMITS for k in calm_only):
        raise crit.err("calm_air_only", f"a list of limits ({', '.join(_CRITERIA_LIMITS)}), got {calm_only!r}")
    for name in _INTENSITIES:
        w = crit.sub(name)
        w.check_keys(_CRITERIA_WEATHER)
        nj = w.t.get("not_judged", [])
        if not isinstance(nj, list) or any(k not in _CRITERIA_LIMITS for k in nj):
            raise w.err("not_judged", f"a list of limits ({', '.join(_CRITERIA_LIMITS)}), got {nj!r}")
        over = {k: w.number(k, None, *lim[k]) for k in _CRITERIA_LIMITS if k in w.t}
        if d.intensity == name:
            vals.update(over)
            vals.update(dict.fromkeys(nj))
    if not calm:
        vals.update(dict.fromkeys(calm_only))
    return Criteria(**vals, require_transition=crit.boolean("require_transition", False))


def _disturbances(env: _Reader) -> DisturbanceConfig:
    """``[environment.turbulence]``, ``[[environment.gust]]``, ``environment.shear_alpha``."""
    t = env.sub("turbulence")
    t.check_keys(_TURB)
    given = [k for k in ("intensity", "w20_m_s", "sigma_m_s") if k in t.t]
    if len(given) > 1:
        raise t.err(given[1], f"one of intensity, w20_m_s or sigma_m_s, not {' and '.join(given)}")
    intensity = t.string("intensity", None)
    if intensity not in (None, "light", "moderate", "severe"):
        raise t.err("intensity", f"\"light\", \"moderate\" or \"severe\", got {intensity!r}")
    sigma = t.vector("sigma_m_s", None, 3)
    if sigma is not None and min(sigma) < 0.0:
        raise t.err("sigma_m_s", f"three intensities >= 0 m/s, got {list(sigma)}")
    scale = t.vector("scale_m", None, 3)
    if scale is not None and min(scale) <= 0.0:
        raise t.err("scale_m", f"three scale lengths > 0 m, got {list(scale)}")
    gusts_raw = env.t.get("gust", [])
    if not isinstance(gusts_raw, list) or not all(isinstance(g, dict) for g in gusts_raw):
        raise env.err("gust", "an array of tables ([[environment.gust]])")
    gusts = []
    for i, graw in enumerate(gusts_raw):
        g = _Reader(env.path, graw, f"{env.prefix}gust[{i}].")
        g.check_keys(_GUST)
        d = g.vector("direction_ned", (0.0, 0.0, -1.0), 3)
        if math.hypot(*d) == 0.0:
            raise g.err("direction_ned", "a non-zero direction")
        gusts.append((g.number("t0_s", 0.0, 0.0), g.number("amplitude_m_s", 0.0, -100.0, 100.0),
                      g.number("half_length_s", 1.0, 0.0, 1000.0, strict_lo=True), d))
    return DisturbanceConfig(
        intensity=intensity, w20_m_s=t.number("w20_m_s", None, 0.0, 100.0), sigma_m_s=sigma, scale_m=scale,
        min_airspeed_m_s=t.number("min_airspeed_m_s", 5.0, 0.0, 100.0, strict_lo=True),
        angular=t.boolean("angular", True), gusts=tuple(gusts),
        shear_alpha=env.number("shear_alpha", None, 0.0, 1.0), shear_ref_m=env.number("shear_ref_m", 10.0, 0.0, 1000.0,
                                                                                    strict_lo=True))


def _env_number(path: Path, name: str) -> float | None:
    v = os.environ.get(name)
    if v is None or not v.strip():
        return None
    try:
        f = float(v)
    except ValueError:
        f = math.nan
    if not math.isfinite(f):
        raise ConfigError(path, f"${name}", f"a finite number, got {v!r}")
    return f


def _external(ctrl: _Reader, physics_rate_hz: int) -> ExternalConfig:
    """The ``[controller]`` keys of kind "external" (see README, *PX4 bridge*; docs/ardupilot.md)."""
    protocol = ctrl.string("protocol", "px4")
    if protocol not in ("px4", "ardupilot"):
        raise ctrl.err("protocol", f"\"px4\" or \"ardupilot\", got {protocol!r}")
    ardupilot = protocol == "ardupilot"
    transport = ctrl.string("transport", "udp" if ardupilot else "tcp")
    if transport not in ("tcp", "udp") or (ardupilot and transport != "udp"):
        raise ctrl.err("transport", "\"udp\" (ArduPilot's JSON backend)" if ardupilot else
                       f"\"tcp\" or \"udp\", got {transport!r}")
    instance = ctrl.integer("instance", 0, 0)
    base = ARDUPILOT_JSON_BASE_PORT if ardupilot else TCP_BASE_PORT if transport == "tcp" else UDP_BASE_PORT
    port = ctrl.integer("port", base + (10 if ardupilot else 1) * instance, 0)
    if port > 65535 or (transport == "udp" and port == 0 and not ardupilot):
        raise ctrl.err("port", f"a port in {'0' if transport == 'tcp' or ardupilot else '1'}..65535, got {port}")
    rate = ctrl.integer("exchange_rate_hz", physics_rate_hz if ardupilot else 250, 1)
    if physics_rate_hz % rate:
        raise ctrl.err("exchange_rate_hz", f"a divisor of physics_rate_hz ({physics_rate_hz}), got {rate}")
    if "speed_factor" in ctrl.t and ctrl.boolean("max_speed", False):
        raise ctrl.err("max_speed", "either speed_factor or max_speed = true, not both")
    env_speed = _env_number(Path(ctrl.path), "PX4_SIM_SPEED_FACTOR")
    if env_speed is not None and env_speed <= 0:
        raise ConfigError(ctrl.path, "$PX4_SIM_SPEED_FACTOR", f"a number > 0, got {env_speed:g}")
    noise_t = ctrl.sub("noise")
    noise_t.check_keys(set(SENSORS))
    return ExternalConfig(
        protocol=protocol, transport=transport, host=ctrl.string("host", "127.0.0.1"), port=port, instance=instance,
        exchange_rate_hz=rate,
        speed_factor=ctrl.number("speed_factor", env_speed or 1.0, 0.0, 1e6, strict_lo=True),
        max_speed=ctrl.boolean("max_speed", False),
        reply_timeout_s=ctrl.number("reply_timeout_s", 1.0, 0.0, 3600.0, strict_lo=True),
        max_timeouts=ctrl.integer("max_timeouts", 5, 1),
        connect_timeout_s=ctrl.number("connect_timeout_s", 60.0, 0.0, 86400.0, strict_lo=True),
        boot_timeout_s=ctrl.number("boot_timeout_s", 60.0, 0.0, 86400.0, strict_lo=True),
        gps_delay_s=ctrl.number("gps_delay_s", 0.12, 0.0, 2.0),
        noise=tuple(k for k in SENSORS if noise_t.boolean(k, True)),
    )


def check_against_vehicle(sc: Scenario, actuators) -> None:
    """Actuator names and command ranges, once the vehicle is known."""
    from .disturbances.faults import check_fault
    for i, f in enumerate(sc.faults):
        why = check_fault(f, actuators, sc.path)
        if why is not None:
            key, _, expected = why.partition(": ")
            raise ConfigError(sc.path, f"faults[{i}].{key}", expected)
    by_name = {a.name: a for a in actuators}
    names = ", ".join(by_name)
    for table, values in (("controller.commands", sc.commands), ("initial.actuators", sc.initial_actuators)):
        for k, v in values.items():
            a = by_name.get(k)
            if a is None:
                raise ConfigError(sc.path, f"{table}.{k}", f"an actuator of this vehicle ({names})")
            if not a.cmd_min <= v <= a.cmd_max:
                raise ConfigError(sc.path, f"{table}.{k}", f"a command in [{a.cmd_min:g}, {a.cmd_max:g}], got {v:g}")
