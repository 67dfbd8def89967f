"""Missions on the built-in autopilot: the items it flies (MAVLink ``MISSION_ITEM_INT`` as received),
their check at upload (an item it cannot fly rejects the upload, named), and the runner that turns
the current item into guidance tasks and reports progress (current item, items reached).

Items: NAV_WAYPOINT, NAV_LOITER_UNLIM / _TURNS / _TIME / _TO_ALT, NAV_TAKEOFF, NAV_VTOL_TAKEOFF,
NAV_LAND, NAV_VTOL_LAND, NAV_RETURN_TO_LAUNCH, DO_VTOL_TRANSITION, DO_CHANGE_SPEED, DO_LAND_START
(a marker).  Frames: global with relative altitude (3, 6) or AMSL (0, 5), and MAV_FRAME_MISSION
(2) for DO items.  As PX4 does, a VTOL take-off climbs in hover and then transitions towards the
next waypoint; a VTOL landing flies there wing-borne, back-transitions so as to stop over it
(``VT_B_DEC_MSS``) and lands vertically.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..missions.plan import (DO_CHANGE_SPEED, DO_LAND_START, DO_VTOL_TRANSITION, NAV_LAND, NAV_LOITER_TIME,
                             NAV_LOITER_TO_ALT, NAV_LOITER_TURNS, NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH,
                             NAV_TAKEOFF, NAV_VTOL_LAND, NAV_VTOL_TAKEOFF, NAV_WAYPOINT)
from .guidance import FW, MC, TO_FW, Climb, Goto, Land, Loiter, Task, Transition, BackTransitionAt

SUPPORTED = {NAV_WAYPOINT: "NAV_WAYPOINT", NAV_LOITER_UNLIM: "NAV_LOITER_UNLIM", NAV_LOITER_TURNS: "NAV_LOITER_TURNS",
             NAV_LOITER_TIME: "NAV_LOITER_TIME", NAV_LOITER_TO_ALT: "NAV_LOITER_TO_ALT",
             NAV_TAKEOFF: "NAV_TAKEOFF", NAV_VTOL_TAKEOFF: "NAV_VTOL_TAKEOFF", NAV_LAND: "NAV_LAND",
             NAV_VTOL_LAND: "NAV_VTOL_LAND", NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH",
             DO_VTOL_TRANSITION: "DO_VTOL_TRANSITION", DO_CHANGE_SPEED: "DO_CHANGE_SPEED",
             DO_LAND_START: "DO_LAND_START"}
POSITIONED = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_LOITER_TO_ALT,
              NAV_TAKEOFF, NAV_VTOL_TAKEOFF, NAV_LAND, NAV_VTOL_LAND}
FRAMES_GLOBAL_REL = (3, 6)
FRAMES_GLOBAL_AMSL = (0, 5)


@dataclass
class Item:
    """One MISSION_ITEM_INT (x, y in degE7 for global frames; z in m)."""
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


# MAV_MISSION_RESULT (MAVLink common.xml): why an upload is refused
MISSION_UNSUPPORTED_FRAME, MISSION_UNSUPPORTED = 2, 3
MISSION_INVALID_PARAM = {1: 6, 2: 7, 3: 8, 4: 9, 5: 10, 6: 11, 7: 12}    # MAV_MISSION_INVALID_PARAMn (5: _X, 6: _Y)

# What param1..param4 of each item may hold, by the parameter's meaning in MAVLink's common.xml:
# "f" a finite number (it is flown); "n" finite or NaN, NaN meaning "unchanged / the default" (a yaw,
# an exit track, a loiter or acceptance radius, a hold time: what MAVLink and MAVSDK leave NaN when
# unset); "-" not used by the built-in autopilot (any value).  Param7 (z) of an item with a
# position must be finite; x and y are integers (degE7) within range.
PARAM_SPEC = {
    NAV_WAYPOINT: "nnnn",           # hold s, acceptance radius, pass radius, yaw
    NAV_LOITER_UNLIM: "--nn",       # -, -, radius, yaw
    NAV_LOITER_TURNS: "f-nn",       # turns, heading required, radius, exit track
    NAV_LOITER_TIME: "f-nn",        # time s, heading required, radius, exit track
    NAV_LOITER_TO_ALT: "-n-n",      # heading required, radius, -, exit track
    NAV_TAKEOFF: "---n",            # pitch, -, -, yaw
    NAV_VTOL_TAKEOFF: "---n",       # -, transition heading, -, yaw
    NAV_LAND: "---n",               # abort altitude, precision land mode, -, yaw
    NAV_VTOL_LAND: "--nn",          # options, -, approach altitude, yaw
    NAV_RETURN_TO_LAUNCH: "----",
    DO_VTOL_TRANSITION: "f---",     # the state: 3 (MC) or 4 (FW)
    DO_CHANGE_SPEED: "ff--",        # speed type 0..3, speed (-1 unchanged, -2 default), throttle, -
    DO_LAND_START: "----",
}


def check_item_result(it: Item) -> tuple[int, str] | None:
    """Why the autopilot cannot fly ``it``, as (MAV_MISSION_RESULT, message); None: it can.

    Checked at upload, item by item (``PARAM_SPEC``), so that no value reaches the guidance that it
    would fail on in flight (a NaN speed type once stopped the simulation when flown)."""
    name = SUPPORTED.get(it.command)
    if name is None:
        return MISSION_UNSUPPORTED, f"mission item {it.seq}: command {it.command} is not supported by the built-in autopilot"
    params = (it.param1, it.param2, it.param3, it.param4)
    for k, (kind, v) in enumerate(zip(PARAM_SPEC[it.command], params), start=1):
        if kind == "f" and not math.isfinite(v) or kind == "n" and math.isinf(v):
            return MISSION_INVALID_PARAM[k], f"mission item {it.seq} ({name}): param{k} {v} is not a finite number"
    if it.command in POSITIONED:
        if it.frame not in FRAMES_GLOBAL_REL + FRAMES_GLOBAL_AMSL:
            return MISSION_UNSUPPORTED_FRAME, (f"mission item {it.seq} ({name}): frame {it.frame} not supported "
                                               f"(global frames 0, 3, 5, 6)")
        if not -90e7 <= it.x <= 90e7:
            return MISSION_INVALID_PARAM[5], f"mission item {it.seq} ({name}): latitude {it.x * 1e-7:g} out of range"
        if not -180e7 <= it.y <= 180e7:
            return MISSION_INVALID_PARAM[6], f"mission item {it.seq} ({name}): longitude {it.y * 1e-7:g} out of range"
        if not math.isfinite(it.z):
            return MISSION_INVALID_PARAM[7], f"mission item {it.seq} ({name}): altitude {it.z} is not a finite number"
    if it.command == DO_VTOL_TRANSITION and it.param1 not in (3.0, 4.0):
        return MISSION_INVALID_PARAM[1], (f"mission item {it.seq} (DO_VTOL_TRANSITION): state {it.param1:g} is "
                                          f"neither 3 (MC) nor 4 (FW)")
    if it.command == DO_CHANGE_SPEED:
        if it.param1 not in (0.0, 1.0, 2.0, 3.0):
            return MISSION_INVALID_PARAM[1], (f"mission item {it.seq} (DO_CHANGE_SPEED): speed type {it.param1:g} "
                                              f"is not 0..3 (SPEED_TYPE)")
        if it.param2 < 0.0 and it.param2 not in (-1.0, -2.0):
            return MISSION_INVALID_PARAM[2], (f"mission item {it.seq} (DO_CHANGE_SPEED): speed {it.param2:g} "
                                              f"(-1 unchanged, -2 default, else >= 0)")
    return None


def check_item(it: Item) -> str | None:
    """Why the autopilot cannot fly ``it`` (None: it can): :func:`check_item_result`'s message."""
    why = check_item_result(it)
    return None if why is None else why[1]


class MissionRunner:
    """Flies a checked item list from ``current``; the endpoint reads ``current``, ``reached`` and
    ``finished`` (all items flown)."""

    def __init__(self, items: list[Item], to_ned, home_alt_msl_m: float):
        self.items = items
        self.to_ned = to_ned                # (lat_deg, lon_deg) -> (north m, east m)
        self.home_alt = home_alt_msl_m
        self.current = 0
        self.reached: list[int] = []        # seqs, in order, for MISSION_ITEM_REACHED
        self.finished = False
        self._active: int | None = None     # the item whose tasks are queued
        self.last_wp: tuple[float, float] | None = None     # the previous waypoint, where a leg starts

    def set_current(self, seq: int) -> None:
        self.current = seq
        self.finished = False
        self._active = None
        self.last_wp = None

    def _pos(self, it: Item) -> tuple[float, float, float]:
        n, e = self.to_ned(it.x * 1e-7, it.y * 1e-7)
        alt = it.z if it.frame in FRAMES_GLOBAL_REL else it.z - self.home_alt
        return n, e, alt

    def _next_position(self, after: int) -> tuple[float, float] | None:
        for it in self.items[after + 1:]:
            if it.command in POSITIONED and it.command not in (NAV_TAKEOFF, NAV_VTOL_TAKEOFF):
                n, e, _ = self._pos(it)
                return n, e
        return None

    def next_tasks(self, g, st) -> None:
        """Queue the tasks of the current item (called when the guidance has none left)."""
        while self.current < len(self.items) and not g.tasks:
            if self._active == self.current:        # its tasks are done
                self._advance(g, st)
                continue
            it = self.items[self.current]
            self._active = self.current
            tasks = self._tasks(g, st, it)
            if tasks:
                g.tasks.extend(tasks)
                return
            self._advance(g, st)                    # an item done at once (DO_*)
        if self.current >= len(self.items) and not self.finished:
            self.finished = True
            g.event(st.t, "Mission finished")

    def _advance(self, g, st) -> None:
        self.reached.append(self.current)
        self.current += 1

    def task_done(self, g, st, task) -> None:
        if not g.tasks and self._active == self.current:
            self._advance(g, st)
            self._active = None

    def _tasks(self, g, st, it: Item) -> list:
        c = it.command
        h0 = g.h_rest
        if c in (NAV_TAKEOFF, NAV_VTOL_TAKEOFF):
            n, e, alt = self._pos(it)
            if g.landed == "ON_GROUND":
                g.takeoff(st, alt)
                g.mode = "MISSION"
                tasks = list(g.tasks)
                g.tasks.clear()
            else:
                tasks = [Climb(h0 + alt)]
            if c == NAV_VTOL_TAKEOFF:
                nxt = self._next_position(it.seq)
                psi = math.atan2(nxt[1] - st.e, nxt[0] - st.n) if nxt else None
                tasks.append(_Turn(psi))
                tasks.append(Transition(FW, heading=psi))
            return tasks
        if c == NAV_WAYPOINT:
            n, e, alt = self._pos(it)
            # the leg is the line from the previous waypoint (PX4's too), not from where the
            # vehicle was when it accepted that one (an early turn would tilt every leg)
            origin, self.last_wp = self.last_wp, (n, e)
            tasks = [Goto(n, e, h0 + alt, acc_m=it.param2 if it.param2 > 0 else 0.0,
                          next_ne=self._next_position(it.seq), origin=origin)]
            if it.param1 > 0.0:         # the hold time (NaN, 0: none), in hover only, as PX4
                tasks.append(Loiter(n, e, h0 + alt, time_s=it.param1, hover_only=True))
            return tasks
        if c in (NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LOITER_TURNS, NAV_LOITER_TO_ALT):
            n, e, alt = self._pos(it)
            radius = {NAV_LOITER_UNLIM: it.param3, NAV_LOITER_TIME: it.param3, NAV_LOITER_TURNS: it.param3,
                      NAV_LOITER_TO_ALT: it.param2}[c]
            lo = Loiter(n, e, h0 + alt, radius_m=radius if math.isfinite(radius) else 0.0,
                        time_s=it.param1 if c == NAV_LOITER_TIME else (0.0 if c == NAV_LOITER_TO_ALT else None),
                        turns=it.param1 if c == NAV_LOITER_TURNS else None)
            return [Goto(n, e, h0 + alt, acc_m=max(abs(lo.radius_m), g.params["NAV_ACC_RAD"])), lo]
        if c in (NAV_LAND, NAV_VTOL_LAND):
            n, e, _ = self._pos(it)
            tasks = []
            if g.vtol in (FW, TO_FW):
                tasks.append(BackTransitionAt(n, e, g.alt_hold))
            tasks += [Goto(n, e, g.alt_hold, acc_m=1.0), Land(n, e)]
            return tasks
        if c == NAV_RETURN_TO_LAUNCH:
            g.rtl(st)
            g.mode = "MISSION"
            tasks = list(g.tasks)
            g.tasks.clear()
            return tasks
        if c == DO_VTOL_TRANSITION:
            to = FW if int(it.param1) == 4 else MC
            if (to == FW and g.vtol in (FW, TO_FW)) or (to == MC and g.vtol == MC):
                return []
            nxt = self._next_position(it.seq)
            psi = math.atan2(nxt[1] - st.e, nxt[0] - st.n) if (nxt and to == FW) else None
            return [Transition(to, heading=psi)]
        if c == DO_CHANGE_SPEED:
            g.change_speed(int(it.param1), it.param2)
            return []
        return []                                   # DO_LAND_START: a marker


@dataclass
class _Turn(Task):
    """Turn in hover to ``heading`` (None: keep it) before a front transition."""
    heading: float | None = None
    name: str = "turn"

    def step(self, g, st):
        if self.heading is None:
            return True
        tgt = g.air.ctrl.hover_target or (st.n, st.e)
        g.air.set_hover_target(tgt, g.air.mc_speed_max())
        # the turn is an explicit heading: the weathervane yields (it held the tailsitter's face to
        # a wind from 45 deg and this turn to the first leg, north, waited for ever: "mission
        # finished: not within 600 s")
        g.air.suspend_weathervane(True)
        g._set(st, 0.0, g.alt_hold, self.heading)
        return abs(math.remainder(st.yaw - self.heading, 2.0 * math.pi)) < math.radians(5.0)
