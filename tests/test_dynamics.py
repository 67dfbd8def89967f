"""6-DOF dynamics of the real tailsitter code path (Tailsitter.derivatives / Tailsitter.step).

Air is removed with ``Environment(air_density_kg_m3=0.0)`` (no aerodynamic or propeller force or
torque) and gravity with ``gravity_m_s2=0.0``; vehicles with other mass properties are built from
a temporary copy of ``tailsitter.toml``. The inertia tensor the tests use is assembled here from
the TOML values with Stengel's sign convention (``J = [[Ixx, 0, -Ixz], [0, Iyy, 0], [-Ixz, 0,
Izz]]``), not read back from the vehicle.
"""
import math
import re
import tomllib

import numpy as np
import pytest

from vehicle_models import frames
from vehicle_models import state as S
from vehicle_models.atmosphere import isa, pressure_altitude_m
from vehicle_models.propeller import prop_thrust_torque
from vehicle_models.tailsitter import DEFAULT_FILE, Tailsitter
from vehicle_models.trim import hover_trim
from vehicle_models.vehicle import Environment

DT = 1e-3
G = 9.80665
Q_HOVER = frames.euler_to_quat(0.0, 0.5 * math.pi, 0.0)
NO_AIR = dict(air_density_kg_m3=0.0)


# --- helpers -------------------------------------------------------------------------------
def toml_values(path=DEFAULT_FILE):
    raw = tomllib.loads(path.read_text())

    def v(section, key):
        return raw[section][key]["value"]
    return v


def vehicle_file(tmp_path, **overrides):
    """A copy of tailsitter.toml with ``key = { value = ...`` replaced (keys unique in the file)."""
    text = DEFAULT_FILE.read_text()
    for key, value in overrides.items():
        text, n = re.subn(rf"^{key} = \{{ value = (\[[^\]]*\]|[^,]+),", f"{key} = {{ value = {value!r},",
                          text, flags=re.MULTILINE)
        assert n == 1, key
    path = tmp_path / f"tailsitter_{len(list(tmp_path.iterdir()))}.toml"
    path.write_text(text)
    return path


def inertia(path):
    v = toml_values(path)
    ixx, iyy, izz, ixz = (v("mass", f"{k}_kg_m2") for k in ("ixx", "iyy", "izz", "ixz"))
    return np.array([[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]])


def rotor_momentum_x(path, x):
    """Net rotor angular momentum along x_B, kg m^2/s: sum s_i I_r Omega_i."""
    v = toml_values(path)
    ir = v("propulsion", "rotor_inertia_kg_m2")
    return ir * (v("propulsion", "spin_left_nd") * x[S.I_ACT0] + v("propulsion", "spin_right_nd") * x[S.I_ACT0 + 1])


def contact_depths(vehicle, x):
    """Depth below the ground of every contact point, m: down + (R(q) r_point)_z."""
    R = frames.quat_to_dcm(np.ascontiguousarray(x[S.QUAT]))
    return x[2] + (R @ vehicle.contact_points_B.T)[2]


def mechanical_energy(vehicle, J, x, spring=True):
    """1/2 m v^2 + 1/2 w.J w + m g h (h = -down) [+ 1/2 k d^2 per compressed contact point]."""
    m, g = vehicle.mass_kg, vehicle.gravity_m_s2
    v, w = x[S.VEL], x[S.RATE]
    e = 0.5 * m * (v @ v) + 0.5 * (w @ J @ w) - m * g * x[2]
    if spring:
        d = np.maximum(contact_depths(vehicle, x), 0.0)
        e += 0.5 * vehicle.contact_k_N_m * float(d @ d)
    return e


def zero_commands():
    return np.zeros(4)


# --- free fall -----------------------------------------------------------------------------
def free_fall_attitudes():
    rng = np.random.default_rng(42)
    q = rng.normal(size=(60, 4))
    out = [tuple(r / np.linalg.norm(r)) for r in q]
    for s in (1.0, -1.0):                                   # pitch exactly +-90, any roll/yaw
        for r in (0.0, 0.8, -2.0, math.pi):
            for y in (0.0, 1.3, -math.pi / 2):
                out.append(tuple(frames.euler_to_quat(r, s * 0.5 * math.pi, y)))
    out.append(tuple(frames.euler_to_quat(math.pi, 0.0, 0.0)))      # inverted
    out.append(tuple(frames.euler_to_quat(math.pi, 0.0, 2.0)))      # inverted, heading 2 rad
    out.append((1.0, 0.0, 0.0, 0.0))                                 # level
    return out


def test_free_fall_at_many_attitudes():
    veh = Tailsitter()
    veh.set_environment(Environment(**NO_AIR))
    u = zero_commands()
    t_end, n = 3.0, 3000
    d0 = -2000.0
    worst_pos = worst_vel = worst_q = worst_other = 0.0
    for q in free_fall_attitudes():
        x = veh.initial_state(position_N=(0.0, 0.0, d0), q_NB=q)
        q0 = x[S.QUAT].copy()
        veh.step(x, u, DT, n)
        fall = 0.5 * G * t_end ** 2
        worst_pos = max(worst_pos, abs((x[2] - d0) - fall) / fall)
        worst_vel = max(worst_vel, abs(x[5] - G * t_end) / (G * t_end))
        worst_q = max(worst_q, float(np.max(np.abs(x[S.QUAT] - q0))))
        worst_other = max(worst_other, float(np.max(np.abs(np.r_[x[0:2], x[3:5], x[S.RATE]]))))
    assert worst_pos < 1e-9, worst_pos
    assert worst_vel < 1e-9, worst_vel
    assert worst_q < 1e-15, worst_q
    assert worst_other == 0.0, worst_other


# --- torque-free spin ----------------------------------------------------------------------
def spin_vehicle(tmp_path, ixz=0.01):
    path = vehicle_file(tmp_path, ixz_kg_m2=ixz, rate_damping_frd_Nm_s=[0.0, 0.0, 0.0])
    veh = Tailsitter(path)
    veh.set_environment(Environment(gravity_m_s2=0.0, **NO_AIR))
    return path, veh


@pytest.mark.parametrize("motors", [(0.0, 0.0), (0.6, 0.3)], ids=["rotors_off", "rotors_spinning"])
def test_torque_free_spin_conserves_momentum_and_energy(tmp_path, motors):
    path, veh = spin_vehicle(tmp_path)
    J = inertia(path)
    assert J[0, 2] != 0.0
    u = np.array([*motors, 0.0, 0.0])
    x = veh.initial_state(position_N=(0.0, 0.0, -1000.0), q_NB=frames.euler_to_quat(0.3, -0.5, 1.0),
                          rates_B=(2.0, 1.0, 3.0), actuator_states=veh.steady_actuator_states(u))
    rotor0 = x[S.I_ACT0:S.I_ACT0 + 2].copy()
    h = rotor_momentum_x(path, x)
    if motors[0] != motors[1]:
        assert abs(h) > 0.01      # a real gyroscopic test: |h| ~ 0.04 vs |J w| ~ 0.26 kg m^2/s

    def momentum_N(x):
        return frames.quat_to_dcm(np.ascontiguousarray(x[S.QUAT])) @ (J @ x[S.RATE] + np.array([h, 0.0, 0.0]))

    def energy(x):
        w = x[S.RATE]
        return 0.5 * w @ J @ w

    L0, E0 = momentum_N(x), energy(x)
    dL = dE = dq = 0.0
    for _ in range(1000):            # 10 s, sampled every 10 ms
        veh.step(x, u, DT, 10)
        dL = max(dL, float(np.linalg.norm(momentum_N(x) - L0) / np.linalg.norm(L0)))
        dE = max(dE, abs(energy(x) - E0) / E0)
        dq = max(dq, abs(float(np.linalg.norm(x[S.QUAT])) - 1.0))
    assert dL < 1e-8, dL
    assert dE < 1e-8, dE
    assert dq < 1e-12, dq
    # no air: no propeller torque, so the rotors keep their speed exactly (command == state)
    assert np.array_equal(x[S.I_ACT0:S.I_ACT0 + 2], rotor0)
    # the body really tumbles (not a trivial spin about a principal axis)
    assert np.max(np.abs(x[S.RATE] - [2.0, 1.0, 3.0])) > 0.1


def test_rotor_gyroscopic_term_is_needed(tmp_path):
    """Without the h e_x term the airframe momentum R J w alone is not conserved: the test above
    would catch a missing gyroscopic coupling."""
    path, veh = spin_vehicle(tmp_path)
    J = inertia(path)
    u = np.array([0.6, 0.3, 0.0, 0.0])
    x = veh.initial_state(position_N=(0.0, 0.0, -1000.0), rates_B=(2.0, 1.0, 3.0),
                          actuator_states=veh.steady_actuator_states(u))
    L0 = J @ x[S.RATE]
    veh.step(x, u, DT, 2000)
    L = frames.quat_to_dcm(np.ascontiguousarray(x[S.QUAT])) @ (J @ x[S.RATE])
    assert np.linalg.norm(L - L0) / np.linalg.norm(L0) > 1e-2


# --- angular-rate equation vs Stengel's scalar Ixz equations -------------------------------
def stengel_rates(J, w, M, r_sign_slide=True):
    """Stengel slide 14, literally (with ``r_sign_slide``), or with r_dot corrected to Stevens &
    Lewis (eq. 1.7-... : Gamma r_dot = Ixz L + Ixx N + {Ixz(Iyy - Ixx - Izz) r + [Ixz^2 + Ixx(Ixx -
    Iyy)] p} q)."""
    ixx, iyy, izz, ixz = J[0, 0], J[1, 1], J[2, 2], -J[0, 2]
    p, q, r = w
    L, Mm, N = M
    gam = ixx * izz - ixz ** 2
    pd = (izz * L + ixz * N - (ixz * (iyy - ixx - izz) * p + (ixz ** 2 + izz * (izz - iyy)) * r) * q) / gam
    qd = (Mm - (ixx - izz) * p * r - ixz * (p * p - r * r)) / iyy
    brace = (ixz * (iyy - ixx - izz) * r + (ixz ** 2 + ixx * (ixx - iyy)) * p) * q
    rd = (ixz * L + ixx * N + (-brace if r_sign_slide else brace)) / gam
    return np.array([pd, qd, rd])


@pytest.mark.parametrize("ixz", [0.01, -0.015, 0.0])
@pytest.mark.parametrize("damped", [False, True], ids=["torque_free", "rate_damping"])
def test_rate_equation_against_stengel_scalar_form(tmp_path, ixz, damped):
    kw = [0.02, 0.03, 0.015] if damped else [0.0, 0.0, 0.0]
    path = vehicle_file(tmp_path, ixz_kg_m2=ixz, rate_damping_frd_Nm_s=kw)
    veh = Tailsitter(path)
    veh.set_environment(Environment(gravity_m_s2=0.0, **NO_AIR))
    J = inertia(path)
    u = zero_commands()
    rng = np.random.default_rng(7)
    worst_vec = worst_fix = 0.0
    worst_slide = 0.0
    for w in rng.normal(scale=4.0, size=(500, 3)):
        x = veh.initial_state(position_N=(0.0, 0.0, -1000.0), q_NB=frames.normalize_quat(rng.normal(size=4)),
                              rates_B=w)
        wd = veh.derivatives(0.0, x, u)[S.RATE]
        M = np.zeros(3)                            # air off: the aerodynamic rate damping vanishes too
        ref = np.linalg.solve(J, M - np.cross(w, J @ w))
        scale = float(np.max(np.abs(ref))) + 1e-300
        worst_vec = max(worst_vec, float(np.max(np.abs(wd - ref))) / scale)
        worst_fix = max(worst_fix, float(np.max(np.abs(stengel_rates(J, w, M, r_sign_slide=False) - ref))) / scale)
        slide = stengel_rates(J, w, M)
        np.testing.assert_allclose(slide[:2], ref[:2], rtol=1e-11, atol=1e-11 * scale)   # p_dot, q_dot fine
        # the literal slide r_dot is off by exactly twice its brace term, -2 {..} q / Gamma
        ixx, iyy, izz, ixz_ = J[0, 0], J[1, 1], J[2, 2], -J[0, 2]
        brace = (ixz_ * (iyy - ixx - izz) * w[2] + (ixz_ ** 2 + ixx * (ixx - iyy)) * w[0]) * w[1]
        err = slide[2] - ref[2]
        assert abs(err + 2.0 * brace / (ixx * izz - ixz_ ** 2)) < 1e-11 * scale
        worst_slide = max(worst_slide, abs(err) / scale)
    assert worst_vec < 1e-12, worst_vec           # the vehicle's vector form = J^-1 (M - w x J w)
    assert worst_fix < 1e-12, worst_fix           # the corrected scalar r_dot agrees
    assert worst_slide > 0.5, worst_slide         # the slide's literal r_dot does not


# --- hover trim ----------------------------------------------------------------------------
def test_hover_trim_tailsitter():
    veh = Tailsitter()
    veh.set_environment(Environment())          # ISA
    u, x, res = hover_trim(veh, Q_HOVER, ["motor_left", "motor_right"], altitude_m=100.0,
                           fixed={"elevon_left": 0.0, "elevon_right": 0.0})
    dx = veh.derivatives(0.0, x, u)
    assert res < 1e-9, res
    assert np.max(np.abs(dx[S.VEL])) < 1e-6 and np.max(np.abs(dx[S.RATE])) < 1e-6, (dx[S.VEL], dx[S.RATE])
    assert abs(u[0] - u[1]) < 1e-9 and u[2] == 0.0 and u[3] == 0.0
    assert 0.3 < u[0] < 0.9, u
    assert x[2] == -100.0 and np.array_equal(x[S.I_ACT0:], veh.steady_actuator_states(u))
    v = toml_values()
    d, om_max = v("propulsion", "prop_diameter_m"), v("propulsion", "max_rotor_speed_rad_s")
    weight = veh.mass_kg * G
    table = veh.params[2]
    rho100 = isa(100.0)[2]
    # the slipstream drag of the inboard strips: the trim thrust exceeds the weight
    thrust_trim = 2.0 * prop_thrust_torque(u[0] * om_max, 0.0, rho100, d, table)[0]
    assert thrust_trim > weight
    # thrust/weight >= 1.6 at the maximum rotor speed (static, ISA sea level and at 100 m)
    for rho in (isa(0.0)[2], rho100):
        assert 2.0 * prop_thrust_torque(om_max, 0.0, rho, d, table)[0] >= 1.6 * weight


def test_hover_trim_rejects_bad_names():
    veh = Tailsitter()
    with pytest.raises(ValueError, match="unknown actuator"):
        hover_trim(veh, Q_HOVER, ["motor_middle"])
    with pytest.raises(ValueError, match="both free and fixed"):
        hover_trim(veh, Q_HOVER, ["motor_left"], fixed={"motor_left": 0.5})


# --- ground contact ------------------------------------------------------------------------
def test_resting_on_ground_60_s():
    veh = Tailsitter()
    J = inertia(DEFAULT_FILE)
    u = zero_commands()
    x = veh.initial_state(q_NB=Q_HOVER, on_ground=True)
    x0 = x.copy()
    E0 = mechanical_energy(veh, J, x)
    E0_nospring = mechanical_energy(veh, J, x, spring=False)
    drift_h = drift_v = gain = gain_nospring = 0.0
    for _ in range(6000):                         # 60 s at 1 kHz, sampled every 10 ms
        veh.step(x, u, DT, 10)
        drift_h = max(drift_h, math.hypot(x[0] - x0[0], x[1] - x0[1]))
        drift_v = max(drift_v, abs(x[2] - x0[2]))
        gain = max(gain, mechanical_energy(veh, J, x) - E0)
        gain_nospring = max(gain_nospring, mechanical_energy(veh, J, x, spring=False) - E0_nospring)
    assert drift_h < 1e-3 and drift_v < 1e-3, (drift_h, drift_v)
    assert np.max(np.abs(x[S.VEL])) < 1e-6 and np.max(np.abs(x[S.RATE])) < 1e-6, x
    assert gain < 1e-9 and gain_nospring < 1e-9, (gain, gain_nospring)
    assert np.max(np.abs(x[S.QUAT] - x0[S.QUAT])) < 1e-9
    d = contact_depths(veh, x)
    assert np.all(d[:4] > 0) and np.all(d[4:] < -0.05)     # still standing on its four legs, only on them


@pytest.fixture(scope="module")
def drop():
    """Nose up, motors off, released 0.5 m above the resting height; 3 s sampled every step."""
    veh = Tailsitter()
    J = inertia(DEFAULT_FILE)
    u = zero_commands()
    x = veh.initial_state(q_NB=Q_HOVER, on_ground=True)
    rest = x.copy()
    x[2] -= 0.5
    e_prev = mechanical_energy(veh, J, x)
    out = dict(max_depth=-np.inf, bounce=0.0, energy_rise=0.0, first_contact=None)
    for i in range(3000):
        veh.step(x, u, DT, 1)
        depth = float(contact_depths(veh, x).max())
        out["max_depth"] = max(out["max_depth"], depth)
        if depth > 0.0 and out["first_contact"] is None:
            out["first_contact"] = (i + 1) * DT
        if out["first_contact"] is not None:
            out["bounce"] = max(out["bounce"], -depth)        # height of the lowest point
        e = mechanical_energy(veh, J, x)
        out["energy_rise"] = max(out["energy_rise"], e - e_prev)
        e_prev = e
    out.update(x=x, rest=rest)
    return out


def test_drop_lands_without_bounce_or_energy_gain(drop):
    assert drop["first_contact"] is not None
    assert abs(drop["first_contact"] - math.sqrt(2 * 0.5 / G)) < 2e-3     # free fall to the ground
    assert drop["bounce"] < 1e-3, drop["bounce"]
    assert drop["energy_rise"] < 1e-9, drop["energy_rise"]
    x, rest = drop["x"], drop["rest"]
    assert np.max(np.abs(x[S.VEL])) < 1e-6 and np.max(np.abs(x[S.RATE])) < 1e-6
    assert abs(x[2] - rest[2]) < 1e-6 and math.hypot(x[0], x[1]) < 1e-6


def test_drop_penetration_below_1_cm(drop):
    assert drop["max_depth"] < 0.01, drop["max_depth"]


def test_takeoff():
    veh = Tailsitter()
    u = np.array([0.8, 0.8, 0.0, 0.0])
    x = veh.initial_state(q_NB=Q_HOVER, on_ground=True)       # rotors at rest, spool up (tau 0.1 s)
    d0 = x[2]
    veh.step(x, u, DT, 2000)
    assert d0 - x[2] > 1.0, x[2]
    R = frames.quat_to_dcm(np.ascontiguousarray(x[S.QUAT]))
    assert R[2, 0] < -0.99                                     # still nose up


# --- integrator ----------------------------------------------------------------------------
def test_quaternion_norm_long_tumbling_run():
    veh = Tailsitter()
    u = np.array([0.5, 0.65, 0.4, -0.3])
    x = veh.initial_state(position_N=(0.0, 0.0, -3000.0), q_NB=frames.euler_to_quat(0.4, 1.2, -2.0),
                          rates_B=(3.0, -2.0, 5.0), actuator_states=veh.steady_actuator_states(u))
    worst = 0.0
    for _ in range(300):                           # 30 s
        veh.step(x, u, DT, 100)
        assert np.all(np.isfinite(x))
        worst = max(worst, abs(float(np.linalg.norm(x[S.QUAT])) - 1.0))
    assert worst < 1e-12, worst
    assert x[2] < 0.0                              # still airborne


def test_pressure_altitude_inverts_isa_across_the_tropopause():
    for h in np.linspace(-900.0, 19_000.0, 59):
        assert pressure_altitude_m(isa(h)[1]) == pytest.approx(h, abs=1e-6)
    assert pressure_altitude_m(101325.0) == 0.0 and isa(0.0)[1] == 101325.0


@pytest.mark.parametrize("name,euler_deg", [("tailsitter", (0.0, 0.0, 0.0)), ("tailsitter", (0.0, -80.0, 0.0)),
                                            ("tailsitter", (90.0, 0.0, 0.0)), ("tiltwing", (180.0, 0.0, 0.0)),
                                            ("tiltwing", (0.0, -60.0, 0.0)), ("tiltwing", (90.0, 0.0, 0.0))])
def test_the_whole_airframe_touches_the_ground(name, euler_deg):
    """Dropped from 0.5 m in an attitude no leg supports (belly down, nose in, on a wing tip, upside
    down), motors off: it comes to rest with its CG above the ground, on the airframe's own points."""
    from vehicle_models import load_vehicle
    from vehicle_models.frames import euler_to_quat, rot_b2n
    veh = load_vehicle(name)
    u = veh.command_vector({})
    q = euler_to_quat(*(math.radians(a) for a in euler_deg))
    lowest = max(rot_b2n(*q, *p)[2] for p in veh.contact_points_B)
    x = veh.initial_state((0.0, 0.0, -lowest - 0.5), q, actuator_states=veh.steady_actuator_states(u))
    for _ in range(400):                                   # 4 s
        veh.step(x, u, DT, 10)
    assert -x[2] > 0.01, f"CG {x[2]:.3f} m below the ground"
    assert np.abs(x[S.VEL]).max() < 0.05 and np.abs(x[S.RATE]).max() < 0.2
    R = np.array([rot_b2n(*x[S.QUAT], *p) for p in veh.contact_points_B])
    assert (R[:, 2] + x[2]).max() < 0.01                   # no point more than 1 cm into the ground
