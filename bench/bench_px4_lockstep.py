"""Lockstep speed with the real PX4: vtol-sitl's bridge beside an instant stub simulator, same run.

Both legs start the same PX4 build with the vehicle's airframe at the same speed factor (the one
``vtol-sitl fly --max-speed`` uses) and step it on the ground, disarmed, for the same simulated
time; both are TCP lockstep at PX4's 4 ms exchange:

* **bridge**: ``vtol-sitl fly --duration S --max-speed`` (the vehicle's physics, sensors with
  noise, GPS, ground truth, the log); its ``lockstep_real_time_factor`` over the lockstep only;
* **stub**: a simulator that does nothing: it answers each HIL_ACTUATOR_CONTROLS at once with
  the next precomputed HIL_SENSOR (at rest, level) and a HIL_GPS every 25th exchange; what PX4
  itself costs per exchange.

The bridge's share of the wall time is ``1 - stub_wall / bridge_wall`` for the same simulated time.

    python bench/bench_px4_lockstep.py [--seconds 60] [--vehicle tailsitter|tiltwing] [--instance 5]
"""
from __future__ import annotations

import argparse
import json
import socket
import sys
import tempfile
import time
from pathlib import Path

from sitl.fly import FlyOptions, fly
from sitl.px4 import mavlink_io as mav
from sitl.px4.launcher import Px4Build, Px4Process, find_build
from vehicle_models import load_vehicle

STEP_US = 4000
SPEED = 20.0                     # what vtol-sitl fly --max-speed gives PX4 (PX4_SIM_SPEED_FACTOR)
HOME = (47.397742, 8.545594, 488.0)


def stub_leg(build: Px4Build, vehicle: str, instance: int, seconds: float, workdir: Path) -> dict:
    autostart = int(load_vehicle(vehicle).control_map.airframe.split("_", 1)[0])
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 4560 + instance))
    srv.listen(1)
    srv.settimeout(60.0)
    px4 = Px4Process(build, workdir, instance, autostart, SPEED, HOME)
    px4.start()
    enc, parser = mav.Encoder(1, 51), mav.Parser()
    fields = mav.FIELDS_ACCEL | mav.FIELDS_GYRO | mav.FIELDS_MAG | mav.FIELDS_BARO | mav.FIELDS_DIFF_PRESSURE

    def frame(k: int) -> bytes:
        t = k * STEP_US
        f = enc.hil_sensor(t, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0), (2.1e-5, 0.0, 4.3e-5), 95461.0, 0.0,
                           288.15, fields)
        if k % 25 == 1:
            f += enc.hil_gps(1_700_000_000_000_000 + t, HOME[0], HOME[1], HOME[2], 0.3, 0.4, (0.0, 0.0, 0.0), 10)
        return f

    def replied(data: bytes) -> bool:
        return any(fr.msg_id == mav.MSG_HIL_ACTUATOR_CONTROLS for fr in parser.feed(data))
    n = int(seconds * 1e6 / STEP_US)
    conn = None
    try:
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        # PX4 boots on real time, as the bridge does it: sensors every 4 ms until its first actuator
        # message, then lockstep
        k, next_t, deadline = 0, time.monotonic(), time.monotonic() + 120.0
        conn.settimeout(0.0)
        up = False
        while not up:
            k += 1
            conn.sendall(frame(k))
            next_t += STEP_US * 1e-6
            while time.monotonic() < next_t:
                try:
                    data = conn.recv(65536)
                except BlockingIOError:
                    time.sleep(0.0005)
                    continue
                if not data:
                    raise SystemExit("PX4 closed the connection while booting")
                up = up or replied(data)
            if time.monotonic() > deadline:
                raise SystemExit("PX4 sent no actuator message within 120 s")
        frames = [frame(k + j) for j in range(1, n + 1)]     # precomputed: the stub costs a send and a receive
        conn.settimeout(10.0)
        timeouts = 0
        t0 = time.monotonic()
        for f in frames:
            conn.sendall(f)
            while True:
                try:
                    data = conn.recv(65536)
                except socket.timeout:
                    timeouts += 1
                    break
                if not data:
                    raise SystemExit("PX4 closed the connection")
                if replied(data):
                    break
        wall = time.monotonic() - t0
    finally:
        px4.kill()              # the stub stops stepping, so PX4 could not shut down on its own clock
        if conn is not None:
            conn.close()
        srv.close()
    return {"exchanges": n, "wall_s": wall, "real_time_factor": seconds / wall, "reply_timeouts": timeouts}


def bridge_leg(build: Px4Build, vehicle: str, instance: int, seconds: float, out: Path) -> dict:
    opts = FlyOptions(vehicle=vehicle, autopilot="px4", px4_build=str(build.root), instance=instance,
                      max_speed=True, duration_s=seconds + 6.0, out=out, quiet=True)
    code = fly(opts)
    s = json.loads((out / "summary.json").read_text())
    src = s["source"]
    return {"exit": code, "exchanges": src["lockstep_exchanges"], "real_time_factor": s["real_time_factor"],
            "wall_s": src["lockstep_exchanges"] * STEP_US * 1e-6 / s["real_time_factor"],
            "reply_timeouts": src["reply_timeouts"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per leg")
    ap.add_argument("--vehicle", default="tailsitter", choices=("tailsitter", "tiltwing"))
    ap.add_argument("--instance", type=int, default=5)
    args = ap.parse_args(argv)
    build = find_build()
    if build is None:
        ap.error("no PX4 SITL build: set PX4_BUILD_DIR (or put one at ../shared/px4/px4_sitl_default)")
    with tempfile.TemporaryDirectory() as tmp:
        b = bridge_leg(build, args.vehicle, args.instance, args.seconds, Path(tmp) / "bridge")
        s = stub_leg(build, args.vehicle, args.instance, args.seconds, Path(tmp) / "stub")
    per_b = b["wall_s"] / b["exchanges"] * 1e6
    per_s = s["wall_s"] / s["exchanges"] * 1e6
    print(f"PX4 lockstep, {args.vehicle} airframe, TCP, PX4_SIM_SPEED_FACTOR {SPEED:g}, on the ground")
    print(f"  with vtol-sitl's bridge: {b['exchanges']} exchanges, {b['real_time_factor']:.2f}x real time, "
          f"{per_b:.0f} us per exchange, {b['reply_timeouts']} reply timeouts")
    print(f"  with an instant stub:    {s['exchanges']} exchanges, {s['real_time_factor']:.2f}x real time, "
          f"{per_s:.0f} us per exchange, {s['reply_timeouts']} reply timeouts")
    print(f"  the bridge's share of the wall time: {100.0 * (1.0 - per_s / per_b):.0f} % "
          f"({per_b - per_s:.0f} us per exchange)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
