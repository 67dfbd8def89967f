"""International Standard Atmosphere, troposphere (0-11 km), ISO 2533:1975 / ICAO Doc 7488.

``T = T0 + L h``, ``p = p0 (T/T0)^(-g0/(L R))``, ``rho = p/(R T)`` with geopotential altitude
``h`` in metres above mean sea level (the geometric/geopotential difference is below 0.2 % at
11 km and ignored).  Above 11 km the isothermal stratosphere law is used up to 20 km; the
vehicles here never get there, but the function stays finite for any input.
"""
from __future__ import annotations

import math

from .jit import jit

T0_K = 288.15            # sea-level temperature, K (ISA)
P0_PA = 101325.0         # sea-level pressure, Pa (ISA)
RHO0_KG_M3 = 1.225       # sea-level density, kg/m^3 (ISA)
LAPSE_K_M = -0.0065      # tropospheric lapse rate, K/m (ISA)
R_AIR_J_KG_K = 287.05287  # specific gas constant of dry air, J/(kg K) (ISA)
G0_M_S2 = 9.80665        # standard gravity, m/s^2 (ISA)
H_TROPOPAUSE_M = 11000.0

_EXP = -G0_M_S2 / (LAPSE_K_M * R_AIR_J_KG_K)  # 5.25588


@jit
def isa(alt_msl_m: float) -> tuple[float, float, float]:
    """Temperature (K), static pressure (Pa) and density (kg/m^3) at ``alt_msl_m`` metres MSL."""
    h = min(max(alt_msl_m, -1000.0), 20000.0)
    if h <= H_TROPOPAUSE_M:
        t = T0_K + LAPSE_K_M * h
        p = P0_PA * (t / T0_K) ** _EXP
    else:
        t = T0_K + LAPSE_K_M * H_TROPOPAUSE_M
        p11 = P0_PA * (t / T0_K) ** _EXP
        p = p11 * math.exp(-G0_M_S2 * (h - H_TROPOPAUSE_M) / (R_AIR_J_KG_K * t))
    return t, p, p / (R_AIR_J_KG_K * t)


@jit
def pressure_altitude_m(p_pa: float) -> float:
    """The ISA altitude MSL (m) of static pressure ``p_pa``: :func:`isa` inverted (what a
    barometric altimeter set to 1013.25 hPa reads), ``h = (T0/L)((p/p0)^(1/EXP) - 1)`` below
    11 km, the isothermal law above."""
    t11 = T0_K + LAPSE_K_M * H_TROPOPAUSE_M
    p11 = P0_PA * (t11 / T0_K) ** _EXP
    if p_pa >= p11:
        return T0_K / LAPSE_K_M * ((p_pa / P0_PA) ** (1.0 / _EXP) - 1.0)
    return H_TROPOPAUSE_M - R_AIR_J_KG_K * t11 / G0_M_S2 * math.log(p_pa / p11)
