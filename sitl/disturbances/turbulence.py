"""Dryden turbulence, discrete gusts and wind shear (inputs to the physics, outside the derivatives).

Dryden spectra (MIL-F-8785C sec. 3.7.2; MIL-HDBK-1797 sec. 4.9), one-sided in the temporal
frequency ``omega`` (rad/s) at airspeed ``V`` (the frozen field, Taylor's hypothesis)::

    Phi_u(omega) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u omega / V)^2)
    Phi_v(omega) = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v omega / V)^2) / (1 + (L_v omega / V)^2)^2

(``w`` as ``v`` with ``L_w``, ``sigma_w``); each integrates to its ``sigma^2`` over ``0..inf``.  The
shaping filters are ``H_u = sigma_u sqrt(2 L_u / (pi V)) / (1 + tau s)`` and ``H_v = sigma_v
sqrt(L_v / (pi V)) (1 + sqrt(3) tau s) / (1 + tau s)^2`` with ``tau = L / V``, driven by white noise
of one-sided spectral density 1.  They are stepped on a fixed grid of ``grid_s`` (default 10 ms)
with their exact discretisation (``u`` an AR(1); ``v``, ``w`` a two-state system, its transition
matrix and noise covariance from Van Loan's matrix exponential) and started from their stationary
distribution; between grid points the wind is interpolated linearly.  So the realisation depends
on the seed and the airspeed history only, not on the physics rate.

Low-altitude model (``h`` in feet above ground, at least 10 ft; MIL-F-8785C): ``L_w = h``,
``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``; ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w /
(0.177 + 0.000823 h)^0.4`` with ``W20`` the wind at 20 ft: light 15 kt, moderate 30 kt, severe 45 kt.
The scales and intensities follow the vehicle's height: each grid step uses ``sigma(h)`` and ``L(h)``
of the height it is given (the filters are time-varying: their states carry over, their dynamics
``tau = L / V`` and gains change), so a flight that takes off meets the turbulence of the height it
climbs to, not the 10 ft scales of the ground it started from.
Above 1000 ft the 1000 ft values are kept (the medium/high-altitude model is not needed below
300 m, where these vehicles fly).  The components are along the mean wind (``u``), across it
(``v``) and vertical (``w``, positive down), rotated into NED.

Airspeed floor: ``V`` in the filters is at least ``min_airspeed_m_s`` (default 5 m/s): in hover the
frozen-field assumption fails (the vehicle does not move through the field) and ``L / V`` would
grow without bound.

Angular components (MIL-F-8785C; the "Dryden Wind Turbulence Model" of MATLAB's Aerospace
Blockset), with ``b`` the wingspan, in body axes, as the air's angular velocity ``w_gust_B`` (the
aerodynamics see ``w_B - w_gust_B``)::

    Phi_p(omega) = sigma_w^2 0.8 (pi L_w / (4 b))^(1/3) / (L_w V (1 + (4 b omega / (pi V))^2))
    q_g = -(s / V) / (1 + 4 b s / (pi V)) w_g         r_g = +(s / V) / (1 + 3 b s / (pi V)) v_g

``p`` an AR(1) of the exact variance ``sigma_p^2 = sigma_w^2 0.8 pi^2 / (8 b L_w) (pi L_w / (4 b))^(1/3)``
and time constant ``4 b / (pi V)``; ``q`` and ``r`` the gradients of the vertical and lateral
components along the flight path, through their first-order lags
(``q_g = -f_w' / V`` with ``f_w' = (w_g - f_w) / tau_q``, updated exactly over a step for ``w_g``
linear between grid points, as the wind is interpolated).
The signs make ``q_g = -dw_g/dx`` and ``r_g = +dv_g/dx`` (a point ``x`` ahead of the CG sees now
what the CG sees ``x / V`` later, so ``d/dx = (1/V) d/dt``): more downflow ahead of the CG acts on
the surfaces as a nose-up pitch rate ``q - q_g`` would.  The spectra are the airplane's in forward flight, with ``u``, ``v``, ``w`` taken along
the mean wind; at the hover floor they are no more than an order of magnitude.

Discrete gust (MIL-F-8785C 3.7.3): ``v = A / 2 (1 - cos(pi (t - t0) / T))`` for ``0 <= t - t0 <= 2 T``
(``T`` the half length in seconds), along a given NED direction.  Wind shear: the mean wind times
``(h / h_ref)^alpha`` (the power law, ``alpha`` 1/7 over open ground), 0 at the ground.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FT = 0.3048
KT = 0.514444
W20_M_S = {"light": 15.0 * KT, "moderate": 30.0 * KT, "severe": 45.0 * KT}


def vertical_gust_angle_deg(airspeed_m_s: float, n_sigma: float, intensity: str = "light") -> float:
    """The angle of attack (deg) a vertical gust of ``n_sigma`` times the intensity's ``sigma_w``
    (``0.1 W20``, the low-altitude model) adds at ``airspeed_m_s``: ``n asin(sigma_w / V)``; what an
    airframe's level-flight stall margin must hold."""
    return n_sigma * math.degrees(math.asin(0.1 * W20_M_S[intensity] / airspeed_m_s))


def low_altitude_model(h_m: float, w20_m_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """MIL-F-8785C low-altitude Dryden ``(sigma_u, sigma_v, sigma_w)`` m/s and ``(L_u, L_v, L_w)`` m at
    height ``h_m`` (clamped to 10..1000 ft) for the wind ``w20_m_s`` at 20 ft."""
    h = min(max(h_m / FT, 10.0), 1000.0)
    k = 0.177 + 0.000823 * h
    lw = h * FT
    lu = h / k ** 1.2 * FT
    sw = 0.1 * w20_m_s
    su = sw / k ** 0.4
    return (su, su, sw), (lu, lu, lw)


def _van_loan(a: np.ndarray, g: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ``z' = A z + G n`` with white ``n`` of delta strength 1: ``(Ad, Qd)``."""
    from scipy.linalg import expm
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = g @ g.T
    m[n:, n:] = a.T
    e = expm(m * dt)
    ad = e[n:, n:].T
    qd = ad @ e[:n, n:]
    return ad, 0.5 * (qd + qd.T)


class _Filter:
    """One Dryden component on the grid: ``order`` 1 (``u``) or 2 (``v``, ``w``), of unit ``sigma``
    and scaled by the ``sigma`` given at every step.  Its dynamics depend on ``tau = L / V`` alone
    (the low-altitude model's ``L`` changes with the height, the airspeed with the flight); the
    discretisations are kept on a 2 % grid of ``tau``.  The filter is realised in observable
    canonical form, whose first state is the output: when ``tau`` or ``sigma`` changes the
    turbulence stays continuous (only its derivatives change), so the angular components, which
    differentiate it, see no step."""

    def __init__(self, order: int, grid_s: float):
        self.order, self.dt = order, grid_s
        self.z = [0.0] * order
        self._key = None
        self._cache: dict[int, tuple] = {}

    def _matrices(self, tau: float) -> None:
        """The discretisation at ``tau`` (s), on a 2 % grid (``tau = exp(k / 50)``), each computed
        once: a realisation is a function of the grid points ``tau`` visits."""
        key = round(math.log(tau) * 50.0)
        if key == self._key:
            return
        self._key = key
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = self._compute(math.exp(key / 50.0))
        self.tau, self.ad, self.lq, self.p_stat, self._ad, self._lq = hit

    def _compute(self, tau: float):
        # one-sided unit spectral density in rad/s = a two-sided density of 1/2: delta strength pi.
        # order 1: H = k / (1 + tau s), k = sqrt(2 tau / pi); order 2: H = k (1 + sqrt(3) tau s) /
        # (1 + tau s)^2 = (b1 s + b0) / (s^2 + a1 s + a0), k = sqrt(tau / pi): x1' = -a1 x1 + x2 + b1 n,
        # x2' = -a0 x1 + b0 n, output x1
        rpi = math.sqrt(math.pi)
        if self.order == 1:
            k = math.sqrt(2.0 * tau / math.pi)
            a = np.array([[-1.0 / tau]])
            g = np.array([[rpi * k / tau]])
        else:
            k = math.sqrt(tau / math.pi)
            a = np.array([[-2.0 / tau, 1.0], [-1.0 / tau ** 2, 0.0]])
            g = np.array([[rpi * k * math.sqrt(3.0) / tau], [rpi * k / tau ** 2]])
        from scipy.linalg import solve_continuous_lyapunov
        ad, qd = _van_loan(a, g, self.dt)
        lq = np.linalg.cholesky(qd + 1e-300 * np.eye(self.order))
        p_stat = solve_continuous_lyapunov(a, -(g @ g.T))
        return tau, ad, lq, p_stat, ad.ravel().tolist(), lq.ravel().tolist()

    def start(self, sigma: float, tau: float, rng: np.random.Generator) -> float:
        self._matrices(tau)
        self.z = (np.linalg.cholesky(self.p_stat + 1e-300 * np.eye(self.order)) @ rng.standard_normal(self.order)).tolist()
        return self.output(sigma)

    def output(self, sigma: float) -> float:
        return sigma * self.z[0]

    def step(self, sigma: float, tau: float, e0: float, e1: float = 0.0) -> float:
        """One grid step with the standard normal draws ``e0`` (and ``e1``), plain floats."""
        self._matrices(tau)
        z = self.z
        if self.order == 1:
            z[0] = self._ad[0] * z[0] + self._lq[0] * e0
        else:
            a, q = self._ad, self._lq
            z0 = a[0] * z[0] + a[1] * z[1] + q[0] * e0
            z1 = a[2] * z[0] + a[3] * z[1] + q[2] * e0 + q[3] * e1
            z[0], z[1] = z0, z1
        return self.output(sigma)


@dataclass
class Gust:
    """A discrete 1-cos gust: ``amplitude_m_s`` along ``direction_ned`` (normalised), from ``t0_s``,
    rising over ``half_length_s`` and falling over the same."""
    t0_s: float
    amplitude_m_s: float
    half_length_s: float
    direction_ned: tuple[float, float, float] = (0.0, 0.0, -1.0)

    def __post_init__(self):
        n = math.sqrt(sum(c * c for c in self.direction_ned))
        self._unit = tuple(c / n for c in self.direction_ned)

    def at(self, t_s: float) -> tuple[float, float, float]:
        tt = t_s - self.t0_s
        if tt < 0.0 or tt > 2.0 * self.half_length_s:
            return 0.0, 0.0, 0.0
        a = 0.5 * self.amplitude_m_s * (1.0 - math.cos(math.pi * tt / self.half_length_s))
        return a * self._unit[0], a * self._unit[1], a * self._unit[2]


@dataclass
class WindField:
    """The air's velocity (NED, m/s) at a time, a height and an airspeed: the mean wind (with the
    shear profile if ``shear_alpha`` is set), Dryden turbulence (if ``sigma`` is set) and gusts.

    ``update(t_s, h_m, airspeed_m_s)`` advances the turbulence grid to ``t_s`` (the runner calls it
    before every physics chunk, times increasing) and returns the wind for the chunk."""
    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigma_m_s: tuple[float, float, float] | None = None
    scale_m: tuple[float, float, float] | None = None
    intensity: str | None = None            # light / moderate / severe: sigma and L from the height
    w20_m_s: float | None = None
    min_airspeed_m_s: float = 5.0
    grid_s: float = 0.01
    shear_alpha: float | None = None
    shear_ref_m: float = 10.0
    gusts: list[Gust] = field(default_factory=list)
    rng: np.random.Generator | None = None
    wingspan_m: float | None = None         # the angular components need it (None: linear only)

    def __post_init__(self):
        self.mean = np.asarray(self.mean_ned_m_s, dtype=float)
        self.turbulent = self.sigma_m_s is not None or self.intensity is not None or self.w20_m_s is not None
        if self.turbulent and self.rng is None:
            raise ValueError("turbulence needs the run's random generator")
        wn, we = self.mean[0], self.mean[1]
        psi = math.atan2(we, wn) if math.hypot(wn, we) > 1e-9 else 0.0
        c, s = math.cos(psi), math.sin(psi)
        self._cs = (c, s)               # (along, across, down) -> NED: a turn by the mean wind's direction
        self._filters: list[_Filter] | None = None
        self._t_grid = 0.0
        self.angular = self.turbulent and self.wingspan_m is not None
        self._prev = [0.0] * 6
        self._next = [0.0] * 6
        self._e_wv = [0.0, 0.0]         # the lags of w and v behind q_g and r_g, less w and v
        self._mean = self.mean.tolist()
        self.last = self.mean.copy()
        self.last_gust_B = np.zeros(3)  # the air's angular velocity, body FRD, rad/s

    def parameters(self, h_m: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """``(sigma, L)`` of the turbulence at height ``h_m``: given, or the low-altitude model's."""
        if self.sigma_m_s is not None:
            sig = tuple(self.sigma_m_s)
            _, lm = low_altitude_model(h_m, 1.0)
            return sig, tuple(self.scale_m) if self.scale_m is not None else lm
        w20 = self.w20_m_s if self.w20_m_s is not None else W20_M_S[self.intensity or "light"]
        sig, lm = low_altitude_model(h_m, w20)
        return sig, tuple(self.scale_m) if self.scale_m is not None else lm

    def _draw(self) -> list[float]:
        """Standard normal draws for one grid step (u: 1, v: 2, w: 2, then p: 1), in that order."""
        return self.rng.standard_normal(6 if self.angular else 5).tolist()

    def _grid_step(self, v: float, h_m: float) -> list[float]:
        e = self._draw()
        sig, lm = self.parameters(h_m)
        fu, fv, fw = self._filters[:3]
        out = [fu.step(sig[0], lm[0] / v, e[0]), fv.step(sig[1], lm[1] / v, e[1], e[2]),
               fw.step(sig[2], lm[2] / v, e[3], e[4]), 0.0, 0.0, 0.0]
        if self.angular:
            p_g = self._filters[3].step(self._sigma_p(sig[2], lm[2]), self._tau_p(v), e[5])
            out[3:] = self._angular(v, p_g, self._prev[1], self._prev[2], out[1], out[2])
        return out

    def _angular(self, v: float, p_g: float, v_old: float, w_old: float, v_g: float, w_g: float) -> list[float]:
        """(p, q, r) of the air at the new grid point (module docstring): the lags ``f`` of ``w`` and
        ``v`` advanced over one step exactly for an input linear between the grid points (as the
        wind is interpolated), kept as ``e = f - input``: ``e' = -e / tau - input'``, so
        ``e <- phi e - (delta / h) tau (1 - phi)``; then ``f' = -e / tau``."""
        b, h = self.wingspan_m, self.grid_s
        tau_q, tau_r = 4.0 * b / (math.pi * v), 3.0 * b / (math.pi * v)
        e = self._e_wv
        for i, (tau, old, new) in enumerate(((tau_q, w_old, w_g), (tau_r, v_old, v_g))):
            phi = math.exp(-h / tau)
            e[i] = phi * e[i] - (new - old) / h * tau * (1.0 - phi)
        # q_g = -(1/V) f_w' = e_w / (V tau_q); r_g = +(1/V) f_v' = -e_v / (V tau_r)
        return [p_g, e[0] / (v * tau_q), -e[1] / (v * tau_r)]

    def sigma_p(self, h_m: float) -> float:
        """The roll gust's standard deviation (rad/s) at height ``h_m`` (module docstring)."""
        sig, lm = self.parameters(h_m)
        return self._sigma_p(sig[2], lm[2])

    def _sigma_p(self, sigma_w: float, l_w: float) -> float:
        b = self.wingspan_m
        return sigma_w * math.sqrt(0.8 * math.pi ** 2 / (8.0 * b * l_w) * (math.pi * l_w / (4.0 * b)) ** (1.0 / 3.0))

    def _tau_p(self, v: float) -> float:
        """p: an AR(1) of time constant ``4 b / (pi V)`` (``L = 4 b / pi``), s."""
        return 4.0 * self.wingspan_m / (math.pi * v)

    def _start(self, h_m: float, v: float) -> None:
        sig, lm = self.parameters(h_m)
        self._filters = [_Filter(1, self.grid_s), _Filter(2, self.grid_s), _Filter(2, self.grid_s)]
        self._prev = [f.start(sig[i], lm[i] / v, self.rng) for i, f in enumerate(self._filters)] + [0.0, 0.0, 0.0]
        if self.angular:
            self._filters.append(_Filter(1, self.grid_s))
            self._prev[3] = self._filters[3].start(self._sigma_p(sig[2], lm[2]), self._tau_p(v), self.rng)
            self._e_wv = [0.0, 0.0]         # lags at rest: q = r = 0 at the start
        self._next = self._grid_step(v, h_m)

    def turbulence(self, t_s: float, h_m: float, airspeed_m_s: float) -> list[float]:
        """The turbulence (along, across, down; then p, q, r in body axes, zero without the
        angular components) at ``t_s``, advancing the grid as needed."""
        v = max(airspeed_m_s, self.min_airspeed_m_s)
        if self._filters is None:
            self._start(h_m, v)
        while t_s > self._t_grid + self.grid_s:
            self._t_grid += self.grid_s
            self._prev = self._next
            self._next = self._grid_step(v, h_m)
        a = (t_s - self._t_grid) / self.grid_s
        p, n = self._prev, self._next
        return [p[i] + a * (n[i] - p[i]) for i in range(6)]

    def shear_factor(self, h_m: float) -> float:
        """The mean wind's factor at height ``h_m``: 1, or ``(h / h_ref)^alpha`` (0 at the ground)."""
        if self.shear_alpha is None:
            return 1.0
        return 0.0 if h_m <= 0.0 else (h_m / self.shear_ref_m) ** self.shear_alpha

    def update(self, t_s: float, h_m: float, airspeed_m_s: float,
               out: np.ndarray | None = None) -> tuple[float, float, float]:
        """The wind at ``t_s`` (NED, m/s), written into ``out`` too when given (the physics' wind
        slot: no array is made per call; with six entries the air's angular velocity, body FRD,
        rad/s, goes into ``out[3:6]``); ``last`` and ``last_gust_B`` hold them as well."""
        k = self.shear_factor(h_m)
        m = self._mean
        wn, we, wd = k * m[0], k * m[1], k * m[2]
        if self.turbulent:
            tu, tv, tw, gp, gq, gr = self.turbulence(t_s, h_m, airspeed_m_s)
            c, s = self._cs
            wn += c * tu - s * tv
            we += s * tu + c * tv
            wd += tw
            if self.angular:
                g = self.last_gust_B
                g[0], g[1], g[2] = gp, gq, gr
                if out is not None and len(out) >= 6:
                    out[3], out[4], out[5] = gp, gq, gr
        for g in self.gusts:
            gn, ge, gd = g.at(t_s)
            wn, we, wd = wn + gn, we + ge, wd + gd
        w = self.last
        w[0], w[1], w[2] = wn, we, wd
        if out is not None:
            out[0], out[1], out[2] = wn, we, wd
        return wn, we, wd

    @property
    def steady(self) -> bool:
        return not self.turbulent and not self.gusts and self.shear_alpha is None
