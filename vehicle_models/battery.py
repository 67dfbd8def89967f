"""LiPo pack: rest voltage from the state of charge, internal resistance, a constant-power load.

Both vehicles draw electrical power ``P`` (W) from one pack of ``n`` cells in series::

    V_oc  = n v_cell(SOC),           SOC = 1 - Q_used / Q_capacity
    V     = V_oc - R I,  I = P / V   =>   V = (V_oc + sqrt(V_oc^2 - 4 R P)) / 2
    dQ_used/dt = I / 3.6             (mAh/s, I in A)

the larger root of the load line (the stable operating point).  Past the pack's maximum power
``V_oc^2 / (4 R)`` there is no operating point; the pack then sits at ``V_oc / 2`` and the motors'
available speed (below) falls until the load fits.  ``v_cell`` is a LiPo rest-voltage curve
(4.20 V full, 3.27 V at the rated capacity) with an over-discharge tail that collapses to 0 V at
10 % past it, so a pack flown past empty loses its thrust instead of running on forever.

The electronic speed controllers hold the commanded rotor speed while the pack has the headroom
(PX4 and the built-in controllers command rotor speed): a motor whose ``max_rotor_speed`` is
reached at the nominal voltage ``V_nom`` can turn at most ``Omega_max V / V_nom``, so sag costs
thrust only near full command and as the pack empties.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import jit_inline

# LiPo open-circuit (rested) cell voltage against state of charge; the common hobby LiPo chart
# (e.g. the table RC chargers and flight controllers' "voltage to percent" estimators use), with
# the over-discharge tail below 0 an assumption: 2.5 V at -5 %, 0 V at -10 %.
SOC_PTS = np.array([-0.10, -0.05, 0.00, 0.05, 0.10, 0.15, 0.20, 0.25, 0.30, 0.35, 0.40, 0.45, 0.50,
                    0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85, 0.90, 0.95, 1.00])
CELL_V_PTS = np.array([0.00, 2.50, 3.27, 3.61, 3.69, 3.71, 3.73, 3.75, 3.77, 3.79, 3.80, 3.82, 3.84,
                       3.85, 3.87, 3.91, 3.95, 3.98, 4.02, 4.08, 4.11, 4.15, 4.20])
MIN_CELL_V = 0.05      # a floor for I = P / V once the pack has collapsed


@jit_inline
def cell_rest_voltage(soc: float) -> float:
    """Open-circuit cell voltage (V) at state of charge ``soc`` (1 full, 0 at the rated capacity)."""
    if soc <= SOC_PTS[0]:
        return CELL_V_PTS[0]
    if soc >= SOC_PTS[-1]:
        return CELL_V_PTS[-1]
    i = 0
    while SOC_PTS[i + 1] < soc:
        i += 1
    f = (soc - SOC_PTS[i]) / (SOC_PTS[i + 1] - SOC_PTS[i])
    return CELL_V_PTS[i] + f * (CELL_V_PTS[i + 1] - CELL_V_PTS[i])


@jit_inline
def pack_operating_point(used_mAh: float, capacity_mAh: float, cells: float, r_ohm: float,
                         power_w: float):
    """``(V, I)``: terminal voltage (V) and current (A) of the pack delivering ``power_w``."""
    e = cells * cell_rest_voltage(1.0 - used_mAh / capacity_mAh)
    disc = e * e - 4.0 * r_ohm * power_w
    v = 0.5 * (e + math.sqrt(disc)) if disc > 0.0 else 0.5 * e
    return v, power_w / max(v, cells * MIN_CELL_V)


@jit_inline
def available_speed_fraction(v: float, v_nominal: float) -> float:
    """The fraction of ``max_rotor_speed`` the ESC can reach on ``v`` volts (1 at or above nominal)."""
    return min(1.0, v / v_nominal)
