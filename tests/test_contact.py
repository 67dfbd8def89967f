"""Ground contact of the feet (vehicle_models/contact.py): stiction, Coulomb sliding, stopping,
RK4 stability of the bristle states, purity, the state layout and the vehicle file's keys.

Before the feet had a bristle, a landed vehicle under a steady horizontal force below mu N crept
at F / (n c_t): the tailsitter 0.22 / 0.50 / 1.86 m per minute in 2 / 3 / 5 m/s of wind (the
real-PX4 tailsitter slid 4-5.7 m on the ground after landing in 5 m/s wind).
"""
import math
import re

import numpy as np
import pytest

from vehicle_models import frames
from vehicle_models import state as S
from vehicle_models.contact import PT_FOOT
from vehicle_models.errors import ConfigError
from vehicle_models.tailsitter import DEFAULT_FILE as TS_FILE
from vehicle_models.tailsitter import Tailsitter
from vehicle_models.tiltwing import DEFAULT_FILE as TW_FILE
from vehicle_models.tiltwing import Tiltwing
from vehicle_models.vehicle import Environment

DT = 1e-3                       # the shipped scenarios' physics rate, 1000 Hz
PITCH = {"tailsitter": 90.0, "tiltwing": 0.0}   # standing on its feet
NO_AIR = dict(air_density_kg_m3=0.0)


@pytest.fixture(scope="module")
def vehicles():
    return {"tailsitter": Tailsitter(), "tiltwing": Tiltwing()}


@pytest.fixture(autouse=True)
def still_air_after(vehicles):
    """Each test sets its own air on the shared vehicles; the next one starts from the default."""
    yield
    for veh in vehicles.values():
        veh.set_environment(Environment())


def standing(veh, name, env=Environment()):
    veh.set_environment(env)
    u = veh.command_vector({})
    q = frames.euler_to_quat(0.0, math.radians(PITCH[name]), 0.0)
    x = veh.initial_state((0.0, 0.0, 0.0), q, actuator_states=veh.steady_actuator_states(u), on_ground=True)
    return x, u


def feet_N(veh, x):
    """NED positions of the feet, (n, 3)."""
    R = frames.quat_to_dcm(np.ascontiguousarray(x[S.QUAT]))
    return x[S.POS] + (R @ veh.contact_points_B[list(veh.feet)].T).T


def contact_force_N(veh, x, u):
    """The contact force on the vehicle, NED, N: m (dv/dt on the ground - dv/dt lifted clear of it)."""
    lifted = x.copy()
    lifted[2] -= 2.0            # 2 m up: same air (ISA changes by 2e-4), no contact
    return veh.mass_kg * (veh.derivatives(0.0, x, u)[S.VEL] - veh.derivatives(0.0, lifted, u)[S.VEL])


def file_with(path, tmp_path, *subs):
    text = path.read_text()
    for old, new in subs:
        text, n = re.subn(old, new, text, count=1, flags=re.M)
        assert n == 1, old
    out = tmp_path / path.name
    out.write_text(text)
    return out


# --- (a) stiction --------------------------------------------------------------------------
@pytest.mark.parametrize("name,wind", [("tailsitter", 2.0), ("tailsitter", 3.0), ("tailsitter", 5.0),
                                       ("tiltwing", 5.0), ("tiltwing", 10.0)])
def test_feet_stick_under_a_steady_wind_below_mu_N(vehicles, name, wind):
    """On its feet, motors idle, in a steady wind whose drag is below mu N: after 60 s it has
    settled (velocity -> 0) displaced by the bristles' compliance, F / (n sigma0) per foot, not
    crept (the old friction law: 0.22 / 0.50 / 1.86 m for the tailsitter at 2 / 3 / 5 m/s)."""
    veh = vehicles[name]
    x, u = standing(veh, name, Environment(wind_ned_m_s=(wind, 0.0, 0.0)))
    feet0, cg0 = feet_N(veh, x), x[S.POS].copy()
    veh.step(x, u, DT, 50_000)
    feet50 = feet_N(veh, x)
    veh.step(x, u, DT, 10_000)                             # 60 s
    assert np.all(np.isfinite(x))
    moved = np.linalg.norm((feet_N(veh, x) - feet0)[:, :2], axis=1)
    assert math.hypot(*(x[S.POS] - cg0)[:2]) < 0.01      # the criterion: less than 1 cm in a minute
    assert np.abs(feet_N(veh, x) - feet50).max() < 1e-6    # at rest over the last 10 s
    assert np.abs(x[S.VEL]).max() < 1e-5 and np.abs(x[S.RATE]).max() < 1e-4
    # the closed form: the bristles carry the drag, sigma0 sum(z) = F, each foot within the
    # Coulomb disc mu N_j / sigma0, and each foot displaced by its deflection (no slip)
    s0, mu = float(veh.params[0][_slot(veh, "P_SIGMA0")]), _mu(veh)
    z = x[veh.foot_states].reshape(-1, 2)
    f = contact_force_N(veh, x, u)
    assert np.allclose(-s0 * z.sum(axis=0), f[:2], rtol=0.02, atol=1e-3)
    assert f[0] < 0.0 and abs(f[0]) < mu * (-f[2])          # below mu N: it has to stick
    assert np.linalg.norm(z, axis=1).max() <= mu * (-f[2]) / s0
    # displaced by F / (n sigma0) (2 m/s: 0.031 mm, the closed form within 0.1 %); the tailsitter
    # at 5 m/s is near tipping (drag moment 1.0 of 1.4 N m) and its unloaded upwind pod leg slips
    # 0.4 mm as the wind sets in: 0.55 mm, 2.9 F / (n sigma0)
    assert moved.max() < 3.0 * abs(f[0]) / (len(z) * s0)
    if not (name == "tailsitter" and wind == 5.0):
        assert np.allclose(moved, np.linalg.norm(z, axis=1), rtol=0.01)     # no slip at all


def _slot(veh, name):
    import importlib
    return getattr(importlib.import_module(type(veh).__module__), name)


def _mu(veh):
    return float(veh.params[0][_slot(veh, "P_MU")])


# --- (b) sliding: F > mu N -------------------------------------------------------------------
def test_slides_with_the_coulomb_force_above_mu_N(vehicles):
    """The tailsitter in 8 m/s wind (drag above mu N): it slides, the friction is mu N against
    the feet's velocity within 1 %, so its acceleration is (F - mu N)/m."""
    veh = vehicles["tailsitter"]
    mu = _mu(veh)
    x, u = standing(veh, "tailsitter", Environment(wind_ned_m_s=(8.0, 0.0, 0.0)))
    lifted = x.copy()
    lifted[2] -= 2.0
    assert veh.mass_kg * veh.derivatives(0.0, lifted, u)[3] > 1.3 * mu * veh.mass_kg * veh.gravity_m_s2
    checked = 0
    for k in range(40):                                    # 2 s
        veh.step(x, u, DT, 50)
        if k < 4:                                          # the start: bristles loading, the vehicle rocking
            continue
        f = contact_force_N(veh, x, u)
        a = veh.derivatives(0.0, x, u)[3]
        a_air = veh.derivatives(0.0, np.r_[x[:2], x[2] - 2.0, x[3:]], u)[3]
        n = -f[2]
        assert x[3] > 0.05
        assert f[0] == pytest.approx(-mu * n, rel=0.01)
        assert a == pytest.approx(a_air - mu * n / veh.mass_kg, rel=0.01)
        checked += 1
    assert checked == 36 and x[0] > 0.5


# --- (c) stopping ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["tailsitter", "tiltwing"])
@pytest.mark.parametrize("v0", [1.0, 2.0])
def test_stops_in_the_coulomb_distance(vehicles, name, v0):
    """No air: given v0 along north on its feet it stops (first zero of the velocity) at
    v0^2 / (2 mu g) within 3 %, springs back by its bristles' elastic deflection and rocking
    (tiltwing 2 mm; the tailsitter, whose CG is 0.22 m above feet 0.12 m either side, nearly tips
    in a skid: 7 mm) and then stays put."""
    veh = vehicles[name]
    mu = _mu(veh)
    x, u = standing(veh, name, Environment(**NO_AIR))
    x[3] = v0
    x0 = x.copy()
    d_coulomb = v0 ** 2 / (2.0 * mu * veh.gravity_m_s2)
    first_stop = None
    for _ in range(int(1.5 * v0 / (mu * veh.gravity_m_s2) / DT) + 300):
        veh.step(x, u, DT, 1)
        if first_stop is None and x[3] <= 0.0:
            first_stop = x[0] - x0[0]
    assert first_stop == pytest.approx(d_coulomb, rel=0.03)
    assert first_stop - 0.008 < x[0] - x0[0] <= first_stop
    rest = x[0]
    veh.step(x, u, DT, 5000)
    assert abs(x[0] - rest) < 1e-4 and abs(x[1]) < 1e-3 and np.abs(x[S.VEL]).max() < 1e-5


def test_slides_to_a_stop_in_a_tailwind_and_stays(vehicles):
    """A touch-down at 1 m/s in a 3 m/s tailwind (drag below mu N): it stops and then stays within
    a millimetre for 60 s (the old law crept 0.5 m in that minute)."""
    veh = vehicles["tailsitter"]
    x, u = standing(veh, "tailsitter", Environment(wind_ned_m_s=(3.0, 0.0, 0.0)))
    x[3] = 1.0
    veh.step(x, u, DT, 2000)
    assert np.abs(x[S.VEL]).max() < 1e-4
    rest = x[:2].copy()
    veh.step(x, u, DT, 60_000)
    assert np.abs(x[:2] - rest).max() < 1e-3


# --- (d) RK4 stability of the bristle states -------------------------------------------------
def _jacobian(veh, x, u, h=1e-7):
    J = np.zeros((x.size, x.size))
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        J[:, i] = (veh.derivatives(0.0, xp, u) - veh.derivatives(0.0, xm, u)) / (2.0 * h)
    return J


def _rk4_fast_modes(J, dt=DT):
    """``(max |lambda dt|, max |R(lambda dt)|)`` over the eigenvalues faster than 50 1/s, R RK4's
    amplification factor.  The slower ones are the vehicle's own motions resolved by 20 and more
    steps; some grow (a sliding tailsitter tips forward, +16 1/s: physics, not the integrator)."""
    z = np.linalg.eigvals(J) * dt
    z = z[np.abs(z) > 50.0 * dt]
    return float(np.abs(z).max()), float(np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24).max())


@pytest.mark.parametrize("name", ["tailsitter", "tiltwing"])
@pytest.mark.parametrize("case", ["stuck", "sliding", "light"])
def test_rk4_is_stable_on_the_feet(vehicles, name, case):
    """The linearised vehicle on its feet, stuck in a 2 m/s wind, sliding at 2 m/s, and barely
    touching (1 um deep, 0.3 m/s): every fast eigenvalue well inside RK4's stability region at
    1000 Hz (|lambda dt| < 1 of the limit 2.78)."""
    veh = vehicles[name]
    env = Environment(wind_ned_m_s=(2.0, 0.0, 0.0)) if case == "stuck" else Environment(**NO_AIR)
    x, u = standing(veh, name, env)
    if case == "stuck":
        veh.step(x, u, DT, 3000)
    elif case == "sliding":
        x[3] = 2.0
        veh.step(x, u, DT, 100)
        assert x[3] > 0.9
    else:
        x[3] = 0.3
        veh.step(x, u, DT, 20)
        x[2] -= (feet_N(veh, x)[:, 2]).max() - 1e-6
    fastest, gain = _rk4_fast_modes(_jacobian(veh, x, u))
    assert gain < 1.0 and fastest < 1.0, (fastest, gain)   # the bristle modes at 1000 Hz: 0.5 (1/tau), 0.81 stuck


def test_light_contact_is_not_stiff(vehicles):
    """As the normal force goes to zero the bristle rows of the Jacobian stay bounded (1/tau,
    sigma0 / m): no 1/N term."""
    veh = vehicles["tailsitter"]
    x, u = standing(veh, "tailsitter", Environment(**NO_AIR))
    x[3] = 0.5
    worst = []
    for depth in (1e-4, 1e-6, 1e-8):
        xt = x.copy()
        xt[2] -= (feet_N(veh, xt)[:, 2]).max() - depth
        J = _jacobian(veh, xt, u, h=1e-10)
        worst.append(np.abs(J[veh.foot_states]).max())
    tau = float(veh.params[0][_slot(veh, "P_TAU_B")])
    assert max(worst) < 1.01 / tau, worst


# --- purity, determinism, the drop -----------------------------------------------------------
@pytest.mark.parametrize("name", ["tailsitter", "tiltwing"])
def test_derivatives_are_pure_on_the_ground(vehicles, name):
    """On the ground, feet loaded: x is not written and every row of dx is (whatever dx held)."""
    veh = vehicles[name]
    x, u = standing(veh, name, Environment(wind_ned_m_s=(3.0, 1.0, 0.0)))
    x[3] = 0.2
    veh.step(x, u, DT, 30)
    for high in (False, True):                  # feet on the ground; the vehicle far above it
        xt = x.copy()
        if high:
            xt[2] -= 50.0
        keep = xt.copy()
        out = []
        for fill in (np.nan, 1e300, -7.0):
            dx = np.full(veh.n_states, fill)
            type(veh).derivatives_into(0.0, xt, u, veh.params, dx)
            out.append(dx)
        assert np.array_equal(xt, keep)
        assert np.all(np.isfinite(out[0])) and np.array_equal(out[0], out[1]) and np.array_equal(out[0], out[2])
        if high:                                # off the ground: the bristles relax with tau
            tau = float(veh.params[0][_slot(veh, "P_TAU_B")])
            z = xt[veh.foot_states]
            assert np.any(z != 0.0)
            assert np.array_equal(out[0][veh.foot_states], -z / tau)


@pytest.mark.parametrize("name", ["tailsitter", "tiltwing"])
def test_sliding_on_the_ground_is_deterministic(vehicles, name):
    veh = vehicles[name]
    runs = []
    for _ in range(2):
        x, u = standing(veh, name, Environment(wind_ned_m_s=(4.0, -2.0, 0.0)))
        x[3:5] = (1.0, 0.5)
        x[10:13] = (0.1, -0.2, 0.3)
        veh.step(x, u, DT, 3000)
        runs.append(x.tobytes())
    assert runs[0] == runs[1]


def test_lift_off_relaxes_the_bristles_and_lands_relaxed(vehicles):
    """Sliding, then lifted 1 m: the bristles decay as exp(-t/tau) to nothing (a landing starts from
    a relaxed foot)."""
    veh = vehicles["tailsitter"]
    x, u = standing(veh, "tailsitter", Environment(**NO_AIR))
    x[3] = 1.0
    veh.step(x, u, DT, 10)
    z0 = x[veh.foot_states].copy()
    assert np.abs(z0).max() > 1e-4
    x[2] -= 1.0
    veh.set_environment(Environment(**NO_AIR, gravity_m_s2=0.0))
    veh.step(x, u, DT, 20)                                 # 20 ms = 10 tau
    tau = float(veh.params[0][_slot(veh, "P_TAU_B")])
    assert np.allclose(x[veh.foot_states], z0 * math.exp(-0.02 / tau), rtol=1e-5)


# --- state layout and the vehicle file -----------------------------------------------------------
@pytest.mark.parametrize("name,n_tail", [("tailsitter", 4), ("tiltwing", 13)])
def test_foot_states_follow_the_rate_states(vehicles, name, n_tail):
    veh = vehicles[name]
    assert veh.feet == (0, 1, 2, 3)                            # the four points it stands on
    assert veh.i_foot0 == S.I_ACT0 + n_tail and veh.n_states == veh.i_foot0 + 8
    names = veh.state_names()
    assert len(names) == veh.n_states
    assert names[veh.i_foot0:] == [f"foot{j}_stick_{a}_m" for j in range(4) for a in "ne"]
    assert names[veh.i_foot0 - 1] == (veh.rate_columns() or [a.column for a in veh.actuators])[-1]
    u = veh.command_vector({})
    assert len(veh.steady_actuator_states(u)) == veh.n_states - S.I_ACT0
    x = veh.initial_state(actuator_states=veh.steady_actuator_states(u)[:len(veh.actuators)])
    assert x.size == veh.n_states and np.all(x[veh.foot_states] == 0.0)
    x[veh.foot_states] = 1e-3
    veh.place_on_ground(x)
    assert np.all(x[veh.foot_states] == 0.0)
    assert np.all(veh.params[-1][:4, PT_FOOT] == [0, 1, 2, 3]) and np.all(veh.params[-1][4:, PT_FOOT] == -1)


@pytest.mark.parametrize("path,cls", [(TS_FILE, Tailsitter), (TW_FILE, Tiltwing)])
@pytest.mark.parametrize("sub,key", [
    ((r"^foot = true$", 'foot = "yes"'), "contact.point[0].foot"),
    ((r"^foot = true$", "foot = 1"), "contact.point[0].foot"),
    ((r"^bristle_time_constant_s = \{ value = [^,]+,", "bristle_time_constant_s = { value = 0.0005,"),
     "contact.bristle_time_constant_s"),
    ((r"^bristle_stiffness_N_m = \{ value = [^,]+,", "bristle_stiffness_N_m = { value = 0.0,"),
     "contact.bristle_stiffness_N_m"),
    ((r"^bristle_damping_N_s_m = \{ value = [^,]+,", "bristle_damping_N_s_m = { value = -1.0,"),
     "contact.bristle_damping_N_s_m"),
    ((r"^bristle_damping_N_s_m = .*\n", ""), "contact.bristle_damping_N_s_m"),
])
def test_bad_contact_keys_are_config_errors(tmp_path, path, cls, sub, key):
    with pytest.raises(ConfigError) as e:
        cls(file_with(path, tmp_path, sub))
    assert key in str(e.value)


def test_a_vehicle_without_feet_slides_as_before(tmp_path):
    """No ``foot = true``: no bristle states and the bristle keys are not needed (but refused)."""
    subs = [(r"^foot = true\n", "")] * 4
    p = file_with(TS_FILE, tmp_path, *subs, *[(rf"^bristle_{k} = .*\n", "") for k in
                                               ("stiffness_N_m", "damping_N_s_m", "time_constant_s")])
    v = Tailsitter(p)
    assert v.feet == () and v.n_states == S.I_ACT0 + 4 and v.foot_columns() == []
    with pytest.raises(ConfigError, match="contact.bristle_"):
        Tailsitter(file_with(TS_FILE, tmp_path, *subs))


def test_control_cache_key_follows_the_contact_parameters(tmp_path):
    from sitl.control import cache
    a = Tailsitter()
    b = Tailsitter(file_with(TS_FILE, tmp_path, (r"^bristle_damping_N_s_m = \{ value = [^,]+,",
                                                 "bristle_damping_N_s_m = { value = 30.0,")))
    assert cache.key(a.params, {}, "t") != cache.key(b.params, {}, "t")
    assert cache.key(a.params, {}, "t") == cache.key(Tailsitter().params, {}, "t")
