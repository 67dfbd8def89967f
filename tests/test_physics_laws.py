"""Laws a physicist would check, for the bugs a mutation run found the suite letting through: the
rotor's drag-torque reaction, the direction of ground friction, the pitot in reverse flow, Bryson's
rule, and the lockstep rate dividing the physics rate."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sitl.scenario import parse_scenario
from sitl.sensors import M_DIFF_PRESSURE, SensorSuite
from vehicle_models import ConfigError
from vehicle_models import state as S
from vehicle_models.contact import contact_wrench
from vehicle_models.frames import euler_to_quat
from vehicle_models.tailsitter import P_SPIN, Tailsitter


def test_a_spinning_rotor_twists_the_body_the_other_way():
    """Newton's third law: the motor drives its rotor along the spin against the air's drag torque,
    and the same torque acts back on the body against the spin.  Zero rates, hover attitude, one
    motor on at its steady speed: the body's angular acceleration about the rotor axis (x_B) has
    the opposite sign of that rotor's spin (spin +1: rotation vector along +x_B)."""
    v = Tailsitter()
    p = v.params[0]
    names = v.actuator_names
    for motor, spin in (("motor_right", p[P_SPIN + 1]), ("motor_left", p[P_SPIN])):
        u = v.command_vector({motor: 0.6})
        x = v.initial_state((0.0, 0.0, -50.0), euler_to_quat(0.0, 0.5 * math.pi, 0.0), (0.0, 0.0, 0.0),
                            (0.0, 0.0, 0.0), v.steady_actuator_states(u))
        wdot = v.derivatives(0.0, x, u)[S.RATE]
        # the hub's offset from the CG turns the thrust into a moment about z_B; about x_B only the reaction acts
        assert np.sign(wdot[0]) == -np.sign(spin), (motor, spin, wdot, names)


@pytest.mark.parametrize("foot", [-1.0, 0.0])     # an airframe point (regularised friction), a foot (bristle)
@pytest.mark.parametrize("v_n, v_e", [(1.0, 0.0), (0.0, -1.0), (-0.6, 0.8)])
def test_ground_friction_opposes_the_sliding_velocity(v_n, v_e, foot):
    x = np.zeros(S.n_states(0) + 2)      # the foot's bristle (relaxed) after the state
    x[2] = 0.01                          # 1 cm into the ground
    x[S.I_Q0] = 1.0
    x[3], x[4] = v_n, v_e
    fx, fy, fz, _, _, _ = contact_wrench(x, np.array([[0.0, 0.0, 0.0, foot]]), 1.0, 5000.0, 50.0, 0.5, 20.0,
                                         5000.0, 20.0, 0.002, S.n_states(0), np.zeros(x.size))
    assert fz < 0.0                                       # pushes up (NED: negative down)
    f_t = np.array([fx, fy])
    v_t = np.array([v_n, v_e])
    cross_z = f_t[0] * v_t[1] - f_t[1] * v_t[0]
    assert f_t.dot(v_t) < 0.0 and abs(cross_z) < 1e-9 * np.linalg.norm(f_t)   # straight against it


def test_the_pitot_reads_negative_in_reverse_flow():
    """q = rho u |u| / 2 along the pitot (body x): flying tail-first it reads negative, not +rho u^2/2."""
    suite = SensorSuite((2e-5, 0.0, 4e-5), 0.0, 0.004, 10_000, 20_000, 4_000, None, ())
    x = np.zeros(S.n_states(0))
    x[S.I_Q0] = 1.0
    for alpha, sign in ((0.0, 1.0), (math.pi, -1.0)):
        out = np.zeros(S.OUT_N)
        out[S.OUT_AIRSPEED], out[S.OUT_ALPHA], out[S.OUT_RHO] = 10.0, alpha, 1.2
        suite.reset_schedules()
        suite.sample(4_000, x, out)
        assert suite.meas[M_DIFF_PRESSURE] == pytest.approx(sign * 0.5 * 1.2 * 100.0, rel=1e-9)


def test_bryson_weights_make_each_maximum_cost_one():
    """Bryson's rule: an error at its stated maximum costs exactly 1 (Q = 1/e_max^2, not 1/e_max)."""
    from sitl.control import tailsitter_ctrl as tc
    Q, R = tc.bryson(tc.WEIGHTS)
    w = tc.WEIGHTS
    emax = np.r_[w["pos_m"], w["vel_m_s"], w["att_rad"], w["rate_rad_s"], w["act_nd"]]
    e = np.diag(emax)
    assert np.allclose(np.einsum("ij,jk,ik->i", e, Q, e), 1.0)
    du = np.diag(np.asarray(w["du_nd"], dtype=float))
    assert np.allclose(np.einsum("ij,jk,ik->i", du, R, du), 1.0)
    # and a rule that is not Bryson's is told apart: half the maximum costs a quarter
    assert np.allclose(np.einsum("ij,jk,ik->i", 0.5 * e, Q, 0.5 * e), 0.25)


def test_the_lockstep_rate_must_divide_the_physics_rate(tmp_path: Path):
    base = {"vehicle": "tailsitter", "physics_rate_hz": 1000, "controller": {"kind": "external"}}
    parse_scenario(dict(base, controller={"kind": "external", "exchange_rate_hz": 250}), tmp_path / "ok.toml")
    with pytest.raises(ConfigError, match="exchange_rate_hz"):
        parse_scenario(dict(base, controller={"kind": "external", "exchange_rate_hz": 300}), tmp_path / "bad.toml")
