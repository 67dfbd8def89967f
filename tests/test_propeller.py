import math

import numpy as np
import pytest

from vehicle_models.propeller import load_apc_table, prop_coefficients, prop_thrust_torque

RHO = 1.225   # kg/m^3, the density APC's thrust/torque columns are computed with
D = 0.3048    # m, 12 in

# (rpm, V_mps, T_N, Q_Nm) copied from /work/shared/data/apc_12x5/PER3_12x5_SI.csv
# (APC PER3_12x5.dat converted to SI); comment = APC block and row index within it (0 = static).
APC_ROWS = [
    (3000, 0.0, 2.2819, 0.03909),        # 3000 rpm, row 0
    (3000, 3.9787, 1.6369, 0.03841),     # 3000 rpm, row 12 (J 0.26)
    (6000, 7.9573, 6.6279, 0.1497),      # 6000 rpm, row 12 (J 0.26)
    (8000, 0.0, 16.6097, 0.28122),       # 8000 rpm, row 0
    (8000, 10.5948, 11.9257, 0.26224),   # 8000 rpm, row 12 (J 0.26)
    (8000, 15.9146, 8.1936, 0.2167),     # 8000 rpm, row 18 (J 0.39)
    (12000, 15.8699, 28.0816, 0.60842),  # 12000 rpm, row 12 (J 0.26)
    (12000, 23.8272, 19.332, 0.49453),   # 12000 rpm, row 18 (J 0.39)
    (13999, 18.5075, 39.7004, 0.86072),  # 13999 rpm block (used as 14000), row 12 (J 0.26)
    (18000, 23.9166, 77.9017, 2.19111),  # 18000 rpm, row 12 (J 0.26)
    (20000, 12.9642, 103.0564, 3.23058),  # 20000 rpm, row 6 (J 0.13)
]


@pytest.fixture(scope="module")
def table():
    return load_apc_table()


def omega(rpm):
    return rpm * math.pi / 30.0


def thrust(rpm, v, table):
    return prop_thrust_torque(omega(rpm), v, RHO, D, table)[0]


def test_table_layout(table):
    assert table.dtype == np.float64 and table.shape == (41, 101)
    np.testing.assert_allclose(table[0, :6], [0.0, 0.01, 1000.0, 1000.0, 101, 20])
    assert table[1, 0] == pytest.approx(0.0862)    # 1000 rpm static Ct, verbatim
    assert table[21, 0] == pytest.approx(0.0304)   # 1000 rpm static Cp, verbatim
    assert table[14, 0] == pytest.approx(0.0968)   # 13999 block stored as 14000 rpm


@pytest.mark.parametrize("rpm, v, t_ref, q_ref", APC_ROWS)
def test_reproduces_apc_thrust_and_torque(table, rpm, v, t_ref, q_ref):
    t, q, _ = prop_thrust_torque(omega(rpm), v, RHO, D, table)
    assert t == pytest.approx(t_ref, rel=0.02)
    assert q == pytest.approx(q_ref, rel=0.02)


def test_readme_quick_check_static_7800rpm(table):
    # /work/shared/data/apc_12x5/README.md: about 15.8 N static at 7800 rpm
    assert thrust(7800, 0.0, table) == pytest.approx(15.8, rel=0.02)


# not 20000 rpm: APC's block has a small Ct bump at J ~ 0.11
@pytest.mark.parametrize("rpm", [1000, 4500, 7800, 12000, 16000, 19000])
def test_thrust_decreases_with_J_and_crosses_zero_near_063(table, rpm):
    n = rpm / 60.0
    J = np.linspace(0.0, 0.62, 200)
    t = np.array([thrust(rpm, j * n * D, table) for j in J])
    assert np.all(np.diff(t) < 0.0)
    assert t[0] > 0.0
    j_zero = next(j for j in np.arange(0.5, 0.8, 0.001) if thrust(rpm, j * n * D, table) <= 0.0)
    assert j_zero == pytest.approx(0.63, abs=0.01)


def test_windmilling_extension(table):
    ct_floor, cp_floor = prop_coefficients(1.0, 8000.0, table)
    assert -0.12 < ct_floor < -0.05 and -0.05 < cp_floor < -0.015
    assert prop_coefficients(5.0, 8000.0, table) == pytest.approx((ct_floor, cp_floor))
    t, q, p = prop_thrust_torque(omega(8000), 0.9 * 8000 / 60 * D, RHO, D, table)
    assert t < 0.0 and q < 0.0 and p < 0.0


def test_reverse_inflow_holds_static(table):
    static = prop_coefficients(0.0, 7800.0, table)
    assert prop_coefficients(-0.3, 7800.0, table) == pytest.approx(static)
    assert prop_coefficients(-50.0, 7800.0, table) == pytest.approx(static)


@pytest.mark.parametrize("J", [0.0, 0.625, 0.63, 0.635, 1.0])
@pytest.mark.parametrize("rpm", [1000.0, 7800.0, 14000.0, 20000.0])
def test_continuity_in_J(table, J, rpm):
    eps = 1e-9
    left, right = prop_coefficients(J - eps, rpm, table), prop_coefficients(J + eps, rpm, table)
    assert left == pytest.approx(right, abs=1e-6)


@pytest.mark.parametrize("rpm", [1000.0, 8000.0, 20000.0])
def test_continuity_in_rpm(table, rpm):
    eps = 1e-6
    assert prop_coefficients(0.3, rpm - eps, table) == pytest.approx(
        prop_coefficients(0.3, rpm + eps, table), abs=1e-8)


def test_thrust_continuous_through_zero_airspeed(table):
    w = omega(7800)
    below = np.array(prop_thrust_torque(w, -1e-9, RHO, D, table))
    above = np.array(prop_thrust_torque(w, 1e-9, RHO, D, table))
    np.testing.assert_allclose(below, above, rtol=1e-9)


def test_goes_to_zero_as_omega_to_zero(table):
    for v in (0.0, 20.0, -5.0):
        assert prop_thrust_torque(0.0, v, RHO, D, table) == (0.0, 0.0, 0.0)
        t, q, p = prop_thrust_torque(1e-3, v, RHO, D, table)
        assert abs(t) < 1e-8 and abs(q) < 1e-9 and abs(p) < 1e-12


@pytest.mark.parametrize("w", [0.0, 1e-300, 1e-12, 1e-6, 1.0, 800.0, -800.0, 1e6, -1e6])
@pytest.mark.parametrize("v", [0.0, -1e6, -30.0, 1e-300, 30.0, 1e6, 1e300])
def test_finite_everywhere(table, w, v):
    assert all(math.isfinite(x) for x in prop_thrust_torque(w, v, RHO, D, table))


@pytest.mark.parametrize("J", [-0.5, 0.0, 0.3, 0.62, 0.7, 1.5])
@pytest.mark.parametrize("w", [50.0, -800.0, 2000.0])
def test_power_equals_torque_times_omega(table, J, w):
    v = J * abs(w) / (2.0 * math.pi) * D
    _, q, p = prop_thrust_torque(w, v, RHO, D, table)
    assert p == pytest.approx(q * abs(w), rel=1e-12)
    _, cp = prop_coefficients(J, abs(w) * 30.0 / math.pi, table)
    assert p == pytest.approx(cp * RHO * (abs(w) / (2.0 * math.pi)) ** 3 * D ** 5, rel=1e-12)
