"""PX4 airframe files: the parameters they set, and PX4's control allocation built from them.

An airframe file is a posix shell script of ``param set-default NAME VALUE`` lines (PX4's
``ROMFS/px4fmu_common/init.d-posix/airframes``); :func:`read_airframe` collects those values
(comments and other commands are skipped).

:func:`effectiveness` builds what PX4's control allocator builds from them: for each output
``PWM_MAIN_FUNCn`` (101.. motors, 201.. servos), the torque (roll, pitch, yaw) and thrust a
positive output produces in PX4's body frame, by PX4's own rules
(``ActuatorEffectivenessRotors``: ``thrust = CT axis``, ``moment = CT (p x axis) - CT KM axis``
with ``axis = (0, 0, -1)`` for an untilted rotor; ``ActuatorEffectivenessControlSurfaces``:
``(TRQ_R, TRQ_P, TRQ_Y)``).  The tests compare it, output by output, with what the vehicle's
physics does through the bridge's output map: the same signs, or the autopilot pushes the wrong
way.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_PARAM = re.compile(r"^\s*param\s+set-default\s+([A-Z0-9_]+)\s+(\S+)")
MOTOR_FUNCS = range(101, 113)       # Motor 1..12
SERVO_FUNCS = range(201, 209)       # Servo 1..8


def read_airframe(path: str | Path) -> dict[str, float]:
    """``{NAME: value}`` of every ``param set-default`` line (the last one wins)."""
    out: dict[str, float] = {}
    for line in Path(path).read_text().splitlines():
        m = _PARAM.match(line.split("#", 1)[0])
        if m:
            out[m.group(1)] = float(m.group(2))
    return out


@dataclass(frozen=True)
class OutputEffect:
    """What a positive value on one PX4 output does, by PX4's allocation model."""
    index: int                  # HIL_ACTUATOR_CONTROLS index (PWM_MAIN_FUNC<index+1>)
    function: int               # 101.. motor, 201.. servo
    torque: np.ndarray          # roll, pitch, yaw (PX4 body frame), per unit output
    thrust: np.ndarray          # x, y, z


def effectiveness(params: dict[str, float]) -> list[OutputEffect]:
    """Per assigned output, PX4's torque and thrust per unit positive output (module docstring)."""
    get = params.get
    out = []
    for i in range(16):
        func = int(get(f"PWM_MAIN_FUNC{i + 1}", 0))
        if func in MOTOR_FUNCS:
            r = func - 101
            ct = get(f"CA_ROTOR{r}_CT", 6.5)
            km = get(f"CA_ROTOR{r}_KM", 0.05)
            p = np.array([get(f"CA_ROTOR{r}_PX", 0.0), get(f"CA_ROTOR{r}_PY", 0.0), get(f"CA_ROTOR{r}_PZ", 0.0)])
            axis = np.array([get(f"CA_ROTOR{r}_AX", 0.0), get(f"CA_ROTOR{r}_AY", 0.0), get(f"CA_ROTOR{r}_AZ", -1.0)])
            axis = axis / np.linalg.norm(axis)
            out.append(OutputEffect(i, func, ct * np.cross(p, axis) - ct * km * axis, ct * axis))
        elif func in SERVO_FUNCS:
            s = func - 201
            n_cs = int(get("CA_SV_CS_COUNT", 0))
            if s < n_cs:
                trq = np.array([get(f"CA_SV_CS{s}_TRQ_R", 0.0), get(f"CA_SV_CS{s}_TRQ_P", 0.0),
                                get(f"CA_SV_CS{s}_TRQ_Y", 0.0)])
                out.append(OutputEffect(i, func, trq, np.zeros(3)))
    return out
