"""Lockstep bridge throughput: exchanges per second and real-time factor over TCP and UDP loopback.

The tailsitter (or the tilt-wing) at 1 kHz physics and 250 Hz exchanges, noise on, no pacing (``max_speed``),
against a peer process that answers every HIL_SENSOR at once with a precomputed
HIL_ACTUATOR_CONTROLS (hover commands, armed).  Beside it, in the same run, the raw-socket
ping-pong rate between the same two processes with frames of the same sizes: the ceiling any
lockstep exchange over that transport can reach.

    python bench/bench_bridge.py [--seconds S] [--vehicle tailsitter|tiltwing]
"""
from __future__ import annotations

import argparse
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sitl.px4 import mavlink_io as mav

PEER_IDLE_S = 3.0          # the peer process exits after this long without traffic


def _reply() -> bytes:
    """Hover commands, armed. Stamped 1 µs, which is none of the bridge's exchange times, so the
    bridge takes every reply as current (PX4 stamps the HIL_SENSOR time; parsing it here would
    only slow the peer down)."""
    controls = [0.48, 0.48] + [0.0] * 14
    return mav.Encoder(1, 1).hil_actuator_controls(1, controls, 129)


def peer_main(kind: str, mode: str, port: int) -> None:
    """The peer process: TCP client of ``port`` or UDP server (prints its port); answers every read.

    ``mode`` "ground_truth" also asks, with its first reply, for HIL_STATE_QUATERNION every 5 ms
    as PX4's SimulatorMavlink does; "lockstep" and "echo" only name the run.
    """
    reply = _reply()
    first = reply
    if mode == "ground_truth":
        first = reply + mav.Encoder(1, 1).frame(mav.MSG_COMMAND_LONG, struct.pack(
            "<7fHBBB", float(mav.MSG_HIL_STATE_QUATERNION), 5000.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL, 1, 51, 0))
    if kind == "tcp":
        deadline = time.monotonic() + 30.0
        while True:
            try:
                s = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    return
                time.sleep(0.01)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        send = s.sendall
        recv = s.recv
    else:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        print(s.getsockname()[1], flush=True)
        addr = []

        def recv(n: int) -> bytes:
            data, a = s.recvfrom(n)
            if not addr:
                addr.append(a)
            return data

        def send(data: bytes) -> None:
            s.sendto(data, addr[0])
    s.settimeout(PEER_IDLE_S)
    try:
        # one reply per read: in lockstep each read is one exchange's bundle (HIL_SENSOR first);
        # a read that merged freewheel bundles only costs the bridge nothing
        if recv(65536):
            send(first)
            while True:
                if not recv(65536):
                    break
                send(reply)
    except (TimeoutError, ConnectionResetError, BrokenPipeError):
        pass
    finally:
        s.close()


def _spawn(kind: str, mode: str, port: int = 0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--peer", kind, mode, str(port)],
                            stdout=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> None:
    try:
        proc.wait(PEER_IDLE_S + 5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def ping_pong(kind: str, n: int = 20000) -> float:
    """Round trips per second: a 74-byte HIL_SENSOR-sized frame out, the 93-byte reply back."""
    ping = mav.Encoder().hil_sensor(1, (0.0, 0.0, 9.8), (0.0,) * 3, (0.2, 0.0, 0.4), 101325.0, 0.0, 288.15, 0x1FFF)
    if kind == "tcp":
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        proc = _spawn("tcp", "echo", srv.getsockname()[1])
        conn, _ = srv.accept()
        srv.close()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        send, recv = conn.sendall, conn.recv
    else:
        proc = _spawn("udp", "echo")
        port = int(proc.stdout.readline())
        conn = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        conn.connect(("127.0.0.1", port))
        send, recv = conn.send, conn.recv
    try:
        for _ in range(500):
            send(ping)
            recv(65536)
        t0 = time.perf_counter()
        for _ in range(n):
            send(ping)
            recv(65536)
        return n / (time.perf_counter() - t0)
    finally:
        conn.close()
        _finish(proc)


def bridge(kind: str, seconds: float, mode: str = "lockstep", vehicle: str = "tailsitter") -> dict:
    from sitl.runner import run_scenario
    from sitl.scenario import parse_scenario

    if kind == "tcp":
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        proc = _spawn("tcp", mode, port)
    else:
        proc = _spawn("udp", mode)
        port = int(proc.stdout.readline())
    # the tailsitter hovering at 100 m on the peer's hover commands; the tilt-wing on the ground
    initial = ({"position_ned_m": [0.0, 0.0, -100.0], "euler_deg": [0.0, 90.0, 0.0]} if vehicle == "tailsitter"
               else {"on_ground": True, "position_ned_m": [0.0, 0.0, 0.0], "euler_deg": [0.0, 0.0, 0.0]})
    raw = {"vehicle": vehicle, "duration_s": seconds, "physics_rate_hz": 1000, "initial": initial,
           "controller": {"kind": "external", "transport": kind, "port": port, "exchange_rate_hz": 250,
                          "max_speed": True, "connect_timeout_s": 30.0}}
    try:
        with tempfile.TemporaryDirectory() as out:
            res = run_scenario(parse_scenario(raw, Path("bench_bridge.toml")), out)
    finally:
        _finish(proc)
    st = res.summary["source"]
    # over the lockstep part only: the wall time before it is the peer process starting up
    rate = (st["lockstep_exchanges"] - 1) / st["lockstep_wall_s"]
    return {"ok": res.exit_code == 0, "exchanges": st["exchanges"], "lockstep": st["lockstep_exchanges"],
            "rate": rate, "rtf": rate / 250.0, "timeouts": st["reply_timeouts"],
            "hil_state_interval_us": st["hil_state_interval_us"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per transport")
    ap.add_argument("--vehicle", choices=("tailsitter", "tiltwing"), default="tailsitter")
    args = ap.parse_args()
    from vehicle_models import load_vehicle
    load_vehicle(args.vehicle)         # JIT cache load outside the timed runs
    print(f"lockstep bridge, {args.vehicle}, 1 kHz physics, 250 Hz exchanges, noise on, max speed")
    for kind in ("tcp", "udp"):
        pp = ping_pong(kind)
        b = bridge(kind, args.seconds, vehicle=args.vehicle)
        print(f"  {kind.upper()}: {_figures(b)};  raw ping-pong {pp:8.0f} round trips/s ({1e6 / pp:5.1f} us)")
    for kind in ("tcp", "udp"):
        b = bridge(kind, args.seconds, "ground_truth", args.vehicle)
        assert b["hil_state_interval_us"] == 5000, b
        print(f"  {kind.upper()} + HIL_STATE_QUATERNION at 200 Hz, as PX4 asks: {_figures(b)}")


def _figures(b: dict) -> str:
    return (f"{b['rate']:8.0f} exchanges/s  {b['rtf']:6.1f}x real time  ({1e6 / b['rate']:5.1f} us/exchange, "
            f"{b['lockstep']}/{b['exchanges']} lockstep, {b['timeouts']} timeouts{'' if b['ok'] else ', FAILED'})")

if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--peer":
        peer_main(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    else:
        main()
