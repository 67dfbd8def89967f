"""The built-in tailsitter hovering and landing in a steady wind with turbulence (issue 22, item 2):
the hover's trim and gains scheduled on the head wind, the landing's crawl and touchdown.

Before, the hover flew the calm trim (pitch 90 deg, elevons 0) in every wind: in 5 m/s the
equilibrium is pitch 59 deg with the elevons at -0.53, all of it carried as a position/attitude
"error" by the outer loop and its integrator, and the calm hover's gains at the lean's trim have an
unstable mode (3 m/s of head wind: +0.33 +- 0.54j 1/s).  It held its point within +-2-3 m in light
turbulence and touched down leaning 30-40 deg from where it was pointed, then was tipped over by its
motors for the second the land detector waited (docs/controller.md, "In wind and turbulence")."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.autopilot.params import ParamTable
from sitl.autopilot.source import BuiltinAutopilot
from sitl.control import tailsitter_ctrl as tc
from sitl.control.setpoints import Schedule
from sitl.disturbances.turbulence import WindField
from vehicle_models import Environment
from vehicle_models import state as S
from vehicle_models.frames import euler_to_quat
from vehicle_models.tailsitter import Tailsitter

from test_tailsitter_ctrl import PHYS_HZ, cache_env  # noqa: F401  (the fixture: a fresh gain cache)


@pytest.fixture(scope="module")
def tables(cache_env):
    return tc.gain_tables(Tailsitter())[0]


def _windy(frm_deg: float, speed: float, turbulence: str | None, seed: int):
    """A tailsitter in a steady wind blowing from ``frm_deg`` and its turbulence (None: steady)."""
    v = Tailsitter()
    a = math.radians(frm_deg)
    wind = (-speed * math.cos(a), -speed * math.sin(a), 0.0)
    v.set_environment(Environment(wind_ned_m_s=wind))
    wf = None
    if turbulence:
        wf = WindField(mean_ned_m_s=wind, intensity=turbulence, rng=np.random.default_rng(seed),
                       wingspan_m=getattr(v, "wingspan_m", None))
    return v, wf


def _step(v, wf, x, u, n, t):
    """``n`` physics steps from ``t`` with the turbulence of the chunk's middle (as the runner)."""
    if wf is not None:
        wl = wf.last
        wf.update(t + 0.5 * n / PHYS_HZ, float(-x[2]),
                  math.sqrt((x[3] - wl[0]) ** 2 + (x[4] - wl[1]) ** 2 + (x[5] - wl[2]) ** 2),
                  v.params[0][S.ENV_WIND:S.ENV_GUST_W + 3])
    v.step(x, u, 1.0 / PHYS_HZ, n, t)


def test_the_hover_in_wind_trims_are_level_equilibria_and_their_closed_loops_stable(tables, cache_env):
    """Hovering over a point in a head (tail) wind of V m/s is level flight at airspeed V (-V): the
    table's points are trims (residual < 1e-10) up to +-12 m/s, leaning further as the wind grows, and the
    hover's LQR at each is stable with margin.  The calm hover's gains (the only ones flown before)
    at the 3 m/s lean are not: a mode at +0.33 +- 0.54j 1/s (11.7 s period), the rocking seen."""
    v = Tailsitter()
    sp, pitch = tables["wind_speed"], np.degrees(tables["wind_pitch"])
    assert sp[0] == -sp[-1] and sp[-1] >= 10.0
    assert np.all(tables["wind_residual"] < 1e-10)
    assert pitch[sp == 0.0][0] == pytest.approx(90.0) and 55.0 < pitch[sp == 5.0][0] < 63.0 and pitch[-1] < 45.0
    np.testing.assert_allclose(pitch[::-1], 180.0 - pitch, atol=0.5)    # a tail wind: leaning back
    assert np.all(tables["wind_poles"].real < -0.1)
    for i in range(len(sp)):
        A, B = tc.error_model(v, sp[i], tables["wind_pitch"][i], tables["wind_u"][i])
        assert np.linalg.eigvals(A - B @ tables["wind_K"][i]).real.max() < -0.1
    i3 = int(np.flatnonzero(sp == 3.0)[0])
    A, B = tc.error_model(v, 3.0, tables["wind_pitch"][i3], tables["wind_u"][i3])
    assert np.linalg.eigvals(A - B @ tables["K"][0, 0]).real.max() > 0.1


@pytest.mark.parametrize("frm_deg, seed", [(127.0, 3), (0.0, 1)])
def test_hovering_in_5_m_s_of_wind_and_light_turbulence_holds_its_point(tables, frm_deg, seed):
    """At 20 m in 5 m/s of wind and MIL-F-8785C light turbulence, the hover (its face turned to the
    wind, its trim scheduled on the head or tail wind) stays within 1.5 m of its point, 0.6 m rms, once
    settled (20-50 s).  Before: 2.1 and 2.7 m, 1.3 and 1.1 m rms (the calm trim, the corridor's
    loose hover weights)."""
    v, wf = _windy(frm_deg, 5.0, "light", seed)
    ctrl = tc.TailsitterController(v, Schedule(0.0), Schedule(20.0), Schedule(0.0), PHYS_HZ, 250)
    ctrl.hover_target = (0.0, 0.0)
    x = v.initial_state((0.0, 0.0, -20.0), euler_to_quat(0.0, 0.5 * math.pi, 0.0),
                        actuator_states=v.steady_actuator_states(ctrl.U[0, 0]))
    n, t_us = ctrl.period_steps, 0
    u = ctrl.reset(0, x)
    d = []
    while t_us < 50e6:
        _step(v, wf, x, u, n, t_us * 1e-6)
        t_us += n * 1000
        u = ctrl.update(t_us, x)
        if t_us > 20e6:
            d.append(math.hypot(x[0], x[1]))
    d = np.array(d)
    assert d.max() < 1.5 and math.sqrt(np.mean(d ** 2)) < 0.6
    assert abs(ctrl.vw) == pytest.approx(5.0, abs=0.3)   # scheduled on the head (tail) wind


def _take_off_hover_land(frm_deg: float, speed: float, turbulence: str | None, seed: int,
                         alt_m: float = 10.0, hover_s: float = 20.0):
    """Built-in autopilot (guidance + controller, no MAVLink): take off from the ground to
    ``alt_m``, hover ``hover_s``, land there.  Returns the samples of the landing ``(t, x[0:6],
    tilt, trim tilt, motors on)``, the guidance and the final state."""
    v, wf = _windy(frm_deg, speed, turbulence, seed)
    ap = BuiltinAutopilot(v, PHYS_HZ, ParamTable(), endpoint=None, speed_factor=None)
    x = v.initial_state((0.0, 0.0, 0.0), euler_to_quat(0.0, 0.5 * math.pi, 0.0),
                        actuator_states=v.steady_actuator_states(ap.u_idle))
    v.place_on_ground(x)
    g, n, t_us = ap.guidance, ap.period_steps, 0
    u = ap.reset(0, x)
    phase, rec = "wait", []
    while t_us < (60.0 + hover_s) * 1e6 and (g.armed or phase == "wait"):
        t = t_us * 1e-6
        _step(v, wf, x, u, n, t)
        t_us += n * 1000
        u = ap.update(t_us, x)
        st = ap.nav
        if phase == "wait" and g.ready:
            assert g.arm(st) is None and g.takeoff(st, alt_m) is None
            phase, t_up = "up", t
        elif phase == "up" and t - t_up > hover_s:
            assert g.land(st) is None
            phase, ne0 = "land", (st.n, st.e)
        elif phase == "land":
            rec.append((t, *x[:6], st.tilt, ap.air.trim_tilt(), g.motors_on))
    return np.array(rec), g, x, ne0


def test_a_landing_in_wind_touches_down_at_its_trim_slowly_and_stops_its_motors(tables):
    """5 m/s of wind from 127 deg, light turbulence (the mission's failing case): the landing
    crawls the last MPC_LAND_ALT3 m, meets the ground at < 0.8 m/s down and < 0.5 m/s across,
    leaning within 15 deg of its trim (31 deg into the wind), stops its motors within 1 s of
    the contact and is disarmed within 3 m of where it began to descend.  Before: the reference
    upright (34 deg off it at the contact) and the motors on for 1.7 s after the contact, the
    vehicle lying on its side (84 deg) when they stopped."""
    rec, g, x, ne0 = _take_off_hover_land(127.0, 5.0, "light", 3)
    h = -rec[:, 3]
    contact = int(np.argmax(h < 0.25))
    c = rec[contact]
    assert c[6] < 0.8 and math.hypot(c[4], c[5]) < 0.5
    assert abs(math.degrees(c[7] - c[8])) < 15.0 and math.degrees(c[8]) > 20.0
    off = int(np.argmax(rec[:, 9] == 0.0))
    assert rec[off, 9] == 0.0 and off >= contact and rec[off, 0] - c[0] < 1.0
    assert not g.armed and any(e.text == "Landing detected" for e in g.events)
    assert math.hypot(x[0] - ne0[0], x[1] - ne0[1]) < 3.0
