"""APC 12x5 propeller: thrust, torque and shaft power from APC's tabulated Ct(J, rpm), Cp(J, rpm).

Definitions (APC PER3 file; n in rev/s, D in m, rho in kg/m^3)::

    J  = V / (n D)                 advance ratio, V = axial inflow speed
    Ct = T / (rho n^2 D^4)         T thrust, N
    Cp = P / (rho n^3 D^5)         P shaft power, W;  torque Q = P / (2 pi n), N m

Data: ``data/apc_12x5.csv``, copied from APC's published file PER3_12x5.dat (see the comment
lines at its top for the exact source). APC gives 20 rpm blocks 1000..20000 rpm step 1000 (the
14000 block is labelled 13999 and is used as 14000), each with 30 points from J = 0 (static) to
the zero-thrust advance ratio J ~ 0.63. The values are computed by APC (blade-element/vortex
theory with compressibility, hence Cp rising with rpm), not measured; the 20000 rpm block has a
small Ct bump at J ~ 0.11, kept as published.

Table construction (``load_apc_table``):

* APC prints J to 0.01 only, but each block is uniform in V, so its exact advance ratios are
  J_k = k h (k = 0..29); h is fitted by least squares to the printed J (this reproduces every
  printed J after rounding) and the block is resampled by linear interpolation onto one uniform
  grid J = 0, 0.01, ..., 1.00 shared by all rpm.
* Windmilling, J beyond the data (J_last ~ 0.63, thrust ~ 0): no data. Ct and Cp are extended
  linearly with the least-squares slope of each block's last 4 points (dCt/dJ ~ -0.19 ... -0.30,
  dCp/dJ ~ -0.095 ... -0.134) up to J_STALL = 1.0 and held constant beyond. Reason for 1.0: the
  blade pitch angle at 0.75 R is ~11 deg (APC geometry 12x5-PERF.PE0, twist 11.2 deg at 4.55 in);
  zero thrust at J = 0.63 means an inflow angle atan(J / (0.75 pi)) = 15 deg, i.e. sections at the
  Clark-Y zero-lift angle (~ -4 deg). Lift is taken as linear in angle of attack down to an
  assumed negative stall at ~ -12 deg, reached at inflow angle ~23 deg, i.e. at
  J = 0.75 pi tan(23 deg) ~ 1.0; beyond it the stalled sections no longer follow the linear
  trend. The resulting floors are
  Ct = -0.069 ... -0.089 and Cp = -0.030 ... -0.035 for 1000..16000 rpm (Ct -0.10 ... -0.11,
  Cp -0.020 ... -0.044 at 17000..20000 rpm). Size check at J = 1: drag on the disc area
  T / (0.5 rho V^2 A) = -8 Ct / (pi J^2) = 0.18 ... 0.29 and extracted power
  P / (0.5 rho V^3 A) = -8 Cp / (pi J^3) = 0.05 ... 0.11, plausible for a fixed-pitch windmill and
  well inside momentum theory (Betz limit 16/27). Cp crosses zero at J ~ 0.67 ... 0.68 (up to
  0.79 at 20000 rpm): a freewheeling (unpowered) rotor settles there with a small drag,
  Ct ~ -0.01 (up to 16000 rpm). Holding Ct, Cp bounded for J > 1 keeps
  T = Ct rho n^2 D^4 and Q going to 0 as n -> 0 at any airspeed; the price is that the drag of an
  almost stopped rotor (physically ~ V^2) is under-predicted and belongs in the airframe drag.
* Reverse inflow, J < 0 (air arriving from behind the propeller, e.g. a tailsitter descending in
  hover): no data. Ct and Cp are held at their static (J = 0) values. Blade-element theory alone
  would raise both (larger section angles of attack), but in axial descent the rotor enters the
  vortex-ring state, where the recirculating wake raises the induced inflow, offsetting much of
  that gain, and the thrust fluctuates strongly (Leishman, Principles of Helicopter Aerodynamics,
  2nd ed., ch. 2). Holding the static values is continuous at J = 0, bounded and neutral; the
  windmill-brake state (descent faster than about twice the hover induced velocity) is not
  modelled.
* rpm outside 1000..20000: the rpm lookup is clamped (coefficients of the 1000 or 20000 rpm block;
  the tip Mach number at 20000 rpm is already ~0.94).

Lookup (``prop_coefficients``): bilinear in (rpm, J) on the uniform grids, O(1) index computation,
clamped at the grid edges, so it is continuous everywhere and finite for any finite input.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from .jit import jit_inline

DATA_FILE = Path(__file__).parent / "data" / "apc_12x5.csv"
J_STEP = 0.01          # uniform J grid spacing
J_STALL = 1.0          # end of the linear windmilling extension, coefficients held beyond
RPM0, RPM_STEP, N_RPM = 1000.0, 1000.0, 20
N_POINTS = 30          # APC points per rpm block
N_TAIL = 4             # points used for the windmilling slope
N_MIN_REV_S = 1e-9     # below this shaft speed the propeller produces nothing


def load_apc_table(path: str | os.PathLike[str] | None = None) -> np.ndarray:
    """Read the APC CSV and return the lookup table for ``prop_coefficients``.

    Returns a float64 array of shape (1 + 2 N_RPM, n_J):
    row 0 = ``[J0, dJ, rpm0, drpm, n_J, n_rpm, 0, ...]`` (J0 = 0, dJ = 0.01, rpm0 = 1000 rpm,
    drpm = 1000 rpm, n_J = 101, n_rpm = 20); rows 1..n_rpm = Ct on the J grid for rpm0 + i drpm;
    rows n_rpm+1..2 n_rpm = Cp likewise. Windmilling extension: see the module docstring.
    """
    lines = Path(DATA_FILE if path is None else path).read_text().splitlines()
    lines = [line for line in lines if line.strip() and not line.startswith("#")]
    columns = lines[0].strip().split(",")
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    col = {name: data[:, i] for i, name in enumerate(columns)}
    rpm_blocks = np.round(col["rpm"].reshape(N_RPM, N_POINTS) / RPM_STEP) * RPM_STEP
    expected = RPM0 + RPM_STEP * np.arange(N_RPM)
    if not np.all(rpm_blocks == expected[:, None]):
        raise ValueError(f"{path or DATA_FILE}: expected {N_RPM} blocks of {N_POINTS} rows, "
                         "rpm 1000..20000 step 1000")
    n_j = round(J_STALL / J_STEP) + 1
    j_grid = J_STEP * np.arange(n_j)
    table = np.zeros((1 + 2 * N_RPM, n_j))
    table[0, :6] = [0.0, J_STEP, RPM0, RPM_STEP, n_j, N_RPM]
    k = np.arange(N_POINTS)
    for b in range(N_RPM):
        rows = slice(b * N_POINTS, (b + 1) * N_POINTS)
        j = k * (k @ col["J"][rows]) / (k @ k)
        for offset, name in ((1, "Ct"), (1 + N_RPM, "Cp")):
            c = col[name][rows]
            slope = np.polyfit(j[-N_TAIL:], c[-N_TAIL:], 1)[0]
            c_stall = c[-1] + slope * (J_STALL - j[-1])
            table[offset + b] = np.interp(j_grid, np.append(j, J_STALL), np.append(c, c_stall))
    return table


@jit_inline
def _grid_position(x: float, x0: float, dx: float, n: int) -> tuple[int, float]:
    """Cell index i in [0, n-2] and fraction f in [0, 1] of x on the grid x0 + k dx, clamped."""
    u = (x - x0) / dx
    if not u > 0.0:          # also catches NaN, so the index is always in bounds
        u = 0.0
    elif u > n - 1.0:
        u = n - 1.0
    i = min(int(u), n - 2)
    return i, u - i


@jit_inline
def _bilinear(table: np.ndarray, row: int, i: int, fj: float, fr: float) -> float:
    """Bilinear value between table[row:row+2, i:i+2] at fractions fj (column), fr (row)."""
    lo = (1.0 - fj) * table[row, i] + fj * table[row, i + 1]
    hi = (1.0 - fj) * table[row + 1, i] + fj * table[row + 1, i + 1]
    return (1.0 - fr) * lo + fr * hi


@jit_inline
def prop_coefficients(J: float, rpm: float, table: np.ndarray) -> tuple[float, float]:
    """Thrust and power coefficients (Ct, Cp), dimensionless, at advance ratio J and shaft speed
    rpm (rev/min), bilinear on the table from ``load_apc_table``; J and rpm clamped to the grid."""
    n_j = int(table[0, 4])
    n_rpm = int(table[0, 5])
    i, fj = _grid_position(J, table[0, 0], table[0, 1], n_j)
    r, fr = _grid_position(rpm, table[0, 2], table[0, 3], n_rpm)
    return _bilinear(table, 1 + r, i, fj, fr), _bilinear(table, 1 + n_rpm + r, i, fj, fr)


@jit_inline
def prop_thrust_torque(omega_rad_s: float, v_axial_m_s: float, rho_kg_m3: float, diameter_m: float,
                       table: np.ndarray) -> tuple[float, float, float]:
    """Propeller thrust (N), torque (N m) and shaft power (W).

    n = |omega| / (2 pi) rev/s, J = v_axial / (n D), (Ct, Cp) = ``prop_coefficients(J, 60 n)``,
    T = Ct rho n^2 D^4, Q = Cp rho n^2 D^5 / (2 pi), P = Q |omega| = Cp rho n^3 D^5.

    ``v_axial_m_s`` is the inflow speed along the thrust axis, positive when the air comes from in
    front of the propeller (forward flight, climb); negative is reverse inflow. Only |omega| is
    used: the results carry no rotation-direction sign, which the caller applies. T > 0 pushes
    along the thrust axis, T < 0 is windmilling drag; Q > 0 is the aerodynamic torque opposing the
    rotation (absorbed by the propeller, supplied by the motor), Q < 0 means the airflow drives the
    rotor; likewise P. Below n = 1e-9 rev/s all three are 0; since Ct and Cp are bounded, T and Q
    vanish like n^2 as omega -> 0, so the result is continuous there.
    """
    w = abs(omega_rad_s)
    n = w / (2.0 * math.pi)
    if n < N_MIN_REV_S:
        return 0.0, 0.0, 0.0
    ct, cp = prop_coefficients(v_axial_m_s / (n * diameter_m), 60.0 * n, table)
    rho_n2_d4 = rho_kg_m3 * n * n * diameter_m ** 4
    torque = cp * rho_n2_d4 * diameter_m / (2.0 * math.pi)
    return ct * rho_n2_d4, torque, torque * w
