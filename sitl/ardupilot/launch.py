"""``vtol-sitl fly --autopilot ardupilot``: the same flight as with PX4 (:mod:`sitl.fly`: the
supervisor, the ``.plan`` or MAVSDK script, the outputs and exit codes) with an ArduPlane SITL child
(:mod:`.launcher`) flying the vehicle through the JSON backend (:mod:`.json_link`) in lockstep."""
from __future__ import annotations

import sys

from vehicle_models import ConfigError

from ..fly import (OUTPUTS, Flight, FlyOptions, _finish, _say, fly_scenario, parse_fly_scenario, run_flight,
                   starter)
from ..scenario import ARDUPILOT_JSON_BASE_PORT
from .launcher import ArduPilotError, ArduPilotProcess, locate
from .params import load_for, vehicle_scripts

FRAME_RATE_HZ = 1000        # the physics' rate and ArduPilot's --rate (SIM_RATE_HZ): whole microseconds
MAX_SPEEDUP = 100.0         # "--max-speed": ArduPilot's --speedup; the bridge's Python is then the limit


def fly_ardupilot(opts: FlyOptions, kind: str) -> int:
    """One flight with ArduPlane SITL; returns the exit code (:mod:`sitl.fly`)."""
    from ..runner import build, clear_outputs

    try:
        binary = locate(opts.ardupilot)
    except ArduPilotError as e:
        raise ConfigError("vtol-sitl fly", "--ardupilot", str(e).split(": ", 1)[-1]) from None
    for name in opts.params:
        if name.startswith("SERVO") and "_" in name:
            raise ConfigError("vtol-sitl fly", "--param", f"a parameter other than the outputs' (SERVOn_*: the vehicle "
                              f"file's [ardupilot] rows and its parameter file set them together), got {name}")
    table = fly_scenario(opts, kind)
    table["physics_rate_hz"] = FRAME_RATE_HZ
    table["controller"] = {"kind": "external", "protocol": "ardupilot", "instance": opts.instance,
                           "port": ARDUPILOT_JSON_BASE_PORT + 10 * opts.instance, "max_speed": True,
                           "connect_timeout_s": 60.0, "reply_timeout_s": 2.0}
    sc = parse_fly_scenario(opts, table)
    opts.out.mkdir(parents=True, exist_ok=True)
    clear_outputs(opts.out, OUTPUTS)
    _say(opts, f"{opts.vehicle} with ArduPilot ({binary}); compiling the physics if needed")
    vehicle, x, source = build(sc)       # checks the outputs against the parameter files, binds the port
    files, params = load_for(vehicle)
    scripts = vehicle_scripts(vehicle, params)
    speed = MAX_SPEEDUP if opts.max_speed else (opts.speed_factor if opts.speed_factor is not None else 1.0)
    proc = ArduPilotProcess(binary, opts.out / "ardupilot", opts.instance, speed,
                            (sc.home_lat_deg, sc.home_lon_deg, sc.home_alt_msl_m), files, opts.params,
                            FRAME_RATE_HZ, scripts=scripts,
                            echo=(lambda line: print("  ardupilot: " + line, file=sys.stderr)) if opts.verbose else None)
    flight = Flight(opts, proc, source, opts.duration_s)
    source.peer_exit = flight.peer_exit
    _say(opts, f"simulator on UDP {source.where()} (JSON), ArduPilot --speedup {speed:g}; starting ArduPlane "
               f"in {proc.workdir}")

    res, early = run_flight(opts, flight, sc, (vehicle, x, source), starter(proc, source, ArduPilotError))
    if early is not None:
        return early
    return _finish(opts, flight, proc, res, extra={
        "ardupilot": str(binary), "ardupilot_workdir": str(proc.workdir),
        "ardupilot_log": str(proc.workdir / "ardupilot.log"), "dataflash": [str(p) for p in proc.ulogs()],
        "parameter_files": [str(f) for f in files], "lua_scripts": [str(f) for f in scripts], "statustext": proc.console.texts[-200:]})
