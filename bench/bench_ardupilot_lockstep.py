"""Lockstep speed with the real ArduPlane: vtol-sitl's JSON bridge beside an instant stub physics,
same run, same ArduPilot settings (``--speedup 100 --rate 1000``, the vehicle's parameter files).

* **bridge**: ``vtol-sitl fly --duration S --max-speed`` (the vehicle's physics, its outputs
  mapped, the log), on the ground, disarmed; its ``lockstep_real_time_factor``;
* **stub**: ArduPlane against a responder that does nothing but answer each servo packet at once
  with a precomputed reply (at rest, level, specific force [0, 0, -g]): what ArduPilot itself
  costs per frame.

The bridge's share of the wall time is ``1 - stub_wall / bridge_wall`` for the same simulated time.

    python bench/bench_ardupilot_lockstep.py [--seconds 40] [--vehicle tailsitter|tiltwing] [--instance 6]
"""
from __future__ import annotations

import argparse
import json
import socket
import sys
import tempfile
import time
from pathlib import Path

from sitl.ardupilot.json_link import JSON_BASE_PORT, decode_servo_packet
from sitl.ardupilot.launch import FRAME_RATE_HZ, MAX_SPEEDUP
from sitl.ardupilot.launcher import ArduPilotProcess, find_arduplane
from sitl.ardupilot.params import vehicle_parm_files
from sitl.fly import FlyOptions, fly
from vehicle_models import load_vehicle


def stub(binary: Path, vehicle: str, seconds: float, instance: int) -> tuple[float, int]:
    """(wall s, frames) for ``seconds`` of ArduPilot time against the instant responder."""
    work = Path(tempfile.mkdtemp(prefix="ap-stub-"))
    proc = ArduPilotProcess(binary, work, instance, MAX_SPEEDUP, (47.397742, 8.545594, 488.0),
                            vehicle_parm_files(load_vehicle(vehicle)), {}, FRAME_RATE_HZ)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", JSON_BASE_PORT + 10 * instance))
    sock.settimeout(30.0)
    n_frames = round(seconds * FRAME_RATE_HZ)
    replies = [(f'\n{{"timestamp":{k / FRAME_RATE_HZ:.6f},"imu":{{"gyro":[0,0,0],"accel_body":[0,0,-9.80665]}},'
                f'"position":[0,0,0],"velocity":[0,0,0],"quaternion":[1,0,0,0],"airspeed":0}}\n').encode()
               for k in range(n_frames + 1)]
    try:
        proc.start()
        last, k, t0 = None, 0, None
        while k < n_frames:
            data, addr = sock.recvfrom(2048)
            try:
                _, count, _ = decode_servo_packet(data)
            except ValueError:
                continue
            if count != last:
                last = count
                k += 1
                if t0 is None:
                    t0 = time.perf_counter()
            sock.sendto(replies[k], addr)
        return time.perf_counter() - t0, k
    finally:
        proc.kill()
        sock.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--vehicle", default="tailsitter")
    ap.add_argument("--instance", type=int, default=6)
    args = ap.parse_args()
    binary = find_arduplane()
    if binary is None:
        print("no ArduPlane SITL binary ($ARDUPILOT_ARDUPLANE or ../shared/ardupilot/arduplane)", file=sys.stderr)
        return 2
    out = Path(tempfile.mkdtemp(prefix="ap-bridge-"))
    opts = FlyOptions(vehicle=args.vehicle, autopilot="ardupilot", ardupilot=str(binary), instance=args.instance,
                      max_speed=True, duration_s=args.seconds, out=out, quiet=True, ready_timeout_s=300.0)
    fly(opts)
    s = json.loads((out / "summary.json").read_text())["source"]
    bridge_wall, bridge_sim = s["lockstep_wall_s"], s["lockstep_simulated_s"]
    stub_wall, frames = stub(binary, args.vehicle, bridge_sim, args.instance)
    print(f"ArduPlane {binary}, {args.vehicle}, --speedup {MAX_SPEEDUP:g}, {FRAME_RATE_HZ} Hz frames")
    print(f"bridge: {bridge_sim:6.1f} s simulated in {bridge_wall:6.2f} s wall: {bridge_sim / bridge_wall:5.1f}x real time, "
          f"{bridge_sim * FRAME_RATE_HZ / bridge_wall:7.0f} frames/s")
    print(f"stub  : {frames / FRAME_RATE_HZ:6.1f} s simulated in {stub_wall:6.2f} s wall: "
          f"{frames / FRAME_RATE_HZ / stub_wall:5.1f}x real time, {frames / stub_wall:7.0f} frames/s")
    print(f"the bridge's share of the wall time: {100.0 * (1.0 - stub_wall / bridge_wall * bridge_sim / (frames / FRAME_RATE_HZ)):.0f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
