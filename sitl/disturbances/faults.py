"""Faults at a time (``[[faults]]`` in a scenario): inputs to the physics changed outside the
derivatives, in MAVLink's INJECT_FAILURE vocabulary (``FAILURE_UNIT`` / ``FAILURE_TYPE``, the names
MAVSDK's Failure plugin uses), so that a scenario and a ground station say the same thing.

Actuators (the commands on their way to the physics, every chunk of physics steps):

* ``unit = "motor"``, ``instance`` an actuator name: ``type = "off"`` (out: command 0, the rotor spins
  down with its own lag), ``"wrong"`` with ``thrust_fraction`` f (a degraded motor: thrust goes as the
  rotor speed squared, so the speed command is scaled by ``sqrt(f)``), ``"ok"`` (restored);
* ``unit = "servo"``: ``"stuck"`` (held at the command it had when it stuck), ``"wrong"`` with
  ``position`` (jammed at that normalised command), ``"ok"``;
* ``unit = "battery"``: ``"wrong"`` with ``resistance_factor`` k (sag: the pack's internal resistance
  times k, its voltage drops under load by k times as much), ``"off"`` (every motor stops), ``"ok"``.

Sensors (``sensor_accel``, ``sensor_gyro``, ``sensor_mag``, ``sensor_baro``, ``sensor_airspeed``,
``sensor_gps``: off, stuck, wrong, garbage, delayed, ok) act on what the autopilot bridge sends
(:mod:`sitl.disturbances.sensor_faults`); this schedule leaves them alone.
"""
from __future__ import annotations

import importlib
import math
from dataclasses import dataclass

import numpy as np

UNITS = ("motor", "servo", "battery")
SENSOR_UNITS = ("sensor_gyro", "sensor_accel", "sensor_mag", "sensor_baro", "sensor_gps", "sensor_airspeed")
TYPES = {"motor": ("ok", "off", "wrong"), "servo": ("ok", "stuck", "wrong"), "battery": ("ok", "off", "wrong")}


@dataclass(frozen=True)
class Fault:
    t_s: float
    unit: str
    type: str
    instance: str | None = None
    thrust_fraction: float | None = None
    position: float | None = None
    resistance_factor: float | None = None
    bias: float | tuple[float, ...] | None = None       # sensor units (sensor_faults)
    scale: float | None = None
    sigma: float | None = None
    delay_s: float | None = None

    def describe(self) -> str:
        what = {"off": "off", "stuck": "stuck", "ok": "restored"}.get(self.type)
        if self.unit.startswith("sensor_") and what is None:
            what = (f"delayed {self.delay_s:g} s" if self.type == "delayed" else
                    f"garbage (sigma {self.sigma:g})" if self.type == "garbage" else
                    "wrong (" + ", ".join(p for p in (f"scale {self.scale:g}" if self.scale is not None else "",
                                                      f"bias {self.bias}" if self.bias is not None else "") if p) + ")")
        if what is None:
            what = (f"at {100 * self.thrust_fraction:.0f} % thrust" if self.unit == "motor" else
                    f"jammed at {self.position:g}" if self.unit == "servo" else
                    f"internal resistance x{self.resistance_factor:g}")
        return f"{self.unit} {self.instance or ''} {what}".replace("  ", " ")


class FaultSchedule:
    """The scenario's faults against one vehicle: :meth:`apply` gives the commands the physics gets."""

    def __init__(self, faults: tuple[Fault, ...], vehicle):
        self.faults = sorted((f for f in faults if f.unit in UNITS), key=lambda f: f.t_s)
        self.vehicle = vehicle
        names = [a.name for a in vehicle.actuators]
        self.index = {n: i for i, n in enumerate(names)}
        self.motors = [i for i, a in enumerate(vehicle.actuators) if a.unit == "rad/s"]
        self.scale = np.ones(len(names))            # motor speed scale
        self._out = np.zeros(len(names))
        self.hold: dict[int, float | None] = {}     # servo: held command (None: to be taken at the fault)
        self.k_next = 0
        self.applied: list[dict] = []
        self.p_rint = importlib.import_module(type(vehicle).__module__).P_RINT
        self.r0 = float(vehicle.params[0][self.p_rint])
        self._injected: list[Fault] = []        # from another thread (a ground station's INJECT_FAILURE)

    def inject(self, f: Fault) -> None:
        """A fault to apply at the next chunk (thread-safe: list.append is atomic)."""
        self._injected.append(f)

    def _fire(self, f: Fault, t_s: float, u: np.ndarray) -> None:
        if f.unit == "motor":
            i = self.index[f.instance]
            self.scale[i] = {"ok": 1.0, "off": 0.0}.get(f.type, math.sqrt(f.thrust_fraction or 0.0))
        elif f.unit == "servo":
            i = self.index[f.instance]
            if f.type == "ok":
                self.hold.pop(i, None)
            else:
                self.hold[i] = float(u[i]) if f.type == "stuck" else float(f.position)
        elif f.unit == "battery":
            if f.type == "off":
                self.scale[self.motors] = 0.0
            elif f.type == "ok":
                self.scale[self.motors] = 1.0
                self.vehicle.params[0][self.p_rint] = self.r0
            else:
                self.vehicle.params[0][self.p_rint] = self.r0 * f.resistance_factor
        self.applied.append({"t_s": round(t_s, 6), "fault": f.describe()})

    def apply(self, t_s: float, u: np.ndarray) -> np.ndarray:
        """The commands for the chunk starting at ``t_s`` (``u`` itself when nothing is active)."""
        while self.k_next < len(self.faults) and self.faults[self.k_next].t_s <= t_s + 1e-12:
            self._fire(self.faults[self.k_next], t_s, u)
            self.k_next += 1
        while self._injected:
            self._fire(self._injected.pop(0), t_s, u)
        if not self.applied:
            return u
        out = np.multiply(u, self.scale, out=self._out)        # no array made per chunk
        for i, v in self.hold.items():
            out[i] = v
        return out


def check_fault(f: Fault, actuators, where: str) -> str | None:
    """What is wrong with ``f`` for a vehicle with these actuators (None: nothing)."""
    by = {a.name: a for a in actuators}
    if f.unit in ("motor", "servo"):
        a = by.get(f.instance)
        kind = "rad/s" if f.unit == "motor" else "rad"
        names = [a.name for a in actuators if a.unit == kind]
        if a is None or a.unit != kind:
            return f"instance: a {f.unit} of this vehicle ({', '.join(names)}), got {f.instance!r}"
        if f.unit == "servo" and f.type == "wrong" and not (f.position is not None and a.cmd_min <= f.position <= a.cmd_max):
            return f"position: a command in [{a.cmd_min:g}, {a.cmd_max:g}] for a jammed servo, got {f.position!r}"
    return None
