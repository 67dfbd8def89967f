"""``vtol-sitl fly --autopilot builtin``: the same flight as with PX4 (:mod:`sitl.fly`: the supervisor,
the ``.plan`` or MAVSDK script, the outputs and exit codes), with the built-in autopilot stepping in
this process instead of a PX4 child: no lockstep partner, real time by default (``--speed-factor``,
``--max-speed``), the MAVLink endpoint of :mod:`.endpoint` on 14540+N and 14550.
"""
from __future__ import annotations

import sys
import threading
from pathlib import Path

from vehicle_models import ConfigError

from ..fly import OUTPUTS, Flight, FlyOptions, _finish, _say, fly_scenario, parse_fly_scenario, run_flight
from .endpoint import Endpoint, EndpointConfig, parse_mavlink_url
from .params import ParamTable, vehicle_overrides
from .source import BuiltinAutopilot


class _Console:
    def __init__(self):
        self.ready = threading.Event()
        self.unknown_params: list[str] = []


class BuiltinProcess:
    """What :class:`sitl.fly.Flight` asks of an autopilot process, for one that runs in-process."""

    def __init__(self, workdir: Path):
        self.console = _Console()
        self.running = True
        self.exit_code = None
        self.workdir = workdir

    def describe_exit(self) -> str:
        return "the built-in autopilot stopped"

    def not_ready_reason(self) -> str:
        return "the simulation did not reach the autopilot's ready time"

    def request_shutdown(self) -> None:
        pass

    def kill(self, grace_s: float = 0.0) -> None:
        self.running = False

    def ulogs(self) -> list:
        return []


def _params(opts: FlyOptions, vehicle) -> ParamTable:
    params = ParamTable(vehicle_overrides(vehicle, opts.instance))
    for name, value in opts.params.items():
        if params.get(name) is None:
            raise ConfigError("vtol-sitl fly", "--param", f"a parameter of the built-in autopilot "
                              f"({', '.join(params.names)}): it has no {name}")
        why = params.set(name, float(value))
        if why is not None:
            raise ConfigError("vtol-sitl fly", "--param", why)
        params.user_set.add(name)
    return params


def fly_builtin(opts: FlyOptions, kind: str) -> int:
    """One flight with the built-in autopilot; returns the exit code (:mod:`sitl.fly`)."""
    from ..runner import build, clear_outputs

    table = fly_scenario(opts, kind)
    table["controller"] = {"kind": "open_loop"}       # the source is replaced below
    table["duration_s"] = (opts.duration_s if opts.duration_s is not None else 86400.0) + 5.0
    sc = parse_fly_scenario(opts, table)
    opts.out.mkdir(parents=True, exist_ok=True)
    clear_outputs(opts.out, OUTPUTS)
    _say(opts, f"{opts.vehicle} with the built-in autopilot; compiling the physics and gain tables if needed")
    vehicle, x, placeholder = build(sc)
    placeholder.close()
    params = _params(opts, vehicle)
    extra = [parse_mavlink_url(u) for u in opts.mavlink]
    key = bytes.fromhex(opts.mavlink_key) if opts.mavlink_key else None
    endpoint = Endpoint(EndpointConfig(instance=opts.instance, home=(sc.home_lat_deg, sc.home_lon_deg,
                                                                     sc.home_alt_msl_m), extra=extra,
                                       signing_key=key), params)
    speed = None if opts.max_speed else (opts.speed_factor if opts.speed_factor is not None else 1.0)
    proc = BuiltinProcess(opts.out)
    source = BuiltinAutopilot(vehicle, sc.physics_rate_hz, params, endpoint=endpoint, speed_factor=speed)
    source.on_ready = proc.console.ready.set
    flight = Flight(opts, proc, source, opts.duration_s)
    pace = "max speed" if speed is None else f"speed factor {speed:g}"
    _say(opts, f"built-in autopilot, system {opts.instance + 1}, {pace}")
    res, _ = run_flight(opts, flight, sc, (vehicle, x, source))
    stats = source.stats()
    return _finish(opts, flight, proc, res, extra={"mavlink": stats.get("mavlink"), "final_mode": stats.get("mode"),
                                                    "events": stats.get("events")})


if __name__ == "__main__":          # pragma: no cover
    sys.exit("use: vtol-sitl fly --autopilot builtin")
