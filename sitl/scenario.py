"""Scenario files: parsing and validation, with one message naming the file, key and expectation.

A :class:`Scenario` is plain data (picklable, self-contained): the vehicle is a name or a
resolved path, so a run can be shipped to another process or machine as it is.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vehicle_models.errors import ConfigError

US_PER_S = 1_000_000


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


_TOP = {"vehicle", "duration_s", "physics_rate_hz", "log_rate_hz", "seed", "environment",
        "initial", "controller"}
_ENV = {"gravity_m_s2", "air_density_kg_m3", "wind_ned_m_s", "home_alt_msl_m"}
_INIT = {"position_ned_m", "euler_deg", "quaternion_wxyz", "velocity_ned_m_s", "rates_frd_rad_s",
         "on_ground", "actuators"}
_CTRL = {"kind", "commands", "trim"}
CONTROLLER_KINDS = ("open_loop",)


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


def load_scenario(path: str | Path) -> Scenario:
    """Parse and validate a scenario TOML (see README, *Scenario keys*)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(path, "", "scenario file not found") from None
    except IsADirectoryError:
        raise ConfigError(path, "", "a scenario file, got a directory") from None
    except UnicodeDecodeError:
        raise ConfigError(path, "", "a UTF-8 TOML text file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "", f"valid TOML ({e})") from None
    return parse_scenario(raw, path)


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
    ctrl.check_keys(_CTRL)
    kind = ctrl.string("kind", "open_loop")
    if kind not in CONTROLLER_KINDS:
        raise ctrl.err("kind", f"one of {', '.join(CONTROLLER_KINDS)}, got {kind!r}")
    trim = ctrl.string("trim", None)
    if trim not in (None, "hover"):
        raise ctrl.err("trim", f"\"hover\" or absent, got {trim!r}")

    return Scenario(
        path=str(path), vehicle=vehicle, duration_s=duration, physics_rate_hz=phys,
        log_rate_hz=log, seed=r.integer("seed", 0, 0),
        gravity_m_s2=env.number("gravity_m_s2", 9.80665, 0.0, 100.0),
        air_density_kg_m3=env.number("air_density_kg_m3", None, 0.0, 10.0),
        wind_ned_m_s=env.vector("wind_ned_m_s", (0.0, 0.0, 0.0), 3),
        home_alt_msl_m=env.number("home_alt_msl_m", 0.0, -500.0, 9000.0),
        position_ned_m=init.vector("position_ned_m", (0.0, 0.0, -100.0), 3),
        euler_deg=None if quat is not None else init.vector("euler_deg", (0.0, 90.0, 0.0), 3),
        quaternion_wxyz=quat,
        velocity_ned_m_s=init.vector("velocity_ned_m_s", (0.0, 0.0, 0.0), 3),
        rates_frd_rad_s=init.vector("rates_frd_rad_s", (0.0, 0.0, 0.0), 3),
        on_ground=init.boolean("on_ground", False),
        initial_actuators=init.number_table("actuators"),
        controller_kind=kind, commands=ctrl.number_table("commands"), trim=trim,
    )


def check_against_vehicle(sc: Scenario, actuators) -> None:
    """Actuator names and command ranges, once the vehicle is known."""
    by_name = {a.name: a for a in actuators}
    names = ", ".join(by_name)
    for table, values in (("controller.commands", sc.commands), ("initial.actuators", sc.initial_actuators)):
        for k, v in values.items():
            a = by_name.get(k)
            if a is None:
                raise ConfigError(sc.path, f"{table}.{k}", f"an actuator of this vehicle ({names})")
            if not a.cmd_min <= v <= a.cmd_max:
                raise ConfigError(sc.path, f"{table}.{k}", f"a command in [{a.cmd_min:g}, {a.cmd_max:g}], got {v:g}")
