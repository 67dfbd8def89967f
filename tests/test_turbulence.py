"""Dryden turbulence, gusts and shear (sitl.disturbances.turbulence) against their closed forms:
variance sigma^2, the Dryden spectra (Welch, band-averaged), the exponential autocorrelation of the
longitudinal component, MIL-F-8785C's low-altitude scales; and in the runner, the same realisation
and the same spectrum at 500 Hz and 1 kHz physics."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import welch

from sitl.disturbances.turbulence import FT, KT, Gust, WindField, low_altitude_model
from sitl.runner import run_scenario
from sitl.scenario import parse_scenario
from vehicle_models import ConfigError

V = 20.0
SIGMA = (2.0, 1.5, 1.0)
SCALE = (20.0, 20.0, 10.0)           # short scales: many correlation times in a short series
GRID = 0.01


def _series(seed: int = 3, n: int = 200_000, v: float = V):
    wf = WindField(sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(seed), grid_s=GRID)
    return np.array([wf.update(k * GRID, 50.0, v) for k in range(n)])


@pytest.fixture(scope="module")
def series():
    return _series()


def phi_u(om, sigma, L, v):
    return sigma ** 2 * 2.0 * L / (math.pi * v) / (1.0 + (L * om / v) ** 2)


def phi_v(om, sigma, L, v):
    x = L * om / v
    return sigma ** 2 * L / (math.pi * v) * (1.0 + 3.0 * x * x) / (1.0 + x * x) ** 2


def test_variances_are_sigma_squared(series):
    std = series.std(axis=0)
    for k in range(3):
        assert std[k] == pytest.approx(SIGMA[k], rel=0.06), k
    assert np.abs(series.mean(axis=0)).max() < 0.15


def test_spectra_are_drydens(series):
    for k, phi in ((0, phi_u), (1, phi_v), (2, phi_v)):
        f, p = welch(series[:, k], fs=1.0 / GRID, nperseg=4096)
        om = 2.0 * math.pi * f
        est = p / (2.0 * math.pi)                   # Welch: one-sided per Hz; Dryden: one-sided per rad/s
        ana = phi(om, SIGMA[k], SCALE[k], V)
        for f0, f1 in ((0.05, 0.3), (0.3, 1.0), (1.0, 4.0)):
            band = (f >= f0) & (f < f1)
            assert est[band].mean() == pytest.approx(ana[band].mean(), rel=0.15), (k, f0)


def test_longitudinal_autocorrelation_is_exponential(series):
    u = series[:, 0] - series[:, 0].mean()
    lag = round(SCALE[0] / V / GRID)                 # one correlation time, L / V
    r = np.dot(u[:-lag], u[lag:]) / np.dot(u, u)
    assert r == pytest.approx(math.exp(-1.0), abs=0.05)
    r2 = np.dot(u[:-2 * lag], u[2 * lag:]) / np.dot(u, u)
    assert r2 == pytest.approx(math.exp(-2.0), abs=0.05)


def test_the_realisation_is_the_seeds_and_not_the_query_rate():
    a = WindField(sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(5))
    b = WindField(sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(5))
    c = WindField(sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(6))
    wa = {round(k * 0.004, 6): np.array(a.update(k * 0.004, 50.0, V)) for k in range(2500)}   # 1 kHz physics, 4-step chunks
    wb = {round(k * 0.002, 6): np.array(b.update(k * 0.002, 50.0, V)) for k in range(5000)}   # 500 Hz, 1-step chunks
    common = [t for t in wa if t in wb]
    assert len(common) == 2500
    assert max(np.abs(wa[t] - wb[t]).max() for t in common) < 1e-12
    wc = [c.update(t, 50.0, V) for t in sorted(common)]
    assert np.abs(np.array(wc) - np.array([wa[t] for t in sorted(common)])).max() > 0.1


def test_low_altitude_scales_and_intensities_are_mil_f_8785c():
    (su, sv, sw), (lu, lv, lw) = low_altitude_model(100.0 * FT, 30.0 * KT)
    k = 0.177 + 0.000823 * 100.0
    assert lw == pytest.approx(100.0 * FT) and lu == lv == pytest.approx(100.0 / k ** 1.2 * FT)
    assert sw == pytest.approx(0.1 * 30.0 * KT) and su == sv == pytest.approx(sw / k ** 0.4)
    assert low_altitude_model(1.0, 1.0)[1][2] == pytest.approx(10.0 * FT)      # at least 10 ft
    assert low_altitude_model(2000.0, 1.0) == low_altitude_model(1000.0 * FT, 1.0)


def test_hover_uses_the_airspeed_floor():
    slow = WindField(sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(1), min_airspeed_m_s=5.0)
    floor = WindField(sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(1), min_airspeed_m_s=5.0)
    a = [slow.update(k * GRID, 50.0, 0.0) for k in range(500)]
    b = [floor.update(k * GRID, 50.0, 5.0) for k in range(500)]
    assert np.array_equal(np.array(a), np.array(b))


def test_gust_and_shear_closed_forms():
    g = Gust(t0_s=2.0, amplitude_m_s=6.0, half_length_s=1.5, direction_ned=(0.0, 0.0, -2.0))
    assert np.allclose(g.at(1.99), 0.0) and np.allclose(g.at(5.01), 0.0)
    assert np.allclose(g.at(3.5), [0.0, 0.0, -6.0])
    assert np.allclose(g.at(2.75), [0.0, 0.0, -3.0])
    wf = WindField(mean_ned_m_s=(8.0, 0.0, 0.0), shear_alpha=1.0 / 7.0, shear_ref_m=10.0)
    assert wf.update(0.0, 10.0, 0.0)[0] == pytest.approx(8.0)
    assert wf.update(0.0, 80.0, 0.0)[0] == pytest.approx(8.0 * 8.0 ** (1.0 / 7.0))
    assert wf.update(0.0, 0.0, 0.0)[0] == 0.0


def _drift(rate: int, out) -> np.ndarray:
    # a vehicle with no gravity and no thrust drifts with the air; the floor holds V at 20 m/s
    sc = parse_scenario({
        "vehicle": "tailsitter", "duration_s": 300.0, "physics_rate_hz": rate, "log_rate_hz": 50, "seed": 4,
        "environment": {"gravity_m_s2": 0.0, "turbulence": {"sigma_m_s": list(SIGMA), "scale_m": list(SCALE),
                                                             "min_airspeed_m_s": V}},
        "initial": {"position_ned_m": [0.0, 0.0, -50.0]},
        "controller": {"kind": "open_loop"}}, out / "s.toml")
    res = run_scenario(sc, out)
    assert res.exit_code == 0, res.message
    with open(out / "log.csv") as f:
        rows = list(csv.DictReader(f))
    return np.array([[float(r[k]) for k in ("wind_n_m_s", "wind_e_m_s", "wind_d_m_s", "gust_p_rad_s", "gust_q_rad_s",
                                            "gust_r_rad_s")] for r in rows])


def test_in_the_runner_the_same_turbulence_at_500_hz_and_1_khz(tmp_path):
    w1 = _drift(1000, tmp_path / "a")
    w2 = _drift(500, tmp_path / "b")
    assert w1.shape == w2.shape
    assert np.abs(w1[:, :3] - w2[:, :3]).max() < 0.05   # the same realisation (airspeeds within a 2 % cell)
    assert np.abs(w1[:, 3:] - w2[:, 3:]).max() < 0.05 * np.abs(w1[:, 3:]).max()     # the angular ones too
    assert w1[:, 3].std() > 0.1                          # rad/s: they are there
    for w in (w1, w2):
        f, p = welch(w[:, 2], fs=50.0, nperseg=2048)
        band = (f >= 0.3) & (f < 2.0)
        ana = phi_v(2.0 * math.pi * f, SIGMA[2], SCALE[2], V)
        assert (p / (2.0 * math.pi))[band].mean() == pytest.approx(ana[band].mean(), rel=0.2)
        assert w.std(axis=0)[0] == pytest.approx(SIGMA[0], rel=0.15)


def test_turbulence_keys_are_checked():
    base = {"vehicle": "tailsitter", "controller": {"kind": "open_loop"}}
    for env, key in (({"turbulence": {"intensity": "strong"}}, "environment.turbulence.intensity"),
                     ({"turbulence": {"intensity": "light", "sigma_m_s": [1, 1, 1]}}, "environment.turbulence.sigma_m_s"),
                     ({"turbulence": {"scale_m": [1, 0, 1]}}, "environment.turbulence.scale_m"),
                     ({"gust": [{"half_length_s": 0}]}, "environment.gust[0].half_length_s")):
        with pytest.raises(ConfigError) as e:
            parse_scenario(dict(base, environment=env), "x.toml")
        assert e.value.key == key


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_tailsitter_hover_forward_hover_in_moderate_turbulence_meets_its_criteria(tmp_path, seed):
    """Issue 12's case in MIL-F-8785C moderate turbulence: the back transition's reference no longer
    waits for ever on an airspeed that gusts hold up (light turbulence, seed 2: 19 m lost before)."""
    from sitl.scenario import load_scenario
    root = Path(__file__).resolve().parents[1]
    sc = load_scenario(root / "missions" / "tailsitter_hover_forward_hover.toml",
                       {"seed": seed, "environment.turbulence": {"intensity": "moderate"}})
    res = run_scenario(sc, tmp_path)
    assert res.exit_code == 0, res.message
    assert res.summary["source"]["altitude_lost_m"] <= 5.0


@pytest.mark.parametrize("wind_from_deg", [0, 45, 90, 135, 180, 225, 270, 315])
def test_tailsitter_hover_forward_hover_in_8_m_s_of_wind_and_moderate_turbulence(tmp_path, wind_from_deg):
    """Issue 22: the hover-forward-hover in moderate turbulence and 8 m/s of wind from each of 8
    directions meets its scenario's criteria (no fall, at most 5 m lost and 10 m off the altitude
    setpoint).  Before the back transition started with the ramp (TailsitterController.
    _ramping_to_hover) a cross wind from the east fell from 100 m and one from the west lost 27 m."""
    from sitl.scenario import load_scenario
    root = Path(__file__).resolve().parents[1]
    a = math.radians(wind_from_deg)
    sc = load_scenario(root / "missions" / "tailsitter_hover_forward_hover.toml",
                       {"environment.wind_ned_m_s": [-8.0 * math.cos(a), -8.0 * math.sin(a), 0.0],
                        "environment.turbulence": {"intensity": "moderate"}})
    res = run_scenario(sc, tmp_path)
    assert res.exit_code == 0, res.message
    assert res.summary["source"]["max_altitude_error_m"] <= 10.0
    assert res.summary["source"]["altitude_lost_m"] <= 5.0


def test_the_criteria_follow_the_weather():
    """[criteria] per weather (issue 22): Table 2 (time, ground distance, energy) is judged in calm
    air only; in turbulence the altitude bound is 5 m (light) and 10 m (moderate), and severe
    turbulence judges no altitude (the run must complete: no fall)."""
    from sitl.scenario import load_scenario
    root = Path(__file__).resolve().parents[1]
    for name in ("tiltwing_transition_0_30.toml", "tiltwing_transition_30_0.toml"):
        path = root / "missions" / name
        calm = load_scenario(path).criteria
        assert (calm.max_altitude_error_m, calm.paper_tolerance, calm.require_transition) == (3.0, 0.30, True)
        wind = load_scenario(path, {"environment.wind_ned_m_s": [0.0, 5.0, 0.0]}).criteria
        assert (wind.max_altitude_error_m, wind.paper_tolerance) == (3.0, None)
        for intensity, limit in (("light", 5.0), ("moderate", 10.0), ("severe", None)):
            c = load_scenario(path, {"environment.turbulence": {"intensity": intensity}}).criteria
            assert (c.max_altitude_error_m, c.paper_tolerance, c.require_transition) == (limit, None, True)
    ts = root / "missions" / "tailsitter_hover_forward_hover.toml"
    c = load_scenario(ts, {"environment.turbulence": {"intensity": "light"}}).criteria
    assert (c.max_altitude_error_m, c.max_altitude_lost_m) == (5.0, 5.0)
    c = load_scenario(ts, {"environment.turbulence": {"intensity": "moderate"}}).criteria
    assert (c.max_altitude_error_m, c.max_altitude_lost_m) == (10.0, 5.0)
    with pytest.raises(ConfigError) as e:
        load_scenario(ts, {"criteria.calm_air_only": ["max_speed"]})
    assert "criteria.calm_air_only" in str(e.value)
    with pytest.raises(ConfigError) as e:
        load_scenario(ts, {"criteria.light": {"paper_tolerance": 0.3}})
    assert "criteria.paper_tolerance" in str(e.value)        # still a tilt-wing criterion only


@pytest.mark.parametrize("name, speed, hover", [("tiltwing", 30.0, False), ("tiltwing", 0.0, False),
                                               ("tailsitter", 18.0, False), ("tailsitter", 0.0, True)])
def test_a_run_from_trim_starts_on_the_trim_in_the_air(tmp_path, name, speed, hover):
    """The trims are air-relative: started from a trim in a steady wind the vehicle moves with the
    air at the trim's airspeed, no sideslip (the tailsitter's hover holds its ground position).
    Before, a tilt-wing at 30 m/s in an 8 m/s quartering head wind began at 36 m/s of airspeed and
    9 deg of sideslip, and hovering in an 8 m/s head wind at 8 m/s of airspeed (its transition
    then began part-way through the corridor, past the low-speed band)."""
    from sitl.runner import build
    from sitl.scenario import parse_scenario
    wind = np.array([-5.657, -5.657, 0.0])
    sc = parse_scenario({"vehicle": name, "duration_s": 1.0, "environment": {"wind_ned_m_s": wind.tolist()},
                         "initial": {"position_ned_m": [0.0, 0.0, -100.0], "from_trim": True},
                         "controller": {"kind": "builtin", "speed_m_s": speed, "altitude_m": 100.0}},
                        tmp_path / "s.toml")
    _, x, _ = build(sc)
    ground = np.array(x[3:6])
    air = ground - wind
    if hover:
        assert np.linalg.norm(ground) < 1e-9
    else:
        assert np.linalg.norm(air) == pytest.approx(speed, abs=1e-6)
        assert abs(air[1]) < 1e-6                        # heading north: no sideslip


B = 1.0                 # wingspan, m


@pytest.fixture(scope="module")
def angular():
    wf = WindField(sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(5), grid_s=GRID, wingspan_m=B)
    lin, ang = [], []
    for k in range(200_000):
        lin.append(wf.update(k * GRID, 50.0, V))
        ang.append(wf.last_gust_B.copy())
    return wf, np.array(lin), np.array(ang)


def test_angular_components_are_mil_f_8785c(angular):
    """p: its variance (closed form) and time constant 4b/(pi V); q, r: the spectra of the vertical
    and lateral gradients, (omega/V)^2 / (1 + (k b omega / (pi V))^2) times Phi_w, Phi_v (k = 4, 3),
    and their signs, q = -dw/dx, r = +dv/dx."""
    wf, lin, ang = angular
    sw, lw = SIGMA[2], SCALE[2]
    sigma_p = sw * math.sqrt(0.8 * math.pi ** 2 / (8.0 * B * lw) * (math.pi * lw / (4.0 * B)) ** (1.0 / 3.0))
    assert ang[:, 0].std() == pytest.approx(sigma_p, rel=0.06)
    p0 = ang[:, 0] - ang[:, 0].mean()
    tau_p = 4.0 * B / (math.pi * V)
    lag = round(tau_p / GRID)
    assert np.dot(p0[:-lag], p0[lag:]) / np.dot(p0, p0) == pytest.approx(math.exp(-lag * GRID / tau_p), abs=0.05)
    for k, kb, comp in ((1, 4.0, 2), (2, 3.0, 1)):
        f, p = welch(ang[:, k], fs=1.0 / GRID, nperseg=4096)
        om = 2.0 * math.pi * f
        ana = (om / V) ** 2 / (1.0 + (kb * B * om / (math.pi * V)) ** 2) * phi_v(om, SIGMA[comp], SCALE[comp], V)
        for f0, f1 in ((0.3, 1.0), (1.0, 4.0), (4.0, 10.0)):
            band = (f >= f0) & (f < f1)
            assert (p / (2.0 * math.pi))[band].mean() == pytest.approx(ana[band].mean(), rel=0.15), (k, f0)
    assert np.corrcoef(ang[:, 1], -np.gradient(lin[:, 2], GRID))[0, 1] > 0.2
    assert np.corrcoef(ang[:, 2], np.gradient(lin[:, 1], GRID))[0, 1] > 0.2


@pytest.mark.parametrize("name", ["tailsitter", "tiltwing"])
def test_the_air_turning_is_the_body_turning_the_other_way(name):
    """Aerodynamically an angular gust is the body rate's negative: the wrench at rest in a rotating
    air equals the wrench of a body rotating the other way in still air (forces and moments)."""
    import importlib

    from vehicle_models import load_vehicle
    from vehicle_models import state as S
    v = load_vehicle(name)
    wrench = importlib.import_module(f"vehicle_models.{name}")._wrench
    x = v.initial_state((0.0, 0.0, -50.0), velocity_N=(15.0, 0.0, 0.0))      # level, 15 m/s, wings level
    u = v.command_vector({})
    g = np.array([0.3, -0.2, 0.25])
    v.params[0][S.ENV_GUST_W:S.ENV_GUST_W + 3] = g
    a = np.array(wrench(x, u, v.params, np.zeros_like(x))[:6])
    v.params[0][S.ENV_GUST_W:S.ENV_GUST_W + 3] = 0.0
    x2 = x.copy()
    x2[S.I_W0:S.I_W0 + 3] = -g
    b = np.array(wrench(x2, u, v.params, np.zeros_like(x))[:6])
    c = np.array(wrench(x, u, v.params, np.zeros_like(x))[:6])
    assert a == pytest.approx(b, rel=1e-12, abs=1e-12)
    assert np.abs(a[3:] - c[3:]).max() > 1e-3          # N m: the gust's moment is there


def test_a_field_started_on_the_ground_has_the_turbulence_of_the_height_it_flies_at():
    """MIL-F-8785C's low-altitude sigma and L are functions of the height: a field started at the
    ground (10 ft scales: L_w = 3 m) and then flown at 30 m must have the 30 m field's statistics
    (variance sigma(h)^2 and, for u, the autocorrelation exp(-1) at the lag L_u(h) / V), not the
    ground's.  Before the fix the filters kept the start height's sigma and L for the whole flight."""
    h, v = 30.0, 20.0
    (su, _, sw), (lu, _, lw) = low_altitude_model(h, W20)
    wf = WindField(intensity="moderate", rng=np.random.default_rng(4), wingspan_m=B)
    wf.update(0.0, 0.0, v)                                   # starts on the ground
    rows = np.array([wf.update(k * GRID, h, v) for k in range(1, 200_000)])
    assert rows[:, 2].std() == pytest.approx(sw, rel=0.08)
    assert rows[:, 0].std() == pytest.approx(su, rel=0.15)
    u = rows[:, 0] - rows[:, 0].mean()
    lag = round(lu / v / GRID)
    assert np.dot(u[:-lag], u[lag:]) / np.dot(u, u) == pytest.approx(math.exp(-1.0), abs=0.08)
    w = rows[:, 2] - rows[:, 2].mean()
    lag_w = round(lw / v / GRID)                             # Dryden w: (1 - x / 2) e^-x at x = 1
    assert np.dot(w[:-lag_w], w[lag_w:]) / np.dot(w, w) == pytest.approx(0.5 * math.exp(-1.0), abs=0.08)
    assert wf.last_gust_B is not None and wf.sigma_p(h) < wf.sigma_p(0.0)


def test_the_turbulence_is_continuous_when_its_height_and_airspeed_change():
    """The filters change with the height (L, sigma) and the airspeed (tau = L / V) on 2 % grids; the
    turbulence itself must not step when they do (the angular gusts differentiate it: a step of
    delta m/s on one 10 ms grid step is a pitch gust of delta / (V tau_q)).  In a take-off and
    acceleration (0 -> 60 m, 5 -> 30 m/s in 30 s) each 10 ms increment of w, divided by what the
    Dryden spectrum gives over dt at the height and speed of the moment (its omega^-2 tail:
    sigma sqrt(3 dt / tau)), is a unit normal: std 1, nothing beyond 5.5."""
    wf = WindField(intensity="moderate", rng=np.random.default_rng(2), wingspan_m=B)
    t = np.arange(3000) * GRID
    h, v = 2.0 * t, 5.0 + t * 25.0 / 30.0
    rows = np.array([wf.update(tk, hk, vk) for tk, hk, vk in zip(t, h, v)])
    sw = np.array([low_altitude_model(x, W20)[0][2] for x in h])
    lw = np.array([low_altitude_model(x, W20)[1][2] for x in h])
    z = np.diff(rows[:, 2]) / (sw[1:] * np.sqrt(3.0 * GRID * v[1:] / lw[1:]))
    assert z.std() == pytest.approx(1.0, rel=0.1)
    assert np.abs(z).max() < 5.5


W20 = 30.0 * KT


@pytest.mark.parametrize("wind_to_deg", [0.0, 30.0, 135.0, -100.0])
def test_the_turbulence_is_its_wind_axes_turned_by_the_mean_winds_direction(wind_to_deg):
    """The components are along the mean wind (u), across it (v, to its right: the axes (u, v, w)
    right-handed with w down) and down (w): the NED turbulence is (u, v) turned by the wind's
    direction psi, ``n = u cos psi - v sin psi``, ``e = u sin psi + v cos psi``, so that from any
    direction the same seed gives the same realisation in the wind's axes (here against a twin
    field's own (u, v, w), sample by sample)."""
    psi = math.radians(wind_to_deg)
    mean = (8.0 * math.cos(psi), 8.0 * math.sin(psi), 0.0)
    wf = WindField(mean_ned_m_s=mean, sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(9))
    twin = WindField(sigma_m_s=SIGMA, scale_m=SCALE, rng=np.random.default_rng(9))
    ned = np.array([wf.update(k * 0.004, 50.0, V) for k in range(1000)]) - np.array(mean)
    uvw = np.array([twin.turbulence(k * 0.004, 50.0, V)[:3] for k in range(1000)])
    c, s = math.cos(psi), math.sin(psi)
    along, across = c * ned[:, 0] + s * ned[:, 1], -s * ned[:, 0] + c * ned[:, 1]
    assert np.abs(uvw).max() > 0.5
    assert np.abs(along - uvw[:, 0]).max() < 1e-12
    assert np.abs(across - uvw[:, 1]).max() < 1e-12
    assert np.abs(ned[:, 2] - uvw[:, 2]).max() < 1e-12


@pytest.mark.parametrize("sigma, still", [((2.0, 0.0, 1.0), "r"), ((2.0, 1.5, 0.0), "pq")])
def test_the_physics_gets_p_q_r_with_q_from_the_vertical_and_r_from_the_lateral_turbulence(sigma, still):
    """The physics' air slot (``out[3:6]``, body FRD p, q, r): q is the vertical component's
    gradient along the path and p its rolling spectrum (both zero without vertical turbulence),
    r the lateral one's (zero without lateral turbulence)."""
    wf = WindField(sigma_m_s=sigma, scale_m=SCALE, rng=np.random.default_rng(2), wingspan_m=B)
    out = np.zeros(6)
    rows = []
    for k in range(3000):
        wf.update(k * 0.004, 50.0, V, out)
        assert np.array_equal(out[3:], wf.last_gust_B)
        rows.append(out[3:].copy())
    std = dict(zip("pqr", np.array(rows).std(axis=0)))
    for axis in "pqr":
        if axis in still:
            assert std[axis] < 1e-12, axis
        else:
            assert std[axis] > 1e-3, axis


def test_tiltwing_across_the_slipstream_stall_break_in_light_turbulence_and_a_cross_wind(tmp_path):
    """Issue 22, step 2 (docs/controller.md, cause 3): the built-in tilt-wing from its 3 m/s trim
    towards 8 m/s, across the stall break of the wing's slipstream strips (4.4-6.6 m/s), in light
    turbulence with 8 m/s of wind from the west.  With each point's own LQR (the gains before the
    robust lateral region 1: ``bench_weather.py --tiltwing-set robust_abscissa_max=1e9``) it fell
    from 100 m; now it reaches the 8 m/s trim within the light-turbulence bound.  (The scheduler's
    final settling gate, eps1 < 1 m/s with rates and attitude settled, is not met within the 45 s:
    the transition does not count as completed; what is left.)"""
    from sitl.scenario import load_scenario
    root = Path(__file__).resolve().parents[1]
    sc = load_scenario(root / "missions" / "tiltwing_transition_0_30.toml",
                       {"controller.speed_m_s": [[0.0, 3.0], [2.0, 8.0]], "duration_s": 45.0, "seed": 0,
                        "environment.wind_ned_m_s": [0.0, 8.0, 0.0],
                        "environment.turbulence": {"intensity": "light"}})
    res = run_scenario(sc, tmp_path)
    s = res.summary
    assert s["simulated_s"] >= 45.0 - 1e-6, res.message
    assert s["source"]["max_altitude_error_m"] <= 5.0
    with open(tmp_path / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert min(-float(r["down_m"]) for r in rows) > 95.0
    assert max(float(r["U_ref_m_s"]) for r in rows) == 8.0          # through the break to the 8 m/s trim


@pytest.mark.parametrize("index, seed, wind", [(4, 1586522274, [1.332371, -1.363817, 0.0]),
                                               (8, 396047450, [-5.768445, 5.69372, 0.0])])
def test_tiltwing_transition_completes_in_moderate_turbulence(tmp_path, index, seed, wind):
    """Issue 22 (missions/sweep_tiltwing_transition.toml, samples 4 and 8: moderate turbulence,
    1.9 and 8.1 m/s of wind): the 0 -> 30 m/s transition completes within the scenario's run with
    at most 10 m of altitude error.  At 2b794f8 neither had completed at 140 s: the gates waited
    out a yaw excursion at 3.5 m/s (sample 4: 52 deg; 29 s held on eps3) and at 6 m/s (sample 8:
    +-60 deg for 20 s), a 6.6 deg heading offset at 16.5 m/s that a long cross gust held for 25 s,
    and the body-axis acceleration (eps5) at 27 m/s in every step of the last 10 s."""
    from sitl.scenario import load_scenario
    root = Path(__file__).resolve().parents[1]
    sc = load_scenario(root / "missions" / "tiltwing_transition_0_30.toml",
                       {"seed": seed, "environment.wind_ned_m_s": wind,
                        "environment.turbulence": {"intensity": "moderate"}})
    res = run_scenario(sc, tmp_path)
    assert res.exit_code == 0, res.message
    assert res.summary["source"]["transition_time_s"] is not None
    assert res.summary["source"]["max_altitude_error_m"] <= 10.0
