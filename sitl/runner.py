"""Headless runs: scenario -> vehicle, controller, clock -> ``log.csv`` and ``summary.json``.

The log and the summary are written even when the run fails; the log holds no wall-clock data,
so the same scenario and seed give a byte-identical log.
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, TextIO

import numpy as np

from vehicle_models import ConfigError, Environment, Vehicle, load_vehicle
from vehicle_models import state as S
from vehicle_models.frames import euler_to_quat, normalize_quat, quat_to_euler

from . import status
from .clock import SimClock
from .controllers import ActuatorSource, OpenLoop, SourceError, SourceFinished
from .scenario import Scenario, check_against_vehicle

if TYPE_CHECKING:
    from .disturbances.turbulence import WindField

BASE_COLUMNS = ["t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
                "qw", "qx", "qy", "qz", "roll_deg", "pitch_deg", "yaw_deg",
                "p_rad_s", "q_rad_s", "r_rad_s", "airspeed_m_s", "alpha_deg", "beta_deg",
                "cg_north_m", "cg_east_m", "cg_down_m", "charge_used_mAh", "energy_J", "power_W",
                "battery_V", "battery_A", "stall_margin_wing_deg", "stall_margin_fore_deg"]
_I_CHARGE_COL, _I_BATT_V_COL = BASE_COLUMNS.index("charge_used_mAh"), BASE_COLUMNS.index("battery_V")


@dataclass
class RunResult:
    exit_code: int
    summary: dict
    message: str


def warm_up(vehicle: Vehicle, x: np.ndarray) -> None:
    """Load (or, on a fresh machine, compile) the vehicle's jitted functions before the clock
    starts, so an autopilot in lockstep never waits tens of seconds for the first exchange and
    the wall time of a run measures the run."""
    u = np.zeros(len(vehicle.actuators))
    vehicle.step(x.copy(), u, 1e-3, 1)
    vehicle.outputs(0.0, x, u)
    quat_to_euler(x[S.QUAT])


def _physics_cached(kind: str) -> bool:
    """Whether numba's cache (:mod:`vehicle_models.jit`) holds this vehicle's compiled module."""
    from vehicle_models.jit import cache_root
    return any(cache_root().rglob(f"{kind}.*.nbi"))


def build(sc: Scenario) -> tuple[Vehicle, np.ndarray, ActuatorSource]:
    """Vehicle (with the scenario's environment), initial state and actuator source; a Ctrl-C while
    it compiles is raised when it has (:class:`sitl.status.deferred_interrupt`)."""
    with status.deferred_interrupt():
        return _build(sc)


def _build(sc: Scenario) -> tuple[Vehicle, np.ndarray, ActuatorSource]:
    from vehicle_models import vehicle_kind
    kind = vehicle_kind(sc.vehicle, sc.path)
    if not _physics_cached(kind):
        status.say(f"compiling the {kind}'s physics (once after an install or a change to it: about a minute)")
    vehicle = load_vehicle(sc.vehicle, origin=sc.path)
    check_against_vehicle(sc, vehicle.actuators)
    vehicle.set_environment(Environment(sc.gravity_m_s2, sc.air_density_kg_m3, sc.wind_ned_m_s,
                                        sc.home_alt_msl_m))
    if sc.quaternion_wxyz is not None:
        q = normalize_quat(np.array(sc.quaternion_wxyz))
    else:
        q = euler_to_quat(*(math.radians(a) for a in sc.euler_deg))
    free = [c for c in vehicle.hover_trim_commands if c not in sc.commands]
    if sc.trim == "hover" and free:
        from vehicle_models.trim import hover_trim
        u, _, res = hover_trim(vehicle, q, free, altitude_m=-sc.position_ned_m[2], fixed=sc.commands)
        # 1e-3 m/s^2: 5 cm drift over 10 s; exact zero is not always reachable (the paper's tilt
        # constant 1.5708 is not pi/2, which leaves a 4e-5 m/s^2 horizontal residue in hover)
        if res > 1e-3:
            raise ConfigError(sc.path, "controller.trim", f"an attitude the vehicle can hover at with "
                              f"{', '.join(free)} (trim residual {res:.3g} m/s^2)")
    else:
        u = vehicle.command_vector(sc.commands)
    act = vehicle.steady_actuator_states(u)
    for name, cmd in sc.initial_actuators.items():
        i = vehicle.actuator_names.index(name)
        act[i] = vehicle.steady_actuator_states(vehicle.command_vector({name: cmd}))[i]
    x = vehicle.initial_state(sc.position_ned_m, q, sc.velocity_ned_m_s, sc.rates_frd_rad_s,
                              act, on_ground=sc.on_ground)
    warm_up(vehicle, x)     # before any socket is opened
    status.done()
    if sc.controller_kind == "external" and sc.external.protocol == "ardupilot":
        return vehicle, x, ardupilot_source(vehicle, sc)
    if sc.controller_kind == "external":
        from .px4.bridge import Px4LockstepSource
        return vehicle, x, Px4LockstepSource(vehicle, sc, np.random.default_rng(sc.seed))
    if sc.controller_kind == "builtin":
        from .control.builtin import make_builtin, trim_initial_state
        from .control.setpoints import Schedule
        b = sc.builtin
        try:
            ctrl = make_builtin(vehicle, b.speed_m_s, b.altitude_m, b.heading_deg, sc.physics_rate_hz,
                                b.control_rate_hz)
            status.done()
        except ValueError as e:
            raise ConfigError(sc.path, "controller.kind", f"a controller for this vehicle ({e})") from None
        v_top = ctrl.max_speed_m_s
        asked = max(Schedule(b.speed_m_s).v)
        if asked > v_top + 1e-9:
            # a speed past the trim corridor would be flown at its end, silently: refuse it
            raise ConfigError(sc.path, "controller.speed_m_s", f"speeds the {vehicle.name}'s trim corridor "
                              f"holds, 0..{v_top:g} m/s, got {asked:g}")
        if b.from_trim:
            x = trim_initial_state(vehicle, ctrl, Schedule(b.speed_m_s).value(0.0),
                                   Schedule(b.altitude_m).value(0.0), Schedule(b.heading_deg).value(0.0))
            x[0:2] = sc.position_ned_m[0:2]
        return vehicle, x, ctrl
    return vehicle, x, OpenLoop(u)


class CsvLog:
    """The run log: fixed columns, ``%.10g`` numbers, flushed on close."""

    def __init__(self, path: Path, columns: list[str]):
        self.columns = columns
        self.f: TextIO = open(path, "w", buffering=1 << 16, newline="\n")
        self.f.write(",".join(columns) + "\n")
        self.fmt = ",".join(["%.10g"] * len(columns)) + "\n"
        self.rows = 0
        self.last: list[float] | None = None

    def write(self, row: list[float]) -> None:
        # one %-format for the whole row: same text as f"{v:.10g}" per value, a third of the time
        self.f.write(self.fmt % tuple(row))
        self.rows += 1
        self.last = row

    def close(self) -> None:
        self.f.flush()
        self.f.close()


def log_row(vehicle: Vehicle, t_s: float, x: np.ndarray, u: np.ndarray) -> list[float]:
    # plain floats: formatting numpy scalars costs twice as much (same text)
    out = vehicle.outputs(t_s, x, u).tolist()
    roll, pitch, yaw = quat_to_euler(x[S.QUAT])
    xs = x.tolist()
    return ([t_s, *xs[0:10], math.degrees(roll), math.degrees(pitch), math.degrees(yaw), *xs[10:13],
             out[S.OUT_AIRSPEED], math.degrees(out[S.OUT_ALPHA]), math.degrees(out[S.OUT_BETA]),
             *out[S.OUT_CG_N:S.OUT_CG_N + 3], xs[S.I_CHARGE], xs[S.I_ENERGY], out[S.OUT_POWER],
             out[S.OUT_BATT_V], out[S.OUT_BATT_A],
             math.degrees(out[S.OUT_STALL_MARGIN]), math.degrees(out[S.OUT_STALL_MARGIN + 1])]
            + xs[S.I_ACT0:] + u.tolist())


class BatteryWatch:
    """The pack over a run, from the log rows: lowest terminal voltage, and when the charge used
    first reached the rated capacity (``warn`` is told once, when it happens)."""

    def __init__(self, vehicle: Vehicle, warn: Callable[[str], None] | None) -> None:
        self.capacity_mAh = float(vehicle.capacity_mAh)
        self.nominal_V = float(vehicle.nominal_voltage_V)
        self.warn = warn
        self.min_V = math.inf
        self.empty_at_s: float | None = None

    def update(self, row: list[float]) -> None:
        v = row[_I_BATT_V_COL]
        if v < self.min_V:
            self.min_V = v
        if self.empty_at_s is None and row[_I_CHARGE_COL] >= self.capacity_mAh:
            self.empty_at_s = row[0]
            if self.warn is not None:
                self.warn(f"battery empty at t = {row[0]:.1f} s ({self.capacity_mAh:.0f} mAh used): "
                          "its voltage collapses and the motors lose their thrust")

    def summary(self, final: dict) -> dict:
        used = final.get("charge_used_mAh")
        return {"capacity_mAh": self.capacity_mAh, "nominal_voltage_V": self.nominal_V,
                "charge_used_mAh": used,
                "remaining_pct": None if used is None else 100.0 * max(0.0, 1.0 - used / self.capacity_mAh),
                "energy_Wh": None if final.get("energy_J") is None else final["energy_J"] / 3600.0,
                "min_voltage_V": self.min_V if math.isfinite(self.min_V) else None,
                "final_voltage_V": final.get("battery_V"),
                "empty": self.empty_at_s is not None, "empty_at_s": self.empty_at_s}


def _first_bad_step(vehicle: Vehicle, x_good: np.ndarray, u: np.ndarray, dt: float, n: int,
                    t0: float) -> tuple[int, list[str]]:
    """Re-run a chunk step by step from its last finite state: (steps until bad, bad names)."""
    x = x_good.copy()
    names = vehicle.state_names()
    for k in range(1, n + 1):
        vehicle.step(x, u, dt, 1, t0 + (k - 1) * dt)
        bad = ~np.isfinite(x)
        if bad.any():
            return k, [f"{names[i]} = {x[i]}" for i in np.flatnonzero(bad)]
    return n, []


class Progress:
    """A one-line progress display on an interactive terminal (none in CI logs)."""

    def __init__(self, enabled: bool, total_s: float, stream: TextIO = sys.stderr):
        self.enabled, self.total, self.stream = enabled, total_s, stream
        self.t_wall0 = self.last = time.perf_counter()

    def update(self, t_s: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.25:
            return
        self.last = now
        rtf = t_s / max(now - self.t_wall0, 1e-9)
        self.stream.write(f"\r  t = {t_s:8.2f} / {self.total:.2f} s   {rtf:7.1f}x real time ")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\r" + " " * 60 + "\r")
            self.stream.flush()


def _builtin_summary(sc: Scenario, summary: dict, x0_ne: tuple[float, float], final: dict) -> dict:
    """The built-in controller's figures and the scenario's criteria: ``ok`` means the run
    completed and every criterion in ``[criteria]`` holds."""
    st = summary["source"]
    out = {k: st.get(k) for k in ("transition_time_s", "max_altitude_error_m", "max_sideslip_deg",
                                  "altitude_lost_m")}
    out["horizontal_distance_m"] = st.get("horizontal_distance_m")
    if out["horizontal_distance_m"] is None and final:
        out["horizontal_distance_m"] = math.hypot(final["north_m"] - x0_ne[0], final["east_m"] - x0_ne[1])
    out["transition_energy_mAh"] = st.get("energy_mAh")
    c = sc.criteria
    failed = []
    if summary["battery"]["empty"]:
        failed.append(f"battery empty at t = {summary['battery']['empty_at_s']:.1f} s")
    limits = (("max_altitude_error_m", c.max_altitude_error_m), ("altitude_lost_m", c.max_altitude_lost_m),
              ("max_sideslip_deg", c.max_sideslip_deg))
    for key, lim in limits:
        if lim is not None and (out[key] is None or out[key] > lim):
            failed.append(f"{key} = {out[key]} > {lim}")
    if c.require_transition and out["transition_time_s"] is None:
        failed.append("transition not completed")
    if c.paper_tolerance is not None:
        comparison = {}
        for ours, paper in (("transition_time_s", "paper_transition_time_s"),
                            ("horizontal_distance_m", "paper_horizontal_distance_m"),
                            ("transition_energy_mAh", "paper_energy_mAh")):
            ref = st.get(paper)
            val = out[ours]
            rel = None if (ref is None or val is None) else (val - ref) / ref
            comparison[ours] = {"ours": val, "paper": ref, "relative_difference": rel}
            if rel is None or abs(rel) > c.paper_tolerance:
                failed.append(f"{ours} {val} not within {c.paper_tolerance:.0%} of the paper's {ref}")
        out["paper_comparison"] = comparison
    out["criteria_failed"] = failed
    out["limits"] = {key: lim for key, lim in limits}
    out["ok"] = summary["ok"] and not failed
    return out


def _write_corridor(vehicle: Vehicle, source, out: Path) -> None:
    """``corridor.csv`` for ``vtol-sitl plot``: the controller's trim corridor against speed."""
    from .control.builtin import corridor_table
    columns, rows = corridor_table(vehicle, source)
    with open(out / "corridor.csv", "w", newline="\n") as f:
        f.write(",".join(columns) + "\n")
        f.writelines(",".join(f"{v:.10g}" for v in r) + "\n" for r in rows)


ERROR_LOG = "error.log"
RUN_OUTPUTS = ("log.csv", "summary.json", "corridor.csv", ERROR_LOG)


def ardupilot_source(vehicle: Vehicle, sc: Scenario):
    """The JSON-backend bridge for ``[controller] protocol = "ardupilot"``: the vehicle's servo
    outputs checked against its ArduPilot parameter files, a frame per physics step (or per
    ``exchange_rate_hz``)."""
    from .ardupilot.json_link import JsonBridge
    from .ardupilot.params import load_for, pwm_channels
    cfg = sc.external
    _, params = load_for(vehicle)
    amap = vehicle.ardupilot_map
    return JsonBridge(vehicle, pwm_channels(vehicle, params), sc.physics_rate_hz,
                      sc.physics_rate_hz // cfg.exchange_rate_hz, host=cfg.host, port=cfg.port, instance=cfg.instance,
                      speed_factor=None if cfg.max_speed else cfg.speed_factor,
                      connect_timeout_s=cfg.connect_timeout_s, reply_timeout_s=cfg.reply_timeout_s,
                      max_timeouts=cfg.max_timeouts, board_q_BA=amap.board_q_BA)


def disturbances(sc: Scenario, wingspan_m: float | None = None) -> WindField | None:
    """The scenario's turbulence, gusts and shear as a :class:`sitl.disturbances.turbulence.WindField`
    (None: a steady wind), seeded from the run's seed (its own stream: the sensors' noise is not
    shifted by it).  The controllers know the mean wind only (``Vehicle.mean_wind_N``: a
    controller that knew each gust would not be tested by it).  ``wingspan_m``: the vehicle's,
    for the angular components (None: linear only)."""
    d = sc.disturbances
    if not d.any:
        return None
    from .disturbances.turbulence import Gust, WindField
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(7,)))
    wf = WindField(mean_ned_m_s=sc.wind_ned_m_s, sigma_m_s=d.sigma_m_s, scale_m=d.scale_m, intensity=d.intensity,
                   w20_m_s=d.w20_m_s, min_airspeed_m_s=d.min_airspeed_m_s, shear_alpha=d.shear_alpha,
                   shear_ref_m=d.shear_ref_m, gusts=[Gust(*g) for g in d.gusts], rng=rng,
                   wingspan_m=wingspan_m if d.angular else None)
    return wf


def _disturbance_summary(sc: Scenario, wind) -> dict | None:
    if wind is None:
        return None
    d = sc.disturbances
    out: dict = {"gusts": len(d.gusts), "shear_alpha": d.shear_alpha}
    if wind.turbulent:
        sig, lm = wind.parameters(-sc.position_ned_m[2])
        out.update({"intensity": d.intensity, "sigma_m_s_at_start": [round(v, 4) for v in sig],
                    "scale_m_at_start": [round(v, 2) for v in lm], "min_airspeed_m_s": d.min_airspeed_m_s})
    return out


def internal_error(out: Path, where: str, e: BaseException) -> str:
    """The one-line message of an internal error at ``where``; its traceback goes to
    ``out/error.log`` (appended: a later error in the same run keeps the first)."""
    import traceback
    path = out / ERROR_LOG
    try:
        with path.open("a") as f:
            f.write(f"{where}:\n{''.join(traceback.format_exception(type(e), e, e.__traceback__))}\n")
        kept = f"; traceback in {path}"
    except OSError:
        kept = ""
    return f"internal error at {where}: {type(e).__name__}: {e}{kept}"


def clear_outputs(out: Path, extra: tuple[str, ...] = ()) -> None:
    """A run owns its directory: what an earlier run (or its plots) wrote there goes first, so
    nothing stale sits beside this run's files (other files are left alone)."""
    from .plot import PLOTS
    for name in RUN_OUTPUTS + PLOTS + extra:
        (out / name).unlink(missing_ok=True)


LOG_WARN_MB = 500.0


def run_scenario(sc: Scenario, out_dir: str | Path, progress: bool = False,
                 stop: Callable[[float], str | None] | None = None,
                 built: tuple[Vehicle, np.ndarray, ActuatorSource] | None = None,
                 warn: Callable[[str], None] | None = None) -> RunResult:
    """Run ``sc`` headless; write ``out_dir/log.csv`` and ``out_dir/summary.json``.

    ``stop(t_s)``, called at every log row, may end the run early as a completed one by returning
    the reason (or fail it by raising :class:`SourceError`); ``built`` is what :func:`build` made
    (for a caller that needs the source before the run starts); ``warn(message)`` is told when
    the log would exceed :data:`LOG_WARN_MB` and when the battery empties.

    Raises :class:`vehicle_models.ConfigError` before anything runs if the scenario does not fit
    its vehicle; any failure after that is reported in the result (exit code 1).
    """
    vehicle, x, source = built if built is not None else build(sc)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clear_outputs(out)
    clock = SimClock(sc.physics_rate_hz)
    dt = clock.dt_s
    n_total = round(sc.duration_s * sc.physics_rate_hz)
    per_log = sc.physics_rate_hz // sc.log_rate_hz
    chunk = per_log if source.period_steps is None else math.gcd(per_log, source.period_steps)
    extra = list(getattr(source, "log_columns", []))
    wind = disturbances(sc, getattr(vehicle, "wingspan_m", None))
    if wind is not None:            # the air changes at least every turbulence grid step
        chunk = math.gcd(chunk, max(1, round(wind.grid_s * sc.physics_rate_hz)))
    faults = None
    if sc.faults or getattr(source, "accepts_faults", False):
        from .disturbances.faults import FaultSchedule
        faults = FaultSchedule(sc.faults, vehicle)
        source.fault_schedule = faults          # a ground station's INJECT_FAILURE reaches the physics
    columns = (BASE_COLUMNS + [a.column for a in vehicle.actuators] + vehicle.rate_columns() + vehicle.foot_columns()
               + [f"cmd_{a.name}" for a in vehicle.actuators] + extra
               + (["wind_n_m_s", "wind_e_m_s", "wind_d_m_s"] if wind is not None else [])
               + (["gust_p_rad_s", "gust_q_rad_s", "gust_r_rad_s"] if wind is not None and wind.angular else []))
    if wind is None:
        row = (lambda t_s, x, u: log_row(vehicle, t_s, x, u) + source.log_values()) if extra else \
            (lambda t_s, x, u: log_row(vehicle, t_s, x, u))
    else:
        def row(t_s, x, u):
            return (log_row(vehicle, t_s, x, u) + (source.log_values() if extra else []) + wind.last.tolist()
                    + (wind.last_gust_B.tolist() if wind.angular else []))
        # the physics' air slot: wind NED (ENV_WIND), then the air's angular velocity (ENV_GUST_W)
        env_wind = vehicle.params[0][S.ENV_WIND:S.ENV_GUST_W + 3]
    open_ended = sc.controller_kind == "external" or getattr(source, "open_ended", False)
    if warn is not None and not open_ended:         # an autopilot's run is as long as it flies
        rows = sc.duration_s * sc.log_rate_hz
        mb = rows * 11.0 * len(columns) / 1e6        # about 11 bytes a number with its comma
        if mb > LOG_WARN_MB:
            rate = 60.0 * sc.log_rate_hz * 11.0 * len(columns) / 1e6
            warn(f"the log will grow to {mb / 1e3:.1f} GB ({rate:.1f} MB per simulated minute at log_rate_hz "
                 f"{sc.log_rate_hz}): lower log_rate_hz or duration_s if that is more than you need")
    checks = None
    if sc.checks:
        import copy

        from .ci.checks import CheckMonitor
        checks = CheckMonitor(copy.deepcopy(list(sc.checks)), columns, sc.path)
    log = CsvLog(out / "log.csv", columns)
    pack = BatteryWatch(vehicle, warn)
    log_write = log.write

    def write(r: list[float]) -> None:
        log_write(r)
        pack.update(r)
        if checks is not None:
            checks.update(r)
    bar = Progress(progress, sc.duration_s)
    t_wall0 = time.perf_counter()
    exit_code, message = 0, "completed"
    alt = [-x[2], -x[2]]
    x0_ne = (float(x[0]), float(x[1]))
    try:
        u = source.reset(0, x)
        write(row(0.0, x, u))
        # the compiled stepper itself, not the Python method around it (1.6 µs a call)
        step, params = type(vehicle).step_n_impl, vehicle.params
        period = source.period_steps
        xs_prev = x.tolist()        # the last finite state, as a list: cheaper than an array copy
        while clock.step_index < n_total:
            n = min(chunk, n_total - clock.step_index)
            if wind is not None:            # the air over this chunk, at its middle
                wl = wind.last
                wind.update(clock.t_s + 0.5 * n * dt, float(-x[2]),
                            math.sqrt((x[3] - wl[0]) ** 2 + (x[4] - wl[1]) ** 2 + (x[5] - wl[2]) ** 2), env_wind)
            step(x, u if faults is None else faults.apply(clock.t_s, u), params, dt, n, clock.t_s)
            xs = x.tolist()
            # NaN and inf propagate into the sum (a sum overflowing from finite states only costs
            # the full check); a third of the time of numpy's reductions on a short vector
            if not math.isfinite(sum(xs)) and not np.isfinite(x).all():
                x_prev = np.array(xs_prev)
                k, bad = _first_bad_step(vehicle, x_prev, u, dt, n, clock.t_s)
                clock.advance(k)
                exit_code = 1
                message = (f"state became non-finite at t = {clock.t_s:.6f} s (step {clock.step_index}): "
                           + ", ".join(bad))
                write(row(clock.t_s, x_prev, u))
                break
            xs_prev = xs
            clock.advance(n)
            k = clock.step_index
            h = -xs[2]
            if h < alt[0]:
                alt[0] = h
            elif h > alt[1]:
                alt[1] = h
            if k % per_log == 0 or k == n_total:
                write(row(clock.t_s, x, u))
                bar.update(clock.t_s)
                if stop is not None:
                    reason = stop(clock.t_s)
                    if reason is not None:
                        message = reason
                        break
            if period is not None and k % period == 0:
                u = source.update(clock.t_us, x)
        finish = getattr(source, "finish", None)
        if exit_code == 0 and finish is not None:
            finish(clock.t_us)
    except SourceError as e:
        exit_code, message = 1, f"t = {clock.t_s:.6f} s (step {clock.step_index}): {e}"
    except SourceFinished as e:
        message = str(e)
    except KeyboardInterrupt:
        exit_code, message = 130, f"interrupted at t = {clock.t_s:.3f} s"
    except Exception as e:      # an internal error (a bug, not the flight): a failure, named, never a success
        exit_code, message = 1, internal_error(out, f"t = {clock.t_s:.6f} s (step {clock.step_index})", e)
    finally:
        for close in (source.close, log.close, bar.done):
            try:
                close()
            except Exception as e:          # closing after a failure must not hide it (nor turn it into success)
                if exit_code == 0:
                    exit_code, message = 1, internal_error(out, "closing the run", e)
        wall = time.perf_counter() - t_wall0
        final = dict(zip(columns, log.last)) if log.last else {}
        try:
            stats = source.stats()
        except Exception as e:
            stats = {"error": f"{type(e).__name__}: {e}"}
        overall = clock.t_s / wall if wall > 0 else None
        # an autopilot in lockstep: the speed of lockstep itself, its waits reported beside it
        rtf = stats.get("lockstep_real_time_factor", overall) if "lockstep_wall_s" in stats else overall
        summary = {
            "ok": exit_code == 0,
            "exit_code": exit_code,
            "message": message,
            "scenario": sc.path,
            "vehicle": vehicle.name,
            "seed": sc.seed,
            "physics_rate_hz": sc.physics_rate_hz,
            "duration_s": sc.duration_s,
            "simulated_s": clock.t_s,
            "steps": clock.step_index,
            "log_rows": log.rows,
            "battery": pack.summary(final),
            "min_altitude_m": alt[0],
            "max_altitude_m": alt[1],
            "wall_time_s": wall,
            "real_time_factor": rtf,
            "overall_real_time_factor": overall,
            "final": final,
            "actuator_units": {a.name: a.unit for a in vehicle.actuators},
            "disturbances": _disturbance_summary(sc, wind),
            "faults": sorted((faults.applied if faults is not None else [])
                             + getattr(getattr(source, "sensor_faults", None), "applied", []), key=lambda f: f["t_s"]),
            "source": stats,
        }
        if checks is not None:
            summary["checks"] = checks.results()
            missed = [f"{c['name']} ({c['value']}, limit {c['limit']})" for c in summary["checks"] if not c["ok"]]
            if missed and exit_code == 0:
                exit_code, message = 1, "checks not met: " + "; ".join(missed)
                summary.update({"ok": False, "exit_code": exit_code, "message": message})
        if sc.controller_kind == "builtin":
            try:
                summary.update(_builtin_summary(sc, summary, x0_ne, final))
                _write_corridor(vehicle, source, out)
            except Exception as e:      # the figures of a failed run may not exist: the first error stands
                if exit_code == 0:
                    exit_code, message = 1, internal_error(out, "the run's figures", e)
                summary.update({"ok": False, "exit_code": exit_code, "message": message})
            if not summary["ok"] and exit_code == 0:
                exit_code, message = 1, "criteria not met: " + "; ".join(summary["criteria_failed"])
                summary["exit_code"], summary["message"] = exit_code, message
        (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
    return RunResult(exit_code, summary, message)
