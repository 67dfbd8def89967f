"""Guidance: what the vehicle is doing (mode, VTOL state, landed state) and where it is going, as a
small explicit state machine over the built-in controllers' setpoints.

The guidance runs in the simulation thread every ``period_s`` of simulated time (no wall clock),
reads the vehicle's state (the reference autopilot flies on the true state: it tests missions
and protocols, not estimators) and writes the controller's live setpoints: speed (m/s along the
heading), altitude (m above home), heading (rad) and, in hover, a horizontal target
(``hover_target``, N/E m).

Modes (PX4's names and meanings): ``HOLD`` (hover over a point, or a fixed-wing loiter circle of
``NAV_LOITER_RAD``), ``TAKEOFF`` (vertical, to ``MIS_TAKEOFF_ALT``), ``MISSION``, ``RTL`` (climb to
``RTL_RETURN_ALT``, fly home, back-transition so as to stop over home, land), ``LAND`` (vertical).
Each mode is a sequence of *tasks* (:class:`Climb`, :class:`Goto`, :class:`Loiter`,
:class:`Transition`, :class:`Land`), each of which sets the setpoints of one step and says when it is
done.  VTOL states: ``MC``, ``TRANSITION_TO_FW``, ``FW``, ``TRANSITION_TO_MC``; the front transition
ends when the controller is wing-borne and the airspeed has reached ``VT_ARSP_TRANS``.

Path following (fixed-wing): straight lines and orbits by vector fields (Beard & McLain, *Small
Unmanned Aircraft*, 2012, ch. 10: ``chi_c = chi_q - chi_inf 2/pi atan(k e_py)`` on a line,
``chi_c = phi + lambda (pi/2 + atan(k_orbit (d - rho) / rho))`` on an orbit), the heading corrected for
the wind's cross component (``psi = chi - asin(w_perp / V_a)``); a waypoint is reached within
``max(NAV_ACC_RAD, R tan(turn / 2))`` (the turn's anticipation, ``R = V^2 / (g tan FW_R_LIM)``) or once
passed.  Hover flight moves the controller's hover target at ``MPC_XY_CRUISE`` at most.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


from .params import ParamTable

G = 9.80665
MC, FW, TO_FW, TO_MC = "MC", "FW", "TRANSITION_TO_FW", "TRANSITION_TO_MC"
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = "ON_GROUND", "IN_AIR", "TAKEOFF", "LANDING"


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class NavState:
    """The vehicle as the guidance sees it (SI, NED from home)."""
    t: float
    n: float
    e: float
    h: float                    # height above home, m
    vn: float
    ve: float
    vd: float
    yaw: float                  # rad
    airspeed: float
    wind_n: float
    wind_e: float
    tilt: float = 0.0           # rad: the hover thrust axis from the vertical (0: upright)

    @property
    def ground_speed(self) -> float:
        return math.hypot(self.vn, self.ve)


# --- the vehicles: what the guidance needs to know of each controller ------------------------------------
class Airframe:
    """The guidance's view of one vehicle's built-in controller (``ctrl``): its live setpoints and
    the tests of its flight phase."""
    kind = ""
    TRAVEL_BY_HEADING = False
    MC_DECEL_M_S2 = 0.5
    BACK_DECEL_M_S2 = 2.0       # mean deceleration of its back transition (VT_B_DEC_MSS default)

    def __init__(self, ctrl, params: ParamTable):
        from ..control.setpoints import Live
        self.ctrl, self.params = ctrl, params
        self.speed, self.alt, self.heading = Live(0.0), Live(0.0), Live(0.0)
        self._bind()

    def _bind(self) -> None:
        raise NotImplementedError

    def mc_speed_max(self) -> float:
        raise NotImplementedError

    def fw_speed_range(self) -> tuple[float, float]:
        raise NotImplementedError

    def wingborne(self, st: NavState) -> bool:
        raise NotImplementedError

    def hovering(self, st: NavState) -> bool:
        raise NotImplementedError

    def heading_rate_max(self, fw: bool, v: float) -> float | None:
        """The guidance's rate limit on heading (rad/s), None when the controller limits it."""
        return None

    HEADING_LAG_S = 0.5         # the yaw's lag behind a heading ramp

    def turn_rate_max(self, v: float) -> float:
        """The turn rate (rad/s) at airspeed ``v``: a coordinated turn at the bank limit
        (``FW_R_LIM`` and the controller's own), at most the controller's heading rate."""
        bank = min(math.radians(self.params["FW_R_LIM"]), self.bank_max())
        rate = G * math.tan(bank) / max(v, 1.0)
        lim = getattr(self.ctrl, "head_rate", None)
        return min(rate, lim) if lim else rate

    def turn_rate_plan(self, v: float) -> float:
        """Turn rate (rad/s) that paths are planned with at airspeed ``v``: 80 % of
        :meth:`turn_rate_max`, a margin for the path follower's corrections."""
        return 0.8 * self.turn_rate_max(v)

    def bank_max(self) -> float:
        return math.radians(35.0)

    def trim_tilt(self) -> float:
        """The hover thrust axis's tilt from the vertical in the controller's trim now (rad)."""
        return 0.0

    def thrust_tilt(self, q) -> float:
        """The hover thrust axis's angle from the vertical (rad) at attitude ``q`` (body FRD -> NED):
        body -z, a tilt-wing's (``R[2, 2]`` is body z's down component)."""
        w, qx, qy, qz = (float(c) for c in q)
        return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))

    def hover_heading(self, st: NavState) -> float | None:
        """The heading a hover holds whatever its target (rad; a weathervane), None: the guidance's."""
        return None

    def travel_by_heading(self) -> bool:
        return self.TRAVEL_BY_HEADING

    def suspend_weathervane(self, on: bool) -> None:
        """An explicit heading in hover (``on``): the controller's weathervane, if it has one, yields."""
        if hasattr(self.ctrl, "weathervane_suspended"):
            self.ctrl.weathervane_suspended = on

    def set_hover_target(self, ne: tuple[float, float] | None, speed: float) -> None:
        self.ctrl.hover_target = ne
        self.ctrl.hover_speed_m_s = speed


class TailsitterAirframe(Airframe):
    kind = "tailsitter"
    BACK_DECEL_M_S2 = 1.1       # measured: 115 m from 16 m/s (it levels at v_back first)

    def _bind(self) -> None:
        c = self.ctrl
        c.speed_s, c.alt_s, c.head_s = self.speed, self.alt, self.heading
        # the scenario runs' 15 deg/s would cap a 16 m/s turn at 61 m: 25 deg/s, the bank for it
        # (27 deg on a 50 m circle) within the controller's 35
        c.head_rate = math.radians(25.0)

    def mc_speed_max(self) -> float:
        return max(0.5, min(self.params["MPC_XY_CRUISE"], self.ctrl.v_lo))

    def fw_speed_range(self) -> tuple[float, float]:
        return self.ctrl.v_hi, self.ctrl.v_max

    def wingborne(self, st: NavState) -> bool:
        c = self.ctrl
        return c.mode == 0 and c.v_ref >= c.v_hi and st.airspeed >= min(self.params["VT_ARSP_TRANS"], c.v_hi)

    def hovering(self, st: NavState) -> bool:
        c = self.ctrl
        return c.mode == 0 and c.v_ref == 0.0 and st.airspeed < 2.0

    def bank_max(self) -> float:
        return self.ctrl.bank_max

    def trim_tilt(self) -> float:
        """Leaning into a steady wind in hover: the trim's pitch from 90 deg (forwards into a head
        wind, backwards into a tail wind)."""
        return abs(0.5 * math.pi - self.ctrl.th_ref)

    def thrust_tilt(self, q) -> float:
        """Body x, the tailsitter's nose (up in hover): ``-R[2, 0]`` is its up component."""
        w, qx, qy, qz = (float(c) for c in q)
        return math.acos(max(-1.0, min(1.0, -2.0 * (qx * qz - w * qy))))


class TiltwingAirframe(Airframe):
    kind = "tiltwing"
    TRAVEL_BY_HEADING = True    # in still air: its hover trim holds the forward speed weakly (0.75 of 3 m/s)
    BACK_DECEL_M_S2 = 2.8       # measured: 120 m from 26 m/s
    RAMP_UP_M_S2 = 6.0          # the index's speed ramp (sitl.control.tiltwing_ctrl, ramp_m_s2)
    # hover heading rate: in a wind 30 deg/s, so that the weathervane's turn into it at take-off is
    # over before the climb is (at 10 deg/s, 18 s with a tail wind on its quarter: 60 deg of
    # sideslip at 8-9 m/s of airspeed, a yaw departure, r 2-3.5 rad/s, 5-9 m lost)
    HOVER_HEADING_RATE_DEG_S, HOVER_HEADING_RATE_WIND_DEG_S = 10.0, 30.0

    def _bind(self) -> None:
        c = self.ctrl
        c._sched = [self.speed, self.alt, self.heading]     # what its update reads
        c.ramp = self.RAMP_UP_M_S2
        c.hold_ground = True

    def mc_speed_max(self) -> float:
        return max(0.5, min(self.params["MPC_XY_CRUISE"], 5.0))

    def fw_speed_range(self) -> tuple[float, float]:
        return 22.0, self.ctrl.max_speed_m_s

    def wingborne(self, st: NavState) -> bool:
        return self.ctrl.u_ref >= self.params["VT_ARSP_TRANS"] and st.airspeed >= self.params["VT_ARSP_TRANS"]

    def hovering(self, st: NavState) -> bool:
        """At its hover trim (in a wind the head wind's, ``hover_floor_m_s``) and slow through the
        air: within 2 m/s of the wind's speed (in still air, 2 m/s)."""
        c = self.ctrl
        return c.u_ref <= c.hover_floor_m_s() and st.airspeed < math.hypot(st.wind_n, st.wind_e) + 2.0

    def hover_heading(self, st: NavState) -> float | None:
        """In a wind (the controller's ``windy``) nose into it, as PX4's weathervane: its hover
        holds the ground only facing the wind (the corridor has no sideslip or backward trims)."""
        return math.atan2(-st.wind_e, -st.wind_n) if self.ctrl.windy else None

    def travel_by_heading(self) -> bool:
        return not self.ctrl.windy

    # the LQR turns flat (no bank reference): a heading ramp faster than 8 deg/s at 26 m/s leaves
    # 15 deg of sideslip (measured); paths are planned at 60 % of it, which leaves the lag of the
    # yaw behind its ramp (about 2.5 s) a margin
    FW_HEADING_RATE = math.radians(8.0)

    def heading_rate_max(self, fw: bool, v: float) -> float | None:
        if not fw:
            rate = self.HOVER_HEADING_RATE_WIND_DEG_S if self.ctrl.windy else self.HOVER_HEADING_RATE_DEG_S
            return math.radians(rate)
        return min(G * math.tan(math.radians(self.params["FW_R_LIM"])) / max(v, 1.0), self.FW_HEADING_RATE)

    HEADING_LAG_S = 2.5         # measured: the yaw behind an 8 deg/s heading ramp at 26 m/s

    def turn_rate_max(self, v: float) -> float:
        return self.heading_rate_max(True, v)

    def turn_rate_plan(self, v: float) -> float:
        return 0.7 * self.heading_rate_max(True, v)


def make_airframe(kind: str, ctrl, params: ParamTable) -> Airframe:
    return {"tailsitter": TailsitterAirframe, "tiltwing": TiltwingAirframe}[kind](ctrl, params)


# --- tasks --------------------------------------------------------------------------------------------
class Task:
    """One step of a mode: ``step(g, st)`` sets the setpoints and returns True when done."""
    name = "task"

    def start(self, g: "Guidance", st: NavState) -> None:
        pass

    def step(self, g: "Guidance", st: NavState) -> bool:
        raise NotImplementedError


@dataclass
class Climb(Task):
    """Vertical climb (or descent) to ``alt_m`` over the current point, hover or wing-borne."""
    alt_m: float
    name: str = "climb"

    def step(self, g, st):
        g.hold_here(st, self.alt_m)
        return abs(st.h - self.alt_m) < max(g.params["NAV_MC_ALT_RAD"], 0.5) if g.vtol == MC else \
            abs(st.h - self.alt_m) < g.params["NAV_FW_ALT_RAD"]


@dataclass
class Goto(Task):
    """To ``(n, e)`` at ``alt_m`` in the current VTOL state: a straight leg from where the task
    starts (or ``origin``) in fixed-wing flight, the hover target in hover.  Done within the
    acceptance radius (``acc_m`` or ``NAV_ACC_RAD``; in fixed-wing flight with the turn to
    ``next_ne`` anticipated) or once past the target."""
    n: float
    e: float
    alt_m: float
    acc_m: float = 0.0
    next_ne: tuple[float, float] | None = None
    origin: tuple[float, float] | None = None
    speed_m_s: float | None = None
    name: str = "goto"

    def start(self, g, st):
        if self.origin is None:
            self.origin = (st.n, st.e)

    def step(self, g, st):
        dn, de = self.n - st.n, self.e - st.e
        d = math.hypot(dn, de)
        if g.vtol in (FW, TO_FW):
            on, oe = self.origin
            chi_q = math.atan2(self.e - oe, self.n - on)
            if math.hypot(self.n - on, self.e - oe) < 1.0:
                chi_q = math.atan2(de, dn)
            g.follow_line(st, on, oe, chi_q, self.alt_m)
            acc = max(self.acc_m or g.params["NAV_ACC_RAD"], g.turn_anticipation(st, chi_q, self.next_ne, self))
            along = math.cos(chi_q) * dn + math.sin(chi_q) * de
            return g.vtol == FW and (d < acc or along < 0.0)
        g.hover_to(st, self.n, self.e, self.alt_m, self.speed_m_s)
        acc = self.acc_m or g.params["NAV_ACC_RAD"]
        return d < acc and (acc > 2.0 or st.ground_speed < 1.0) and abs(st.h - self.alt_m) < 2.0


@dataclass
class Loiter(Task):
    """Loiter at ``(n, e, alt_m)``: a circle of ``radius_m`` (> 0 clockwise) in fixed-wing flight,
    the point in hover; for ``time_s`` after arriving, ``turns`` circles, or (both None) for ever.
    ``hover_only``: a waypoint's hold, which PX4 keeps in hover and ignores wing-borne (MAVLink's
    NAV_WAYPOINT param1: "ignored by fixed wing")."""
    n: float
    e: float
    alt_m: float
    radius_m: float = 0.0
    time_s: float | None = None
    turns: float | None = None
    hover_only: bool = False
    name: str = "loiter"
    t_arrive: float | None = None
    angle: float = 0.0
    _phi_prev: float | None = None

    def step(self, g, st):
        if self.hover_only and g.vtol in (FW, TO_FW):
            return True
        if g.vtol in (FW, TO_FW):
            r = self.radius_m or g.params["NAV_LOITER_RAD"]
            rho = max(abs(r), g.turn_radius(st))
            lam = 1.0 if r >= 0 else -1.0
            g.follow_orbit(st, self.n, self.e, rho, lam, self.alt_m)
            d = math.hypot(st.n - self.n, st.e - self.e)
            phi = math.atan2(st.e - self.e, st.n - self.n)
            if self.t_arrive is None and abs(d - rho) < 0.25 * rho + g.params["NAV_ACC_RAD"]:
                self.t_arrive, self._phi_prev = st.t, phi
            if self._phi_prev is not None:
                self.angle += abs(wrap(phi - self._phi_prev))
                self._phi_prev = phi
        else:
            g.hover_to(st, self.n, self.e, self.alt_m)
            if self.t_arrive is None and math.hypot(st.n - self.n, st.e - self.e) < g.params["NAV_ACC_RAD"]:
                self.t_arrive = st.t
        if self.t_arrive is None:
            return False
        if self.time_s is not None:
            return st.t - self.t_arrive >= self.time_s
        if self.turns is not None:
            if g.vtol != FW:
                return True
            return self.angle >= 2.0 * math.pi * self.turns
        return False


@dataclass
class Transition(Task):
    """A transition to ``to`` (``FW`` or ``MC``); done when the controller has finished it."""
    to: str
    heading: float | None = None
    name: str = "transition"

    def start(self, g, st):
        if self.heading is None:
            self.heading = g.heading_now(st)
        g.begin_transition(self.to, st)

    def step(self, g, st):
        if self.to == FW:
            g.cruise(st, self.heading, g.alt_hold)
        else:
            g.decelerate(st)
        return g.vtol == self.to


@dataclass
class Land(Task):
    """Vertical landing at ``(n, e)`` (None: here): over the point, down at ``MPC_Z_VEL_MAX_DN``,
    the last ``MPC_LAND_ALT2`` m at ``MPC_LAND_SPEED``, the last ``MPC_LAND_ALT3`` m at
    ``MPC_LAND_CRWL`` (PX4's crawl near the ground); touchdown (PX4's land detector: ground
    contact) when the vehicle is back at its resting height with no vertical speed for
    ``T_CONTACT_S``: motors off at once (a tailsitter standing on its tail in a wind, still held
    leaning into it and over its point by the controller, tipped onto its back and was dragged
    over the ground by its motors for the second the detector waited), disarmed
    ``COM_DISARM_LAND`` later.  Low in the landing (below ``MPC_LAND_ALT3``), a tilt of the
    thrust axis from upright beyond ``LNDMC_TIP_DEG``, and ``TIP_PAST_TRIM_DEG`` beyond the wind
    trim's lean (tipping over on the ground), stops the motors as well."""
    n: float | None = None
    e: float | None = None
    name: str = "land"
    t_still: float | None = None
    h_sp: float | None = None
    T_CONTACT_S = 0.3
    TIP_PAST_TRIM_DEG = 15.0

    def start(self, g, st):
        if self.n is None:
            self.n, self.e = st.n, st.e
        self.h_sp = st.h
        g.landed = LANDING

    def step(self, g, st):
        p = g.params
        d = math.hypot(self.n - st.n, self.e - st.e)
        if d > 2.5 and self.h_sp > g.h_rest + p["MPC_LAND_ALT2"]:
            g.hover_to(st, self.n, self.e, self.h_sp)          # over the point first
            return False
        if self.h_sp < g.h_rest + p["MPC_LAND_ALT3"]:
            rate = p["MPC_LAND_CRWL"]
        elif self.h_sp < g.h_rest + p["MPC_LAND_ALT2"]:
            rate = p["MPC_LAND_SPEED"]
        else:
            rate = p["MPC_Z_VEL_MAX_DN"]
        self.h_sp = max(self.h_sp - rate * g.period_s, g.h_rest - 1.0)
        g.hover_to(st, self.n, self.e, self.h_sp, ramp=False)
        low = st.h < g.h_rest + p["MPC_LAND_ALT3"]
        # the tilts are unsigned (from the vertical): a fall onto its back, away from a 31 deg lean,
        # reads |90 - 31|, no more than a fall forward; so the bound is from upright, and clear of the lean
        tip_rad = max(math.radians(p["LNDMC_TIP_DEG"]), g.air.trim_tilt() + math.radians(self.TIP_PAST_TRIM_DEG))
        if low and st.tilt > tip_rad:
            g.event(st.t, "Tip-over detected: motors off", 4)
            return self._landed(g, st)
        still = st.h < g.h_rest + 0.25 and abs(st.vd) < 0.3
        if not still:
            self.t_still = None
        elif self.t_still is None:
            self.t_still = st.t
        elif st.t - self.t_still >= self.T_CONTACT_S:
            return self._landed(g, st)
        return False

    def _landed(self, g, st):
        g.landed = ON_GROUND
        g.t_landed = st.t
        g.event(st.t, "Landing detected")
        return True


# --- the state machine -----------------------------------------------------------------------------------
@dataclass
class Event:
    t_s: float
    text: str
    severity: int = 6           # MAV_SEVERITY_INFO


@dataclass
class Guidance:
    """The state machine (module docstring). Commands (:meth:`arm`, :meth:`takeoff`, ...) return
    None when accepted or the reason they are refused; the endpoint turns that into its ACK."""
    air: Airframe
    params: ParamTable
    period_s: float = 0.04
    mode: str = "HOLD"
    vtol: str = MC
    landed: str = ON_GROUND
    armed: bool = False
    motors_on: bool = False
    ready: bool = False
    tasks: list = field(default_factory=list)
    events: list = field(default_factory=list)
    h_rest: float = 0.0
    alt_hold: float = 0.0
    mission: object = None          # the MissionRunner while mode == "MISSION"
    fw_speed: float | None = None   # DO_CHANGE_SPEED (airspeed)
    mc_speed: float | None = None   # DO_CHANGE_SPEED (ground speed, hover)
    t_armed: float | None = None
    t_landed: float | None = None
    _hdg_cmd: float | None = None
    _alt_cmd: float = 0.0
    _takeoff_alt: float | None = None   # a take-off asked for while disarmed (flown at arming)
    home_ne: tuple[float, float] = (0.0, 0.0)
    _x: object = None               # the state vector, for a controller reset at take-off

    # --- helpers the tasks use -------------------------------------------------------------------
    def event(self, t: float, text: str, severity: int = 6) -> None:
        self.events.append(Event(t, text, severity))

    def heading_now(self, st: NavState) -> float:
        return self._hdg_cmd if self._hdg_cmd is not None else st.yaw

    def _set(self, st: NavState, speed: float, alt: float, heading: float, ramp: bool = True) -> None:
        a = self.air
        a.speed.set(speed)
        if ramp:            # altitude setpoint ramped at the climb / sink rates
            fw = self.vtol == FW
            up = self.params["FW_T_CLMB_MAX"] if fw else self.params["MPC_Z_VEL_MAX_UP"]
            dn = self.params["FW_T_SINK_MAX"] if fw else self.params["MPC_Z_VEL_MAX_DN"]
            if self.landed == TAKING_OFF:
                up = self.params["MPC_TKO_SPEED"]
            step = self._alt_cmd
            step = min(alt, step + up * self.period_s) if alt > step else max(alt, step - dn * self.period_s)
            self._alt_cmd = step
        else:
            self._alt_cmd = alt
        a.alt.set(self._alt_cmd)
        h0 = self._hdg_cmd if self._hdg_cmd is not None else st.yaw
        lim = a.heading_rate_max(self.vtol == FW, max(st.airspeed, 1.0))
        dpsi = wrap(heading - h0)
        if lim is not None:
            dpsi = max(-lim * self.period_s, min(lim * self.period_s, dpsi))
        self._hdg_cmd = wrap(h0 + dpsi)
        a.heading.set(self._hdg_cmd)

    def hold_here(self, st: NavState, alt: float) -> None:
        if self.vtol in (FW, TO_FW):
            self.cruise(st, self.heading_now(st), alt)
        else:
            tgt = self.air.ctrl.hover_target or (st.n, st.e)
            self.hover_to(st, tgt[0], tgt[1], alt)

    def hover_to(self, st: NavState, n: float, e: float, alt: float, speed: float | None = None,
                 ramp: bool = True) -> None:
        """Hover flight to ``(n, e)`` at ``alt``: the controller's hover target; a vehicle whose
        hover trim cannot fly forwards (``travel_by_heading``: the tilt-wing in still air, which flies
        forwards on its corridor) turns to the point and flies there at a corridor speed that stops
        it, ``sqrt(2 a (d - 1))``, the hover target doing the last metres; one with a
        ``hover_heading`` (a weathervane) holds that heading and the hover target moves it."""
        v = min(speed or self.mc_speed or self.air.mc_speed_max(), self.air.mc_speed_max())
        self.air.set_hover_target((n, e), v)
        self.air.suspend_weathervane(False)
        heading, forward = self.heading_now(st), 0.0
        d = math.hypot(n - st.n, e - st.e)
        wv = self.air.hover_heading(st)
        if wv is not None:
            heading = wv
        elif self.air.travel_by_heading() and d > 3.0:
            heading = math.atan2(e - st.e, n - st.n)
            if abs(wrap(heading - st.yaw)) < math.radians(15.0):
                forward = min(v, math.sqrt(2.0 * self.air.MC_DECEL_M_S2 * (d - 2.0)))
        self._set(st, forward, alt, heading, ramp)

    def cruise_speed(self) -> float:
        lo, hi = self.air.fw_speed_range()
        v = self.fw_speed or self.params["FW_AIRSPD_TRIM"]
        return min(max(v, lo, self.params["FW_AIRSPD_MIN"]), hi, self.params["FW_AIRSPD_MAX"])

    def cruise(self, st: NavState, course: float, alt: float) -> None:
        """Fly ``course`` (rad, over the ground) at the cruise airspeed and ``alt``."""
        self.air.set_hover_target(None, 0.0)
        va = self.cruise_speed()
        w_perp = -st.wind_n * math.sin(course) + st.wind_e * math.cos(course)
        psi = course - math.asin(max(-0.9, min(0.9, w_perp / va)))
        self._set(st, va, alt, psi)

    def turn_radius(self, st: NavState) -> float:
        """The radius the paths are planned with at the cruise airspeed (m): the vehicle's planned
        turn rate leaves the path follower a margin for its corrections."""
        v = self.cruise_speed()
        return v / self.air.turn_rate_plan(v)

    def turn_radius_flown(self) -> float:
        """The radius the vehicle turns at at the cruise airspeed (its turn-rate limit), m."""
        v = self.cruise_speed()
        return v / self.air.turn_rate_max(v)

    def turn_anticipation(self, st: NavState, chi_q: float, next_ne, task) -> float:
        """How far before a waypoint the turn onto the next leg begins: ``R tan(turn / 2)`` with the
        radius the vehicle turns at (its heading rate limit, not the planning margin), plus the
        distance flown while its heading lags the command (``HEADING_LAG_S``)."""
        if next_ne is None:
            return 0.0
        chi_next = math.atan2(next_ne[1] - task.e, next_ne[0] - task.n)
        turn = abs(wrap(chi_next - chi_q))
        v = self.cruise_speed()
        r = self.turn_radius_flown()
        return min(r * math.tan(0.5 * min(turn, 0.9 * math.pi)), 2.0 * r) + v * self.air.HEADING_LAG_S * turn / math.pi

    def follow_line(self, st: NavState, on: float, oe: float, chi_q: float, alt: float) -> None:
        e_py = -math.sin(chi_q) * (st.n - on) + math.cos(chi_q) * (st.e - oe)
        k = 1.0 / max(self.turn_radius(st), 20.0)
        chi_c = chi_q - math.radians(60.0) * (2.0 / math.pi) * math.atan(k * e_py)
        self.cruise(st, chi_c, alt)

    def follow_orbit(self, st: NavState, cn: float, ce: float, rho: float, lam: float, alt: float) -> None:
        d = math.hypot(st.n - cn, st.e - ce)
        phi = math.atan2(st.e - ce, st.n - cn)
        chi_c = phi + lam * (0.5 * math.pi + math.atan(2.0 * (d - rho) / rho))
        self.cruise(st, chi_c, alt)

    def begin_transition(self, to: str, st: NavState) -> None:
        self.vtol = TO_FW if to == FW else TO_MC
        self.event(st.t, "Transition to fixed-wing" if to == FW else "Transition to multicopter")

    def decelerate(self, st: NavState) -> None:
        """Back transition: speed 0 along the current heading at the current altitude."""
        self.air.set_hover_target(None, 0.0)
        self._set(st, 0.0, self.alt_hold, self.heading_now(st))

    # --- the phase and transitions, every step ---------------------------------------------------
    def _update_vtol(self, st: NavState) -> None:
        if self.vtol == TO_FW and self.air.wingborne(st):
            self.vtol = FW
            self.event(st.t, "Transition finished")
        elif self.vtol == TO_MC and self.air.hovering(st):
            self.vtol = MC
            self.air.set_hover_target((st.n, st.e), self.air.mc_speed_max())
            self.event(st.t, "Transition finished")

    def step(self, st: NavState) -> None:
        if not self.armed:
            self.motors_on = False
            return
        if self.mode == "MISSION" and self.mission is not None and not self.tasks and not self.mission.finished:
            self.mission.next_tasks(self, st)
        if self.landed == ON_GROUND and not self.tasks:
            self.motors_on = False
            if self.t_landed is not None:
                delay = self.params["COM_DISARM_LAND"]
                if delay >= 0 and st.t - self.t_landed >= delay:
                    self.disarm(st.t, "landed")
            else:
                pre = self.params["COM_DISARM_PRFLT"]
                if pre > 0 and self.t_armed is not None and st.t - self.t_armed > pre:
                    self.disarm(st.t, "no take-off within COM_DISARM_PRFLT")
            return
        self.motors_on = True
        if self.landed == TAKING_OFF and st.h > self.h_rest + 1.0:
            self.landed = IN_AIR
        self._update_vtol(st)
        if not self.tasks:
            self.hold_here(st, self.alt_hold)
            return
        task = self.tasks[0]
        if not getattr(task, "_started", False):
            task._started = True
            task.start(self, st)
        if task.step(self, st):
            self.tasks.pop(0)
            if isinstance(task, (Climb, Goto, Loiter)):
                self.alt_hold = task.alt_m
            if self.mission is not None and self.mode == "MISSION":
                self.mission.task_done(self, st, task)
            if not self.tasks and self.mode == "TAKEOFF":
                self.set_mode_hold(st)
            if self.landed == ON_GROUND:
                self.motors_on = False

    # --- commands (from the endpoint, in the simulation thread) -------------------------------------
    def arm(self, st: NavState) -> str | None:
        if self.armed:
            return None
        if not self.ready:
            return "Arming denied: system not ready (estimates not valid yet)"
        if self.landed != ON_GROUND:
            return "Arming denied: not landed"
        self.armed = True
        self.t_armed, self.t_landed = st.t, None
        self.h_rest = st.h
        self.tasks.clear()
        self.event(st.t, "Armed by external command")
        if self.mode == "TAKEOFF":              # a take-off asked for while disarmed: now
            return self.takeoff(st, self._takeoff_alt)
        self.mode = "HOLD" if self.mode not in ("MISSION",) else self.mode
        return None

    def disarm(self, t: float, why: str = "", force: bool = False) -> str | None:
        if not self.armed:
            return None
        if self.landed != ON_GROUND and not force:
            return "Disarming denied: not landed"
        self.armed = False
        self.motors_on = False
        self.t_armed = self.t_landed = None
        self.tasks.clear()
        self.mode = "HOLD"
        self.event(t, "Disarmed" + (f" ({why})" if why else ""))
        return None

    def takeoff(self, st: NavState, alt_m: float | None = None) -> str | None:
        """Take off to ``alt_m`` above home (None: ``MIS_TAKEOFF_ALT``).  Disarmed on the ground, as
        PX4 does: the mode becomes TAKEOFF and arming takes off (QGroundControl's Takeoff button
        sends the take-off first and arms once it is accepted)."""
        if self.landed != ON_GROUND:
            return "Takeoff denied: already flying"
        if not self.armed:
            if not self.ready:
                return "Takeoff denied: system not ready (estimates not valid yet)"
            self.mission_pause()
            self.mode, self._takeoff_alt = "TAKEOFF", alt_m
            return None
        alt = self.params["MIS_TAKEOFF_ALT"] if alt_m is None or not math.isfinite(alt_m) else alt_m
        self._start_flight(st)
        self.mode = "TAKEOFF"
        self.tasks = [Climb(self.h_rest + alt)]
        self.alt_hold = self.h_rest + alt
        self.event(st.t, f"Takeoff to {alt:.1f} m above home")
        return None

    def _start_flight(self, st: NavState) -> None:
        self.air.ctrl.reset(round(st.t * 1e6), self._x)
        self._alt_cmd = st.h
        self._hdg_cmd = st.yaw
        self.air.set_hover_target((st.n, st.e), self.air.mc_speed_max())
        self.landed = TAKING_OFF
        self.vtol = MC

    def set_mode_hold(self, st: NavState, quiet: bool = False) -> str | None:
        self.mode = "HOLD"
        self.mission_pause()
        if self.landed == ON_GROUND:
            self.tasks.clear()
            return None
        self.tasks = [HoldHere()]
        if self.vtol == TO_MC:
            self.tasks.insert(0, Transition(MC))
        elif self.vtol == TO_FW:
            self.tasks.insert(0, Transition(FW))
        return None

    def mission_pause(self) -> None:
        """Leaving the mission: its current item is flown again from its start when it resumes."""
        if self.mission is not None:
            self.mission._active = None

    def start_mission(self, st: NavState) -> str | None:
        if self.mission is None or not self.mission.items:
            return "Mission denied: no mission uploaded"
        if self.mission.finished:
            self.mission.set_current(0)
        self.mode = "MISSION"
        self.tasks.clear()
        self.mission._active = None
        return None

    def transition(self, st: NavState, to: str) -> str | None:
        if self.landed in (ON_GROUND, TAKING_OFF) or not self.armed:
            return "Transition denied: vehicle landed" if self.landed == ON_GROUND else \
                "Transition denied: taking off"
        if (to == FW and self.vtol in (FW, TO_FW)) or (to == MC and self.vtol in (MC, TO_MC)):
            return None
        if self.landed == LANDING:
            return "Transition denied: landing"
        self.mission_pause()
        self.mode = "HOLD"
        self.tasks = [Transition(to), HoldHere()]
        return None

    def rtl(self, st: NavState) -> str | None:
        if not self.armed or self.landed == ON_GROUND:
            return "RTL denied: not flying"
        self.mission_pause()
        self.mode = "RTL"
        p = self.params
        alt = max(st.h, self.h_rest + p["RTL_RETURN_ALT"])
        hn, he = self.home_ne
        tasks: list = []
        if self.vtol == TO_FW:
            tasks.append(Transition(FW))
        if self.vtol == TO_MC:
            tasks.append(Transition(MC))
        tasks.append(Climb(alt))
        fw = self.vtol in (FW, TO_FW)
        if fw:
            tasks.append(BackTransitionAt(hn, he, alt))
        tasks.append(Goto(hn, he, alt, acc_m=2.0))
        tasks.append(Land(hn, he))
        self.tasks = tasks
        self.event(st.t, "RTL: climbing to %.0f m, then home" % (alt - self.h_rest))
        return None

    def land(self, st: NavState) -> str | None:
        if not self.armed or self.landed == ON_GROUND:
            return "Land denied: not flying"
        self.mission_pause()
        self.mode = "LAND"
        tasks: list = []
        if self.vtol in (FW, TO_FW):
            tasks.append(Transition(MC))
        tasks.append(Land())
        self.tasks = tasks
        return None

    def reposition(self, st: NavState, n: float, e: float, alt: float | None, speed: float | None) -> str | None:
        if not self.armed or self.landed == ON_GROUND:
            return "Reposition denied: not flying"
        self.mission_pause()
        self.mode = "HOLD"
        a = self.alt_hold if alt is None else alt
        if self.vtol in (FW, TO_FW):
            self.tasks = [Goto(n, e, a), Loiter(n, e, a)]
        else:
            self.tasks = [Goto(n, e, a, speed_m_s=speed, acc_m=1.0), Loiter(n, e, a)]
        return None

    def change_altitude(self, st: NavState, alt: float) -> str | None:
        """Keep the position, go to ``alt`` (DO_REPOSITION with no position: QGC's Change Altitude)."""
        if not self.armed or self.landed == ON_GROUND:
            return "Reposition denied: not flying"
        if self.vtol in (MC, TO_MC):
            return self.reposition(st, st.n, st.e, alt, None)
        self.set_mode_hold(st)
        self.alt_hold = alt             # the loiter ahead that HoldHere starts is flown at it
        return None

    def orbit(self, st: NavState, cn: float, ce: float, alt: float, radius: float, speed: float,
              angle_rad: float | None) -> str | None:
        """MAV_CMD_DO_ORBIT (:class:`Orbit`); the mode is HOLD (PX4 has an orbit mode: POSCTL/ORBIT)."""
        if not self.armed or self.landed == ON_GROUND:
            return "Orbit denied: not flying"
        if not (math.isfinite(radius) and 1.0 <= abs(radius) <= 10000.0):
            return f"Orbit denied: radius {radius:g} m (1..10000 m)"
        self.mission_pause()
        self.mode = "HOLD"
        self.alt_hold = alt
        self.tasks = [Orbit(cn, ce, radius, speed, alt, angle_rad)]
        return None

    def figure_eight(self, st: NavState, cn: float, ce: float, alt: float | None, major: float, minor: float,
                     orientation: float) -> str | None:
        if not self.armed or self.landed == ON_GROUND:
            return "Figure-eight denied: not flying"
        if self.vtol not in (FW, TO_FW):
            return "Figure-eight denied: fixed-wing flight only"
        if not (math.isfinite(major) and math.isfinite(minor) and minor > 0 and abs(major) > 2.0 * minor):
            return f"Figure-eight denied: radii {major:g}/{minor:g} m (|major| > 2 minor > 0)"
        if minor < self.turn_radius(st) * 0.8:
            return f"Figure-eight denied: a {minor:.0f} m circle is tighter than the {self.turn_radius(st):.0f} m turn"
        self.mission_pause()
        self.mode = "HOLD"
        self.tasks = [FigureEight(cn, ce, self.alt_hold if alt is None else alt, major, minor,
                                  orientation if math.isfinite(orientation) else 0.0)]
        return None

    def change_speed(self, kind: int, speed: float) -> str | None:
        """DO_CHANGE_SPEED: ``speed`` -1 leaves it unchanged, -2 returns to the default (MAVLink)."""
        if not math.isfinite(speed) or speed == -1.0:
            return None if speed == -1.0 else "Speed change denied: not a number"
        if speed == -2.0:
            self.fw_speed = self.mc_speed = None
            return None
        if kind in (0, 1) and self.vtol in (FW, TO_FW) or kind == 0:
            lo, hi = self.air.fw_speed_range()
            if not lo <= speed <= hi:
                return f"Speed change denied: {speed:g} m/s outside the vehicle's {lo:g}..{hi:g} m/s"
            self.fw_speed = speed
        else:
            self.mc_speed = min(max(speed, 0.5), self.air.mc_speed_max())
        return None


def figure_eight_path(cn: float, ce: float, major: float, minor: float, orientation: float,
                      step_m: float = 2.0) -> list[tuple[float, float]]:
    """PX4's figure-eight (``MAV_CMD_DO_FIGURE_EIGHT``) as a closed polyline (N, E m): two circles of
    radius ``minor`` centred ``|major| - minor`` either side of the centre along the major axis
    (at ``orientation`` rad from north), joined by the two tangents that cross at the centre;
    ``major > 0`` flies the first (forward) lobe clockwise (seen from above), the other one
    counter-clockwise; ``major < 0`` the mirror image.  Starts at the centre, heading into the
    forward lobe on its left (west, at orientation 0) side, as PX4's test orders its points."""
    d, m = abs(major) - minor, minor
    if d <= m:
        raise ValueError("|major radius| must exceed twice the minor radius")
    phi = math.asin(m / d)
    L = math.sqrt(d * d - m * m)
    pts: list[tuple[float, float]] = []

    def line(a, b):
        n = max(2, int(math.hypot(b[0] - a[0], b[1] - a[1]) / step_m))
        pts.extend((a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n) for k in range(n))

    def arc(cx, th0, th1):
        n = max(2, int(abs(th1 - th0) * m / step_m))
        pts.extend((cx + m * math.cos(th0 + (th1 - th0) * k / n), m * math.sin(th0 + (th1 - th0) * k / n))
                   for k in range(n))
    t1 = (L * math.cos(phi), -L * math.sin(phi))        # forward lobe, left tangent point
    t2 = (L * math.cos(phi), L * math.sin(phi))
    a1 = math.atan2(t1[1], t1[0] - d)
    a2 = math.atan2(t2[1], t2[0] - d)
    line((0.0, 0.0), t1)
    arc(d, a1, a2 + 2.0 * math.pi if a2 < a1 else a2)    # clockwise: increasing angle, through the tip
    line(t2, (-t2[0], -t2[1]))                           # through the centre to the other lobe
    b1 = math.atan2(-t2[1], -t2[0] + d)
    b2 = math.atan2(-t1[1], -t1[0] + d)
    arc(-d, b1, b2 - 2.0 * math.pi if b2 > b1 else b2)   # counter-clockwise: decreasing angle
    line((-t1[0], -t1[1]), (0.0, 0.0))
    sgn = 1.0 if major > 0 else -1.0
    c, s = math.cos(orientation), math.sin(orientation)
    return [(cn + c * a - s * sgn * b, ce + s * a + c * sgn * b) for a, b in pts]


@dataclass
class FigureEight(Task):
    """Fly :func:`figure_eight_path` for ever (wing-borne): the line vector field on the polyline's
    segment nearest the vehicle, its direction taken ``V HEADING_LAG_S / 2`` ahead along the path
    (the heading's lag partly made up for in the curves)."""
    cn: float
    ce: float
    alt_m: float
    major: float
    minor: float
    orientation: float
    name: str = "figure-eight"
    pts: list | None = None
    i: int | None = None

    def start(self, g, st):
        self.pts = figure_eight_path(self.cn, self.ce, self.major, self.minor, self.orientation)

    def step(self, g, st):
        pts, n = self.pts, len(self.pts)

        def dist2(k):
            return (pts[k][0] - st.n) ** 2 + (pts[k][1] - st.e) ** 2
        if self.i is None:
            # joined where the path runs the way the vehicle flies (no U-turn onto it)
            def along(k):
                a, b = pts[k], pts[(k + 1) % n]
                return (b[0] - a[0]) * st.vn + (b[1] - a[1]) * st.ve
            same_way = [k for k in range(n) if along(k) > 0.0] or list(range(n))
            self.i = min(same_way, key=dist2)
        else:
            # forward only, by what the vehicle can fly in a step (points 2 m apart): the crossing
            # is not a shortcut, and the path never runs ahead of a vehicle that is off it
            self.i = min(((self.i + k) % n for k in range(-3, 12)), key=dist2)
        i = self.i
        a, b = pts[i], pts[(i + 1) % n]
        chi_seg = math.atan2(b[1] - a[1], b[0] - a[0])
        e_py = -math.sin(chi_seg) * (st.n - a[0]) + math.cos(chi_seg) * (st.e - a[1])
        v = g.cruise_speed()
        # half the lag ahead and a stiff field: 1.1-1.3 m from the figure (offline, both vehicles),
        # against 4.8-20 m with the whole lag and k = 1 / (minor / 2)
        ahead = int(0.5 * v * g.air.HEADING_LAG_S / 2.0)        # points are ~2 m apart
        a2, b2 = pts[(i + ahead) % n], pts[(i + ahead + 1) % n]
        chi_q = math.atan2(b2[1] - a2[1], b2[0] - a2[0])
        k = 3.0 / max(0.5 * self.minor, 20.0)
        g.cruise(st, chi_q - math.radians(80.0) * (2.0 / math.pi) * math.atan(k * e_py), self.alt_m)
        return False


@dataclass
class Orbit(Task):
    """MAV_CMD_DO_ORBIT: circle ``(cn, ce)`` at ``|radius|`` m (positive: clockwise seen from above,
    as MAVLink's) at ``alt_m``; for ``angle_rad`` (None: until told otherwise).  Wing-borne the
    loiter's guidance field at the turn radius or more; in hover the hover target led along the
    circle at ``speed`` m/s (a carrot a fixed angle ahead, at most 0.6 rad)."""
    cn: float
    ce: float
    radius: float
    speed: float
    alt_m: float
    angle_rad: float | None = None
    name: str = "orbit"
    angle: float = 0.0
    _phi_prev: float | None = None

    def step(self, g, st):
        lam = 1.0 if self.radius >= 0 else -1.0
        rho = abs(self.radius)
        phi = math.atan2(st.e - self.ce, st.n - self.cn)
        if g.vtol in (FW, TO_FW):
            rho = max(rho, g.turn_radius(st))
            g.follow_orbit(st, self.cn, self.ce, rho, lam, self.alt_m)
        else:
            lead = lam * min(0.6, max(self.speed, 1.0) * 1.5 / max(rho, 1.0))
            g.hover_to(st, self.cn + rho * math.cos(phi + lead), self.ce + rho * math.sin(phi + lead), self.alt_m,
                       self.speed)
        on_circle = abs(math.hypot(st.n - self.cn, st.e - self.ce) - rho) < 0.25 * rho + 2.0
        if self._phi_prev is not None:
            self.angle += abs(wrap(phi - self._phi_prev))
        self._phi_prev = phi if on_circle else None
        return self.angle_rad is not None and self.angle >= self.angle_rad


@dataclass
class HoldHere(Task):
    """Hold where the vehicle is when the task begins: hover over the point, or (wing-borne) loiter
    on a circle ahead of it, as PX4 does after a front transition; never done."""
    name: str = "hold"
    inner: Loiter | None = None

    def step(self, g, st):
        if self.inner is None:
            if g.vtol in (FW, TO_FW):
                r = g.params["NAV_LOITER_RAD"]
                rho = max(r, g.turn_radius(st))
                psi = g.heading_now(st)
                self.inner = Loiter(st.n + rho * math.cos(psi), st.e + rho * math.sin(psi), g.alt_hold, r)
            else:
                self.inner = Loiter(st.n, st.e, st.h)
        return self.inner.step(g, st)


@dataclass
class BackTransitionAt(Task):
    """Fly to ``(n, e)`` wing-borne and back-transition so as to stop over it: home on the point
    (course = its bearing) and start the back transition ``d_stop = V^2 / (2 VT_B_DEC_MSS)`` before
    it once the course points at it (within 30 deg); closer than that and not pointing at it, or
    within ``2 R`` and more than 60 deg off (where homing would circle it), fly straight on until
    ``d_stop + R`` away (``R`` the radius it turns at), then home again.

    Homing closes a course loop around the airframe's heading loop: the course commanded is the
    bearing plus ``bias``, ``d bias/dt = HOMING_KI wrap(bearing - course)`` while the course is
    within ``HOMING_NEAR`` of the bearing (held outside it, as in a turn), ``|bias| <=
    HOMING_BIAS_MAX``. Without it the built-in tilt-wing, whose wing-borne heading settled 13-16 deg
    off its command in 5 m/s of wind and light turbulence, came in 21-30 deg off the bearing from
    500 m, was not aligned at ``d_stop`` and flew out 894 m and back before its back transition
    (disarmed 172.9 s after the RTL; issue 22).
    Done when it hovers."""
    n: float
    e: float
    alt_m: float
    name: str = "approach"
    outbound: bool = False
    out_course: float = 0.0
    trans: Transition | None = None
    bias: float = 0.0

    HOMING_KI = 0.1                     # 1/s
    HOMING_NEAR = math.radians(45.0)
    HOMING_BIAS_MAX = math.radians(30.0)

    def step(self, g, st):
        if self.trans is not None:
            return self.trans.step(g, st)
        dn, de = self.n - st.n, self.e - st.e
        d = math.hypot(dn, de)
        brg = math.atan2(de, dn)
        v = max(st.ground_speed, 1.0)
        d_stop = v * v / (2.0 * g.params["VT_B_DEC_MSS"])
        course = math.atan2(st.ve, st.vn)
        err = abs(wrap(course - brg))
        aligned = err < math.radians(30.0)
        r_turn = g.turn_radius_flown()
        if self.outbound:
            if d > d_stop + r_turn:
                self.outbound = False
            g.cruise(st, self.out_course, self.alt_m)
            return False
        if d < 2.0 * r_turn and err > math.radians(60.0) and d > d_stop:
            # the point inside the turning circle: turning at it would circle it; straight on first
            self.outbound, self.out_course = True, course
            g.cruise(st, course, self.alt_m)
            return False
        if d <= d_stop:
            if aligned:
                self.trans = Transition(MC)
                self.trans.start(g, st)
                return False
            # a fixed course (the one now): commanding the course it flies would feed the
            # controller's lagging heading reference back into a turn that never ends
            self.outbound, self.out_course = True, course
            g.cruise(st, course, self.alt_m)
            return False
        e_chi = wrap(brg - course)
        if abs(e_chi) < self.HOMING_NEAR and st.ground_speed > 1.0:
            self.bias = max(-self.HOMING_BIAS_MAX, min(self.HOMING_BIAS_MAX, self.bias + self.HOMING_KI * e_chi * g.period_s))
        g.cruise(st, brg + self.bias, self.alt_m)
        return False
