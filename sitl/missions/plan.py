"""QGroundControl ``.plan`` files: read (checked, one message naming the file and the item),
write (what QGC opens), and the mission items as MAVLink's ``MISSION_ITEM_INT`` fields.

Format (QGC's ``Plan`` file, version 1; mission version 2): a JSON object with ``fileType
"Plan"``, ``mission`` {``items``, ``plannedHomePosition`` [lat, lon, alt AMSL], ``cruiseSpeed``,
``hoverSpeed``, ``firmwareType``, ``vehicleType``, ``version`` 2}, ``geoFence`` and
``rallyPoints``.  Each ``SimpleItem`` has ``command`` (MAV_CMD), ``frame`` (MAV_FRAME),
``params`` (7: param1-4, latitude, longitude, altitude; JSON ``null`` = NaN), ``autoContinue``,
``doJumpId``.  Complex items (surveys, corridor scans, structure scans) are QGC's own and are not
supported here: an error names them.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from vehicle_models.errors import ConfigError

# MAV_CMD values used by the project's missions (MAVLink common.xml)
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TURNS = 18
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_LOITER_TO_ALT = 31
NAV_VTOL_TAKEOFF = 84
NAV_VTOL_LAND = 85
DO_LAND_START = 189
DO_CHANGE_SPEED = 178
DO_VTOL_TRANSITION = 3000
NAV_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH,
                NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT, NAV_VTOL_TAKEOFF, NAV_VTOL_LAND}
LAND_COMMANDS = {NAV_LAND, NAV_VTOL_LAND}
FRAME_GLOBAL = 0
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FIRMWARE_PX4 = 12               # MAV_AUTOPILOT_PX4
VEHICLE_VTOL = 20               # QGC's vehicleType for VTOLs (MAV_TYPE_VTOL_TAILSITTER_QUADROTOR)


@dataclass(frozen=True)
class PlanItem:
    """One mission item, as MAVLink's MISSION_ITEM_INT carries it (params 5-7 in degrees and m)."""
    seq: int
    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]
    autocontinue: bool = True

    @property
    def lat_deg(self) -> float:
        return self.params[4]

    @property
    def lon_deg(self) -> float:
        return self.params[5]

    @property
    def alt_m(self) -> float:
        return self.params[6]

    @property
    def has_position(self) -> bool:
        return self.frame in (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT) and self.command in NAV_COMMANDS \
            and math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg) and not \
            (self.lat_deg == 0.0 and self.lon_deg == 0.0)


@dataclass(frozen=True)
class Plan:
    path: str
    items: tuple[PlanItem, ...]
    home: tuple[float, float, float] | None        # plannedHomePosition: lat, lon, alt AMSL
    cruise_speed_m_s: float | None = None
    hover_speed_m_s: float | None = None

    def last_land(self) -> PlanItem | None:
        """The mission's last landing item, if it ends with one."""
        nav = [i for i in self.items if i.command in NAV_COMMANDS]
        return nav[-1] if nav and nav[-1].command in LAND_COMMANDS else None


def _num(v) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError
    return float(v)


def _int(v) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError
    return v


def load_plan(path: str | Path) -> Plan:
    """Read and check a QGC ``.plan`` file (ConfigError naming the file and the item otherwise)."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(where, "", "file not found") from None
    except UnicodeDecodeError as e:
        raise ConfigError(where, "", f"a UTF-8 text file (byte {e.start} is not UTF-8)") from None
    try:
        doc = json.loads(text)
    except ValueError as e:
        raise ConfigError(where, "", f"a QGroundControl plan (JSON; {e})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise ConfigError(where, "fileType", "a QGroundControl plan file (\"fileType\": \"Plan\")")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise ConfigError(where, "mission.items", "a list of mission items")
    items: list[PlanItem] = []
    for i, it in enumerate(mission["items"]):
        key = f"mission.items[{i}]"
        if not isinstance(it, dict):
            raise ConfigError(where, key, "a mission item (a JSON object)")
        if it.get("type") != "SimpleItem":
            raise ConfigError(where, key, f"a SimpleItem (QGC's complex item {it.get('complexItemType', it.get('type'))!r}"
                              " is not supported: convert it to waypoints in QGroundControl)")
        try:
            command = _int(it["command"])
            frame = _int(it.get("frame", FRAME_GLOBAL_RELATIVE_ALT))
            params = tuple(_num(v) for v in it["params"])
        except (KeyError, TypeError, ValueError):
            raise ConfigError(where, key, "command (integer), frame (integer) and params (7 numbers or null)") from None
        if len(params) != 7:
            raise ConfigError(where, key + ".params", f"7 numbers or null, got {len(params)}")
        if command in NAV_COMMANDS and frame in (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT) \
                and command != NAV_RETURN_TO_LAUNCH:
            lat, lon = params[4], params[5]
            if not (math.isfinite(lat) and -90.0 <= lat <= 90.0 and math.isfinite(lon) and -180.0 <= lon <= 180.0):
                raise ConfigError(where, key + ".params", f"latitude and longitude in degrees, got {lat}, {lon}")
        items.append(PlanItem(len(items), command, frame, params, bool(it.get("autoContinue", True))))
    home = mission.get("plannedHomePosition")
    if home is not None:
        try:
            home = tuple(float(v) for v in home)
            if len(home) != 3:
                raise ValueError
        except (TypeError, ValueError):
            raise ConfigError(where, "mission.plannedHomePosition", "[latitude, longitude, altitude]") from None
    if not items:
        raise ConfigError(where, "mission.items", "at least one mission item")
    return Plan(where, tuple(items), home, mission.get("cruiseSpeed"), mission.get("hoverSpeed"))


def plan_document(items: list[PlanItem], home: tuple[float, float, float], cruise_speed_m_s: float = 15.0,
                  hover_speed_m_s: float = 5.0) -> dict:
    """A QGC plan (the dict to ``json.dump``) that QGroundControl opens: the items as SimpleItems."""
    out = []
    for k, it in enumerate(items):
        p = [None if isinstance(v, float) and math.isnan(v) else v for v in it.params]
        out.append({"autoContinue": it.autocontinue, "command": it.command, "doJumpId": k + 1,
                    "frame": it.frame, "params": p, "type": "SimpleItem",
                    **({"Altitude": it.alt_m, "AltitudeMode": 1, "AMSLAltAboveTerrain": None}
                       if it.frame == FRAME_GLOBAL_RELATIVE_ALT and it.command in NAV_COMMANDS else {})})
    return {
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {"cruiseSpeed": cruise_speed_m_s, "hoverSpeed": hover_speed_m_s, "firmwareType": FIRMWARE_PX4,
                    "vehicleType": VEHICLE_VTOL, "globalPlanAltitudeMode": 1, "items": out,
                    "plannedHomePosition": list(home), "version": 2},
    }
