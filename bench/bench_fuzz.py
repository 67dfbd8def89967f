"""Hostile traffic into the three inputs that take datagrams from outside, 100k datagrams each
(``sitl.autopilot.fuzz``, seeded): whether anything is lost, raised or left changed, and how fast.

* **endpoint**: the built-in autopilot's MAVLink endpoint over UDP while the vehicle hovers 10 m
  up (stepped here at full speed): valid-CRC frames of every common message with random fields,
  adversarial commands and mission/parameter sequences addressed to it, corrupted and random
  datagrams; a PING after every 100 datagrams is answered before more go (so the socket never
  overflows and "lost" means lost by the endpoint).  Afterwards: the hover's drift, a
  HEARTBEAT and a parameter read, the handler errors, the RSS growth.
* **px4**: the PX4 bridge's MAVLink input, its stream ``Parser`` and the decoding and mapping of
  what it acts on (HIL_ACTUATOR_CONTROLS with random, NaN and inf controls; COMMAND_LONG), plus
  the compiled one-frame fast path; every intact valid frame must come out of the stream.
* **ardupilot**: the ArduPilot JSON link's servo packets (16 and 32 channels, random PWM, the
  wrong magic, a zero rate, cut or padded, random bytes, MAVLink frames): each valid one decodes
  to what was sent and maps within the command limits; anything else is ``BadServoPacket``.

    python bench/bench_fuzz.py [--frames 100000] [--seed 27] [--only endpoint|px4|ardupilot]
"""
from __future__ import annotations

import argparse
import math
import os
import socket
import struct
import sys
import threading
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from sitl.autopilot.endpoint import CommandServer, Endpoint, EndpointConfig, mavlink  # noqa: E402
from sitl.autopilot.fuzz import Fuzzer, hover_traffic, receive_until  # noqa: E402

def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def mavlink_traffic(fz: Fuzzer, n: int, target: tuple[int, int]) -> tuple[list[bytes], list[bytes]]:
    """About ``n`` datagrams: (the valid frames, all of them shuffled with a quarter corrupted)."""
    return hover_traffic(fz, target, n, CommandServer.KNOWN)


# --- the endpoint ----------------------------------------------------------------------------------------
def bench_endpoint(n: int, seed: int) -> list[str]:
    from sitl.autopilot.params import ParamTable, vehicle_overrides
    from sitl.autopilot.source import BuiltinAutopilot
    from vehicle_models import load_vehicle
    from vehicle_models.frames import euler_to_quat

    v = load_vehicle("tailsitter")
    x = v.initial_state((0.0, 0.0, 0.0), euler_to_quat(0.0, math.radians(90.0), 0.0), on_ground=True)
    params = ParamTable(vehicle_overrides(v, 0))
    me = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    me.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    me.bind(("127.0.0.1", 0))
    me.settimeout(0.05)
    ep = Endpoint(EndpointConfig(api_port=me.getsockname()[1], gcs_port=None, gcs_local_port=None), params)
    ap = BuiltinAutopilot(v, 1000, params, endpoint=ep, speed_factor=None, ready_after_s=0.5)
    u = [ap.reset(0, x)]
    k = [0]
    stop = threading.Event()

    def step(t_end_s: float | None = None) -> None:
        while not stop.is_set() and (t_end_s is None or k[0] * 1e-3 < t_end_s):
            v.step(x, u[0], 1e-3, 4, k[0] * 1e-3)
            k[0] += 4
            u[0] = ap.update(k[0] * 1000, x)
            if t_end_s is None:
                time.sleep(0.0002)          # ~10x real time, as the tests' ground station
    g = ap.guidance
    step(1.0)
    assert g.arm(ap.nav) is None and g.takeoff(ap.nav, 10.0) is None
    step(30.0)
    hover = (float(x[0]), float(x[1]), float(-x[2]))
    sim = threading.Thread(target=step, daemon=True)
    sim.start()
    mav = mavlink.MAVLink(None, 245, 190)
    addr = ("127.0.0.1", ep.link.port)
    valid, traffic = mavlink_traffic(Fuzzer(seed), n, (1, 1))
    rss0, rx0 = _rss_mb(), ep.link.received

    def wait_for(pred):
        try:
            return receive_until(me, mav, pred, 10.0)[0]
        except AssertionError:
            raise SystemExit("bench_fuzz: the endpoint stopped answering") from None
    t0 = time.perf_counter()
    pings = 0
    for i in range(0, len(traffic), 100):
        for d in traffic[i:i + 100]:
            me.sendto(d, addr)
        me.sendto(mavlink.MAVLink_ping_message(i, pings, 0, 0).pack(mav), addr)
        wait_for(lambda m, s=pings: m.get_type() == "PING" and m.seq == s)
        pings += 1
    wall = time.perf_counter() - t0
    parsed = ep.link.received - rx0 - pings
    me.sendto(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, 0, 0, 0, 0, 0)
              .pack(mav), addr)
    hb = wait_for(lambda m: m.get_type() == "HEARTBEAT")
    me.sendto(mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1).pack(mav), addr)
    pv = wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT")
    drift = math.hypot(x[0] - hover[0], x[1] - hover[1])
    dz = abs(-x[2] - hover[2])
    st = ep.stats()
    stop.set()
    sim.join(timeout=5.0)
    ap.close()
    me.close()
    return [f"endpoint (UDP, vehicle hovering): {len(traffic)} datagrams, {len(valid)} valid frames in them, "
            f"{wall:.1f} s ({1e6 * wall / len(traffic):.0f} us per datagram)",
            f"  frames parsed {parsed} (>= {len(valid)}: {'nothing lost' if parsed >= len(valid) else 'LOST'}), "
            f"bad {st['bad_packets']}, handler errors {st['handler_error_count']}, commands {st['commands']} "
            f"({st['unsupported']} unsupported, {st['denied']} denied), inbox full {st['inbox_full']}",
            f"  after: hover drift {drift:.2f} m, {dz:.2f} m in height, mode {g.mode}, armed {g.armed}; "
            f"HEARTBEAT {'yes' if hb else 'no'}, PARAM_VALUE {pv.param_value:g}; "
            f"peers {st['peers']}, RSS +{_rss_mb() - rss0:.1f} MB"]


# --- the PX4 bridge's input ------------------------------------------------------------------------------
def bench_px4(n: int, seed: int) -> list[str]:
    from sitl.px4 import mavlink_io as pmav
    from sitl.px4.bridge import controls_datagram_kernel, map_controls_kernel, output_map

    fz = Fuzzer(seed)
    valid, traffic = mavlink_traffic(fz, n // 2, (1, 1))
    controls = []
    for _ in range(n - len(traffic)):           # HIL_ACTUATOR_CONTROLS, the frame the bridge acts on
        c = [fz._float() if fz.rng.random() < 0.1 else fz.rng.uniform(-1.0, 1.0) for _ in range(16)]
        controls.append(fz.pack(mavlink.MAVLink_hil_actuator_controls_message(
            fz.rng.getrandbits(63), c, fz.rng.choice((0, 128, 129, 255, fz.rng.randint(0, 255))), 1)))
    valid += controls
    traffic += [fz.corrupt(d) if fz.rng.random() < 0.25 else d for d in controls]
    fz.rng.shuffle(traffic)
    intact = set(valid)
    key = {}
    for d in valid:                             # each frame as the parser gives it back, alone
        f = pmav.Parser().feed(d)
        key[d] = (f[0].msg_id, f[0].system_id, f[0].component_id, f[0].payload) if f else None
    expected = Counter(key[d] for d in traffic if d in intact)
    u_idle = np.zeros(4)
    omap = output_map(u_idle, [(0, 0, 1.0, 0.0, 0.0, 1.0), (1, 1, 1.0, 0.0, 0.0, 1.0),
                               (4, 2, 1.0, 0.0, -1.0, 1.0), (5, 3, -1.0, 0.0, -1.0, 1.0)])
    u = u_idle.copy()
    rx = np.zeros(pmav.RX_BYTES, dtype=np.uint8)        # the bridge's receive buffer, with its scratch tail
    controls_datagram_kernel(rx, 0, u, omap)          # compiled before the clock starts
    parser = pmav.Parser()
    got: Counter = Counter()
    applied = not_finite = fast = 0
    t0 = time.perf_counter()
    for d in traffic:
        rx[:len(d)] = np.frombuffer(d, dtype=np.uint8)
        status, _, _ = controls_datagram_kernel(rx, len(d), u, omap)
        if status >= 0 and not parser.buf:
            fast += 1
        for f in parser.feed(d, whole=True):        # UDP: one datagram of whole frames (TCP: a stream)
            got[(f.msg_id, f.system_id, f.component_id, f.payload)] += 1
            if f.msg_id == pmav.MSG_HIL_ACTUATOR_CONTROLS:
                _, c, mode, _ = pmav.decode_actuator_controls(f.payload)
                omap[0:16] = c
                s = map_controls_kernel(mode, u, omap)
                applied += s == 0
                not_finite += not all(math.isfinite(v) for v in c)
            elif f.msg_id == pmav.MSG_COMMAND_LONG:
                pmav.decode_command_long(f.payload)
        assert np.isfinite(u).all() and (u >= -1.0).all() and (u <= 1.0).all(), u
    wall = time.perf_counter() - t0
    missing = expected - got
    lost = sum(missing.values())
    # parsed as UDP datagrams (each alone: a broken frame cannot take the next datagram as its rest);
    # over TCP a corrupt frame whose 16-bit CRC passes by chance (about one in 65,536 of the bad-CRC
    # checks) can swallow the start of the next read
    return [f"PX4 bridge input (Parser, decode, map_controls): {len(traffic)} datagrams, "
            f"{sum(expected.values())} intact valid frames, {wall:.1f} s ({1e6 * wall / len(traffic):.1f} us each)",
            f"  frames out {parser.frames}, intact frames lost {lost} "
            f"(chance CRC passes expected {parser.bad_crc / 65536:.2f}), "
            f"garbage bytes {parser.garbage_bytes}, "
            f"bad CRC {parser.bad_crc}, unknown {parser.unknown}; controls applied {applied}, "
            f"with NaN/inf {not_finite} (ignored), the compiled one-frame path {fast}; commands always finite "
            f"and within limits"]


# --- the ArduPilot JSON link -----------------------------------------------------------------------------
def bench_ardupilot(n: int, seed: int) -> list[str]:
    from sitl.ardupilot.json_link import (BadServoPacket, PwmChannel, channel_rows, decode_servo_packet,
                                          encode_servo_packet, pwm_to_commands)

    fz = Fuzzer(seed)
    r = fz.rng
    rows = channel_rows([PwmChannel(2, 0, "motor"), PwmChannel(3, 1, "motor"), PwmChannel(0, 2), PwmChannel(1, 3)],
                        [0.0, 0.0, -1.0, -1.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0])
    mav_frames = fz.common_frames(2)
    cases = []
    for _ in range(n):
        k = r.randrange(10)
        ch = r.choice((16, 32))
        pwm = [r.choice((0, 1000, 1500, 2000, 65535)) if r.random() < 0.2 else r.randint(0, 65535) for _ in range(ch)]
        pkt = encode_servo_packet(r.randint(1, 65535), r.randint(0, 2**32 - 1), pwm)
        if k < 5:
            cases.append((pkt, pwm))
        elif k == 5:
            cases.append((pkt[:2] + struct.pack("<H", 0) + pkt[4:], None))      # frame rate 0
        elif k == 6:
            cases.append((struct.pack("<H", r.randint(0, 65535)) + pkt[2:], "magic"))
        elif k == 7:
            cases.append((fz.corrupt(pkt), "corrupt"))
        elif k == 8:
            cases.append((r.choice(mav_frames), None))
        else:
            cases.append((bytes(r.randrange(256) for _ in range(r.choice((40, 72, 71, 73, 0, 200)))), None))
    u = np.zeros(4)
    ok = refused = mismatched = 0
    t0 = time.perf_counter()
    for data, pwm in cases:
        try:
            rate, count, got = decode_servo_packet(data)
        except BadServoPacket:
            refused += 1
            mismatched += isinstance(pwm, list)
            continue
        ok += 1
        if isinstance(pwm, list) and list(got) != pwm:
            mismatched += 1
        pwm_to_commands(got, rows, u)
        assert np.isfinite(u).all() and (u >= -1.0).all() and (u <= 1.0).all(), u
    wall = time.perf_counter() - t0
    n_valid = sum(isinstance(p, list) for _, p in cases)
    return [f"ArduPilot JSON link (decode_servo_packet, pwm_to_commands): {len(cases)} datagrams, {n_valid} valid "
            f"servo packets, {wall:.2f} s ({1e6 * wall / len(cases):.1f} us each)",
            f"  decoded {ok} (valid ones decoded as sent: {n_valid - mismatched} of {n_valid}), refused "
            f"{refused} as BadServoPacket, no other exception; commands always finite and within limits"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000, help="datagrams per input")
    ap.add_argument("--seed", type=int, default=27)
    ap.add_argument("--only", choices=("endpoint", "px4", "ardupilot"))
    args = ap.parse_args(argv)
    print(f"bench_fuzz: {args.frames} datagrams per input, seed {args.seed}")
    for name, fn in (("endpoint", bench_endpoint), ("px4", bench_px4), ("ardupilot", bench_ardupilot)):
        if args.only in (None, name):
            print("\n".join(fn(args.frames, args.seed)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
