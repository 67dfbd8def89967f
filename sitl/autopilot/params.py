"""The built-in autopilot's parameters: PX4's names, units and meanings, so that a ground station or
a MAVSDK script reads and sets them as it does on PX4 (``MIS_TAKEOFF_ALT``, ``RTL_RETURN_ALT``,
``NAV_ACC_RAD``, the airspeeds, ``SYS_FAILURE_EN``, ...).

Defaults are PX4's (its ``parameters.json``), overridden by the value the project's PX4 airframe
of the vehicle sets where it sets one (``sitl/px4/airframes``: one place for a vehicle's airspeeds
and limits, whichever autopilot flies it).  Every parameter is used by the guidance layer or the
endpoint; the table says where.
"""
from __future__ import annotations

import math
import struct
import threading
import zlib
from dataclasses import dataclass

INT32, REAL32 = 6, 9            # MAV_PARAM_TYPE


@dataclass(frozen=True)
class ParamDef:
    name: str
    default: float
    kind: int               # MAV_PARAM_TYPE: INT32 or REAL32
    unit: str
    lo: float
    hi: float
    doc: str


P = ParamDef
PARAMS: tuple[ParamDef, ...] = (
    P("MIS_TAKEOFF_ALT", 2.5, REAL32, "m", 0.0, 1000.0, "take-off altitude above home (action takeoff)"),
    P("RTL_RETURN_ALT", 60.0, REAL32, "m", 0.0, 1000.0, "return altitude above home"),
    P("NAV_ACC_RAD", 10.0, REAL32, "m", 0.05, 200.0, "waypoint acceptance radius"),
    P("NAV_MC_ALT_RAD", 0.8, REAL32, "m", 0.05, 10.0, "altitude acceptance radius, multicopter"),
    P("NAV_FW_ALT_RAD", 10.0, REAL32, "m", 0.05, 200.0, "altitude acceptance radius, fixed-wing"),
    P("NAV_LOITER_RAD", 80.0, REAL32, "m", 25.0, 1000.0, "loiter radius, fixed-wing"),
    P("MPC_XY_CRUISE", 5.0, REAL32, "m/s", 0.5, 20.0, "horizontal speed in hover flight (capped by the vehicle)"),
    P("MPC_Z_VEL_MAX_UP", 3.0, REAL32, "m/s", 0.5, 8.0, "climb rate in hover flight"),
    P("MPC_Z_VEL_MAX_DN", 1.5, REAL32, "m/s", 0.5, 4.0, "descent rate in hover flight"),
    P("MPC_TKO_SPEED", 1.5, REAL32, "m/s", 1.0, 5.0, "take-off climb rate"),
    P("MPC_LAND_SPEED", 0.7, REAL32, "m/s", 0.6, 2.0, "landing descent rate, the last MPC_LAND_ALT2 m"),
    P("MPC_LAND_ALT2", 5.0, REAL32, "m", 0.0, 122.0, "height from which the landing is at MPC_LAND_SPEED"),
    P("MPC_LAND_ALT3", 1.0, REAL32, "m", 0.0, 122.0, "height from which the landing is at MPC_LAND_CRWL"),
    P("MPC_LAND_CRWL", 0.3, REAL32, "m/s", 0.1, 10.0, "landing descent rate, the last MPC_LAND_ALT3 m"),
    P("LNDMC_TIP_DEG", 60.0, REAL32, "deg", 10.0, 180.0, "tilt from upright (and 15 deg past the wind trim's lean) that, low in a landing, stops the motors (tip-over)"),
    P("FW_AIRSPD_MIN", 10.0, REAL32, "m/s", 0.5, 40.0, "lowest airspeed in fixed-wing flight"),
    P("FW_AIRSPD_TRIM", 15.0, REAL32, "m/s", 0.5, 40.0, "cruise airspeed"),
    P("FW_AIRSPD_MAX", 20.0, REAL32, "m/s", 0.5, 40.0, "highest airspeed"),
    P("FW_R_LIM", 50.0, REAL32, "deg", 35.0, 65.0, "bank limit: the turn rate g tan(FW_R_LIM) / V"),
    P("FW_T_CLMB_MAX", 5.0, REAL32, "m/s", 1.0, 15.0, "climb rate in fixed-wing flight"),
    P("FW_T_SINK_MAX", 5.0, REAL32, "m/s", 2.0, 15.0, "sink rate in fixed-wing flight"),
    P("VT_ARSP_TRANS", 10.0, REAL32, "m/s", 0.0, 30.0, "airspeed at which the front transition ends"),
    P("VT_B_DEC_MSS", 2.0, REAL32, "m/s^2", 0.5, 10.0, "deceleration planned for the back transition"),
    P("COM_DISARM_LAND", 2.0, REAL32, "s", -1.0, 20.0, "disarm this long after landing (< 0: never)"),
    P("COM_DISARM_PRFLT", 10.0, REAL32, "s", -1.0, 20.0, "disarm this long after arming without take-off"),
    P("SYS_FAILURE_EN", 1, INT32, "", 0, 1, "accept MAV_CMD_INJECT_FAILURE (PX4 SITL sets it)"),
    P("MAV_SYS_ID", 1, INT32, "", 1, 250, "MAVLink system id (1 + instance; for a ground station to read)"),
    P("MAV_TYPE", 20, INT32, "", 0, 40, "MAV_TYPE in HEARTBEAT (the vehicle's VTOL type)"),
    P("BAT1_N_CELLS", 4, INT32, "", 1, 16, "pack cells (read from the vehicle)"),
)
del P
BY_NAME = {p.name: p for p in PARAMS}


class ParamTable:
    """The live parameter values (thread-safe: the endpoint's thread sets, the guidance reads).

    Values are kept as floats; ``kind`` says how each goes on the wire.  Order is PX4's
    (alphabetical), so ``param_index`` is stable for a ground station's list download.
    """

    def __init__(self, overrides: dict[str, float] | None = None):
        self._lock = threading.Lock()
        self.names = sorted(BY_NAME)
        self._v = {p.name: float(p.default) for p in PARAMS}
        for k, v in (overrides or {}).items():
            if k in self._v:
                self._v[k] = float(v)
        self.user_set: set[str] = set()       # names set by the user (--param), not the defaults

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, name: str) -> float:
        with self._lock:
            return self._v[name]

    def get(self, name: str, default: float | None = None) -> float | None:
        with self._lock:
            return self._v.get(name, default)

    def in_range(self, name: str, value: float) -> bool:
        p = BY_NAME[name]
        return p.lo <= value <= p.hi

    def range_text(self, name: str, value: float) -> str:
        p = BY_NAME[name]
        return f"{name}: {value:g} outside {p.lo:g}..{p.hi:g} {p.unit}".rstrip()

    def hash_check(self) -> int:
        """PX4's ``_HASH_CHECK`` (``param_hash_check``): CRC-32 (PX4's ``crc32part``: no pre- or
        post-inversion, from 0) over each parameter's name and its 4 value bytes, in index order;
        QGroundControl compares it with the one of its cache."""
        crc = 0
        for name in self.names:
            v = self[name]
            raw = struct.pack("<i", int(v)) if self.kind(name) == INT32 else struct.pack("<f", v)
            for chunk in (name.encode(), raw):
                crc = zlib.crc32(chunk, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF
        return crc

    def index(self, name: str) -> int:
        return self.names.index(name)

    def kind(self, name: str) -> int:
        return BY_NAME[name].kind

    def set(self, name: str, value: float, enforce_range: bool = True) -> str | None:
        """Set ``name``; returns None, or why the value is refused (unknown, not finite, out of range;
        with ``enforce_range`` False a value outside the documented range is set, as PX4 sets one
        from a ground station: its ranges are metadata for the ground station)."""
        p = BY_NAME.get(name)
        if p is None:
            return f"no parameter {name}"
        if not math.isfinite(value):
            return f"{name}: not a finite number"
        if p.kind == INT32:
            value = float(round(value))
        if enforce_range and not self.in_range(name, value):
            return self.range_text(name, value)
        with self._lock:
            self._v[name] = float(value)
        return None



def vehicle_overrides(vehicle, instance: int) -> dict[str, float]:
    """Values for this vehicle: those its PX4 airframe sets (for the names in the table), the
    system id of the instance, the pack's cell count."""
    out: dict[str, float] = {}
    cmap = getattr(vehicle, "control_map", None)
    if cmap is not None and getattr(cmap, "airframe", None):
        try:
            from ..px4.airframe import read_airframe
            from ..px4.launcher import airframe_file
            num = int(cmap.airframe.split("_", 1)[0])
            for k, v in read_airframe(airframe_file(num)).items():
                if k in BY_NAME:
                    out[k] = v
        except Exception:           # no airframe for this vehicle: PX4's defaults
            pass
    out["MAV_SYS_ID"] = instance + 1
    try:                            # the pack's cells in series (the physics' battery.cells_nd)
        import importlib
        p_cells = importlib.import_module(type(vehicle).__module__).P_CELLS
        out["BAT1_N_CELLS"] = float(round(vehicle.params[0][p_cells]))
    except (AttributeError, ImportError, IndexError, TypeError):      # a stand-in without a pack
        pass
    return out
