"""The PX4 lockstep bridge against a peer that behaves like PX4's ``simulator_mavlink``.

The peer (pymavlink, this process) is a TCP client or a bound UDP socket on loopback; the bridge
runs ``run_scenario`` in a thread.  Every loop is bounded in count and wall time, every socket
is closed, and each bridge thread is joined.
"""
from __future__ import annotations

import json
import math
import select
import socket
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

from sitl.px4 import mavlink_io as mav
from sitl.cli import main
from sitl.runner import run_scenario
from sitl.scenario import (
    PX4_DEFAULT_HOME_LAT_DEG,
    PX4_DEFAULT_HOME_LON_DEG,
    parse_scenario,
)
from sitl.sensors import wmm_field_ned_T

ALL_SENSORS = ("imu", "mag", "baro", "airspeed", "gps")
DEADLINE_S = 20.0          # no single test waits longer than this for anything


@pytest.fixture(scope="module", autouse=True)
def compiled_physics():
    """Compile (or load) the tailsitter's jitted physics and the bridge's kernels before any test
    starts a clock: on a fresh machine the first compile takes longer than the peers' deadlines."""
    from sitl.px4.bridge import warm_up_kernels
    from sitl.runner import warm_up
    from vehicle_models.tailsitter import Tailsitter
    v = Tailsitter()
    warm_up(v, v.initial_state((0.0, 0.0, -10.0)))
    warm_up_kernels(v)


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Peer:
    """A PX4 stand-in: pymavlink codec over a TCP client socket or a bound UDP socket."""

    def __init__(self, sock: socket.socket, udp: bool):
        self.sock, self.udp = sock, udp
        self.remote = None
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.closed = False

    @classmethod
    def tcp(cls, port: int, timeout_s: float = DEADLINE_S) -> Peer:
        deadline = time.monotonic() + timeout_s
        while True:          # PX4 retries connect() until the simulator listens
            try:
                s = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return cls(s, udp=False)

    @classmethod
    def udp_bound(cls) -> Peer:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        return cls(s, udp=True)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def send_raw(self, data: bytes) -> None:
        if self.udp:
            self.sock.sendto(data, self.remote)
        else:
            self.sock.sendall(data)

    def send(self, msg) -> None:
        self.send_raw(msg.pack(self.mav))

    def hello(self) -> None:
        """What PX4 sends on connect: a HEARTBEAT and SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION)."""
        self.send(self.mav.heartbeat_encode(2, 12, 0, 0, 0))
        self.send(self.mav.command_long_encode(0, 0, 511, 0, 115, 5000, 0, 0, 0, 0, 0))   # as PX4: 200 Hz

    def controls(self, time_usec: int, controls, armed: bool = True, with_heartbeat: bool = False,
                 flags: int = 1) -> None:
        """HIL_ACTUATOR_CONTROLS (``flags`` 1: lockstep, as PX4 built with it); ``with_heartbeat``:
        behind a HEARTBEAT in the same write, so the bridge reads two frames at once (its general
        parser, not the one-frame fast path)."""
        msg = self.mav.hil_actuator_controls_encode(time_usec, list(controls), 1 | (128 if armed else 0), flags)
        hb = self.mav.heartbeat_encode(2, 12, 0, 0, 0).pack(self.mav) if with_heartbeat else b""
        self.send_raw(hb + msg.pack(self.mav))

    def recv(self, timeout_s: float) -> list | None:
        """Messages from one read (None: the bridge closed the link)."""
        self.sock.settimeout(timeout_s)
        try:
            if self.udp:
                data, addr = self.sock.recvfrom(65536)
                first = self.remote is None
                self.remote = addr
                if first:
                    return []  # PX4 discards the first datagram: it only learns the address
            else:
                data = self.sock.recv(65536)
        except (TimeoutError, ConnectionResetError):
            return []
        if not data:
            self.closed = True
            return None
        return self.mav.parse_buffer(data) or []

    def messages(self, timeout_s: float = DEADLINE_S, alive=lambda: True):
        """Yield messages until the link closes, ``alive()`` turns False or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and alive():
            msgs = self.recv(min(0.2, max(deadline - time.monotonic(), 0.01)))
            if msgs is None:
                return
            yield from msgs

    def pending(self, wait_s: float) -> bool:
        return bool(select.select([self.sock], [], [], wait_s)[0])

    def close(self) -> None:
        self.sock.close()


class Bridge:
    """``run_scenario`` of an external-controller scenario in a background thread."""

    def __init__(self, tmp_path: Path, out: str = "out", **ctrl):
        self.port = ctrl.pop("port", None) or (free_tcp_port() if ctrl.get("transport", "tcp") == "tcp" else None)
        initial = ctrl.pop("initial", {"on_ground": True, "position_ned_m": [0.0, 0.0, 0.0]})
        duration = ctrl.pop("duration_s", 1.0)
        seed = ctrl.pop("seed", 0)
        noise = ctrl.pop("noise", ALL_SENSORS)
        env = ctrl.pop("environment", {})
        vehicle = ctrl.pop("vehicle", "tailsitter")
        faults = ctrl.pop("faults", [])
        controller = {"kind": "external", "port": self.port, "reply_timeout_s": 0.5, "max_timeouts": 3,
                      "connect_timeout_s": 10.0, "noise": {k: k in noise for k in ALL_SENSORS}}
        controller.update(ctrl)
        raw = {"vehicle": vehicle, "duration_s": duration, "seed": seed, "initial": initial,
               "controller": controller, "environment": env, "faults": faults}
        self.sc = parse_scenario(raw, tmp_path / "bridge.toml")
        self.out = tmp_path / out
        self.result = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.result = run_scenario(self.sc, self.out)
        except BaseException as e:  # noqa: BLE001 - reported by join()
            self.error = e

    def join(self, timeout_s: float = DEADLINE_S):
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), "bridge did not stop"
        if self.error is not None:
            raise self.error
        return self.result

    def log(self) -> list[dict]:
        lines = (self.out / "log.csv").read_text().splitlines()
        cols = lines[0].split(",")
        return [dict(zip(cols, map(float, ln.split(",")))) for ln in lines[1:]]


def reply_all(peer: Peer, n_max: int = 100_000, controls=(0.0,) * 16, armed: bool = False,
              alive=lambda: True) -> int:
    """Answer every HIL_SENSOR until the bridge closes (or ``alive()`` is False); returns how many."""
    n = 0
    for m in peer.messages(alive=alive):
        if m.get_type() == "HIL_SENSOR":
            peer.controls(m.time_usec, controls, armed)
            n += 1
            if n >= n_max:
                break
    return n


# --- codec -------------------------------------------------------------------------------------
def test_frames_decode_in_pymavlink_and_back():
    enc = mav.Encoder()
    m = mavlink2.MAVLink(None)
    m.robust_parsing = True
    data = (enc.hil_sensor(4000, (9.8, 0.1, -0.2), (0.01, 0.02, 0.03), (2e-5, 0.0, 4e-5), 101325.0, 12.0, 288.15, 0x1FFF)
            + enc.hil_gps(1_767_225_600_000_000, 47.5, 8.5, 488.0, 1.0, 1.5, (1.0, -2.0, 0.5), 12)
            + enc.hil_state_quaternion(4000, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 47.5, 8.5, 488.0, (0.0, 0.0, 0.0),
                                       0.0, 0.0, (0.0, 0.0, -9.80665))
            + enc.heartbeat() + enc.command_ack(511, 0, 1, 1))
    msgs = m.parse_buffer(data)
    assert [x.get_type() for x in msgs] == ["HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "HEARTBEAT", "COMMAND_ACK"]
    s, g, q = msgs[0], msgs[1], msgs[2]
    assert s.xacc == pytest.approx(9.8) and s.xmag == pytest.approx(0.2) and s.zmag == pytest.approx(0.4)
    assert s.abs_pressure == pytest.approx(1013.25) and s.diff_pressure == pytest.approx(0.12)
    assert s.temperature == pytest.approx(15.0, abs=1e-4) and s.fields_updated == 0x1FFF and s.id == 0
    assert (g.lat, g.lon, g.alt, g.eph, g.epv, g.vn, g.ve, g.vd) == (475000000, 85000000, 488000, 100, 150, 100, -200, 50)
    assert g.vel == 224 and g.cog == round((math.degrees(math.atan2(-2, 1)) % 360) * 100) and g.fix_type == 3
    assert q.zacc == -1000 and q.alt == 488000 and q.attitude_quaternion[0] == 1.0
    assert mav.Parser().feed(data)[-1].msg_id == mav.MSG_COMMAND_ACK
    # integer fields saturate instead of wrapping, and NaN becomes 0
    big = m.parse_buffer(enc.hil_state_quaternion(8000, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 95.0, -200.0, 3e6,
                                                  (400.0, -400.0, math.nan), 700.0, math.nan, (1e3, -1e3, 0.0)))[0]
    assert (big.lat, big.lon, big.alt) == (900000000, -1800000000, 2**31 - 1)
    assert (big.vx, big.vy, big.vz, big.ind_airspeed, big.true_airspeed) == (32767, -32768, 0, 65535, 0)
    assert (big.xacc, big.yacc, big.zacc) == (32767, -32768, 0)

    p = mav.Parser()
    out = m.hil_actuator_controls_encode(123, [0.5] + [0.0] * 15, 129, 1).pack(m)   # v2: zeros truncated
    cmd = m.command_long_encode(1, 51, 511, 0, 115, 5000, 0, 0, 0, 0, 0).pack(m)
    body = bytes((9, 0, 7, 1, 0)) + struct.pack("<IBBBBB", 0, 2, 12, 0, 0, 3)       # MAVLink 1 HEARTBEAT
    v1 = b"\xfe" + body + mav.x25_crc(body, mav.CRC_EXTRA[0]).to_bytes(2, "little")
    frames = p.feed(b"\x00junk" + out[:7]) + p.feed(out[7:] + cmd + v1)
    assert [f.msg_id for f in frames] == [93, 76, 0] and p.garbage_bytes == 5 and frames[2].system_id == 7
    t, controls, mode, flags = mav.decode_actuator_controls(frames[0].payload)
    assert (t, controls[0], controls[1], mode, flags) == (123, 0.5, 0.0, 129, 1)
    assert mav.decode_command_long(frames[1].payload)[:2] == (511, (115.0, 5000.0, 0.0, 0.0, 0.0, 0.0, 0.0))


# --- connection, freewheel, lockstep -----------------------------------------------------------
def test_tcp_freewheel_then_lockstep_in_exact_steps(tmp_path):
    br = Bridge(tmp_path, speed_factor=10.0, duration_s=1.0, noise=())
    peer = Peer.tcp(br.port)
    try:
        peer.hello()
        peer.send(peer.mav.command_long_encode(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # arm: not for a simulator
        times, acks, states, heartbeats = [], [], 0, 0
        freewheel_seen = 0
        held = False
        for m in peer.messages():
            t = m.get_type()
            if t == "COMMAND_ACK":
                acks.append((m.command, m.result))
            elif t == "HIL_STATE_QUATERNION":
                states += 1
            elif t == "HEARTBEAT":
                heartbeats += 1
            elif t == "HIL_SENSOR":
                times.append(m.time_usec)
                assert m.id == 0
                if freewheel_seen < 5:      # freewheel: sensors keep coming with no reply
                    freewheel_seen += 1
                    continue
                if not held and len(times) > 20:
                    # lockstep: while we hold the reply, the bridge must not send the next step
                    held = True
                    assert not peer.pending(0.15)
                peer.controls(m.time_usec, [0.0] * 16, armed=False)
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 0, res.message
    st = res.summary["source"]
    assert st["freewheel_exchanges"] >= 5 and st["lockstep_start_exchange"] >= 6
    assert st["reply_timeouts"] == 0 and st["lockstep_exchanges"] + st["freewheel_exchanges"] == 250
    assert times[0] == 4000 and np.all(np.diff(times) == 4000) and len(times) == 250
    assert (511, 0) in acks and (400, 3) in acks and heartbeats >= 1     # 3: MAV_RESULT_UNSUPPORTED
    # HIL_STATE_QUATERNION at the 5 ms interval PX4 asked for: 4 of every 5 exchanges of 4 ms
    assert 195 <= states <= 200 and st["hil_state_interval_us"] == 5000


def test_udp_simulator_sends_first_and_runs_lockstep(tmp_path):
    peer = Peer.udp_bound()
    try:
        br = Bridge(tmp_path, transport="udp", port=peer.port, speed_factor=5.0, duration_s=0.5)
        n = reply_all(peer, alive=br.thread.is_alive)
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 0, res.message
    st = res.summary["source"]
    assert st["transport"] == "udp" and st["lockstep_exchanges"] >= 100 and n >= 100


def test_udp_takes_replies_from_another_source_address():
    """PX4's UDP socket is bound to INADDR_ANY, so its replies may come from another address
    than the one the simulator sends to (a hostname on 127.0.1.1, a multi-homed host)."""
    from sitl.transport import UdpPeer

    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link = None
    try:
        px4.bind(("127.0.0.1", 0))
        other.bind(("127.0.0.1", 0))
        link = UdpPeer("127.0.0.1", px4.getsockname()[1])
        link.send(b"sensors")
        px4.settimeout(2.0)
        data, sim = px4.recvfrom(100)
        other.sendto(b"reply", sim)                  # from another port than the one we sent to
        buf = bytearray(100)
        assert data == b"sensors" and link.recv_into(buf, 2.0) == 5 and buf[:5] == b"reply"
        assert link.recv_into(buf, 0.01) == 0        # nothing more: no wait beyond the timeout
    finally:
        px4.close()
        other.close()
        if link is not None:
            link.close()


# --- sensors at rest ---------------------------------------------------------------------------
def test_sensors_at_rest_on_the_tail(tmp_path):
    br = Bridge(tmp_path, speed_factor=20.0, duration_s=1.0, noise=(), gps_delay_s=0.12)
    peer = Peer.tcp(br.port)
    sensors, gps = [], []
    try:
        for m in peer.messages():
            if m.get_type() == "HIL_SENSOR":
                sensors.append(m)
                peer.controls(m.time_usec, [0.0] * 16, armed=False)
            elif m.get_type() == "HIL_GPS":
                gps.append(m)
    finally:
        peer.close()
    assert br.join().exit_code == 0
    groups = {"mag": 0x1C0, "baro": 0x1A00, "diff": 0x400}
    counts = {k: 0 for k in groups}
    for s in sensors:
        assert s.fields_updated & 0x3F == 0x3F
        for k, mask in groups.items():
            assert s.fields_updated & mask in (0, mask), f"partial {k} group"
            counts[k] += s.fields_updated & mask == mask
    assert counts == {"mag": 100, "baro": 50, "diff": 50}      # 100 Hz, 50 Hz, 50 Hz over 1 s
    last = [s for s in sensors if s.fields_updated & 0x1FFF == 0x1FFF][-1]
    acc = np.array([last.xacc, last.yacc, last.zacc])
    # PX4 flies a tailsitter in its hover frame: standing on its tail it is level, -g along z
    assert acc == pytest.approx([0.0, 0.0, -9.80665], abs=0.02)
    assert np.abs([last.xgyro, last.ygyro, last.zgyro]).max() < 1e-3
    assert last.abs_pressure == pytest.approx(1013.25, abs=0.05)         # CG 0.22 m above sea level
    assert last.pressure_alt == pytest.approx(0.22, abs=0.02)           # ISA altitude of that pressure
    assert last.temperature == pytest.approx(15.0, abs=0.01)
    assert abs(last.diff_pressure) < 1e-4
    b_ned = np.array(wmm_field_ned_T(PX4_DEFAULT_HOME_LAT_DEG, PX4_DEFAULT_HOME_LON_DEG, 0.0, 2026.0)) * 1e4
    mag = np.array([last.xmag, last.ymag, last.zmag])
    down_B = -acc / np.linalg.norm(acc)
    assert np.linalg.norm(mag) == pytest.approx(np.linalg.norm(b_ned), rel=1e-3)
    # level and heading north in the hover frame (the belly faces north): the field reads as in NED
    assert mag == pytest.approx(b_ned, abs=2e-3)
    incl = math.degrees(math.asin(mag @ down_B / np.linalg.norm(mag)))
    assert incl == pytest.approx(math.degrees(math.atan2(b_ned[2], math.hypot(b_ned[0], b_ned[1]))), abs=0.1)
    assert len(gps) == 9                    # 10 Hz, none before the 120 ms delay has passed
    g = gps[-1]
    assert abs(g.lat - round(PX4_DEFAULT_HOME_LAT_DEG * 1e7)) <= 1 and abs(g.lon - round(PX4_DEFAULT_HOME_LON_DEG * 1e7)) <= 1
    assert abs(g.alt - 220) < 30 and g.fix_type == 3 and g.satellites_visible >= 10
    assert g.eph <= 300 and g.epv <= 500 and (g.vn, g.ve, g.vd, g.vel) == (0, 0, 0, 0)
    assert g.time_usec == 1_767_225_600_000_000 + sensors[-1].time_usec - 120_000   # UNIX µs, measured 120 ms ago


def test_level_tiltwing_on_the_ground_reads_minus_g_through_the_bridge(tmp_path):
    from sitl.runner import warm_up
    from vehicle_models import load_vehicle

    v = load_vehicle("tiltwing")
    warm_up(v, v.initial_state((0.0, 0.0, -10.0)))        # a cold compile outlasts the peer's deadline
    br = Bridge(tmp_path, vehicle="tiltwing", speed_factor=20.0, duration_s=0.3, noise=(),
                initial={"on_ground": True, "position_ned_m": [0.0, 0.0, 0.0], "euler_deg": [0.0, 0.0, 0.0]})
    peer = Peer.tcp(br.port)
    last = None
    try:
        for m in peer.messages():
            if m.get_type() == "HIL_SENSOR":
                last = m
                peer.controls(m.time_usec, [0.0] * 16, armed=False)
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 0, res.message
    assert res.summary["vehicle"] == "tiltwing"
    assert [last.xacc, last.yacc, last.zacc] == pytest.approx([0.0, 0.0, -9.80665], abs=0.02)   # level: -g on z
    assert np.abs([last.xgyro, last.ygyro, last.zgyro]).max() < 1e-3
    assert last.abs_pressure == pytest.approx(1013.25, abs=0.1)


def test_imu_saturates_at_the_range_px4_can_store():
    """+-16 g and +-2000 deg/s (PX4's simulated IMU 0 stores int16 counts: beyond, they wrap)."""
    from sitl.sensors import ACCEL_RANGE_M_S2, GYRO_RANGE_RAD_S, M_ACCEL, M_GYRO, SensorSuite
    from vehicle_models import state as S
    from vehicle_models.tailsitter import Tailsitter

    v = Tailsitter()
    x = v.initial_state((0.0, 0.0, -10.0))
    x[S.RATE] = (50.0, -1.0, -40.0)                     # rad/s
    out = v.outputs(0.0, x, v.command_vector({}))
    out[S.OUT_SF_B:S.OUT_SF_B + 3] = (400.0, -3.0, -200.0)  # m/s^2: a hard touchdown
    suite = SensorSuite((2e-5, 0.0, 4e-5), 0.0, 0.004, 10_000, 20_000, 20_000, None)
    suite.sample(4000, x, out)
    assert ACCEL_RANGE_M_S2 == pytest.approx(16 * 9.80665, rel=1e-4) and GYRO_RANGE_RAD_S < math.radians(2000)
    assert suite.meas[M_ACCEL:M_ACCEL + 3].tolist() == [ACCEL_RANGE_M_S2, -3.0, -ACCEL_RANGE_M_S2]
    assert suite.meas[M_GYRO:M_GYRO + 3].tolist() == [GYRO_RANGE_RAD_S, -1.0, -GYRO_RANGE_RAD_S]
    counts = suite.meas[M_ACCEL] / (9.80665 / 2048.0)
    assert counts == pytest.approx(32767)               # the largest int16 PX4's FIFO holds


def test_sensor_noise_has_its_white_and_gauss_markov_statistics():
    """The noise table's closed forms: white sigma = density/sqrt(dt); a bias started at 0 has,
    after N samples, variance rw^2 tau/2 (1 - exp(-2 N dt/tau)); the draws come from the given
    Generator only (same seed, same numbers)."""
    from sitl.sensors import BIAS, NormalStream, apply_noise, noise_rows

    dt, tau, rw, density, channels, steps = 0.01, 0.5, 0.2, 0.03, 4000, 60
    table = noise_rows(dt, density, rw, tau, channels, on=True)
    stream = NormalStream(np.random.default_rng(7))
    v = np.zeros(channels)
    for _ in range(steps):
        v[:] = 0.0
        stream.ensure(2 * channels)
        stream.i = apply_noise(table, v, stream.z, stream.i)
    bias = table[:, BIAS]
    expected_bias_sd = rw * math.sqrt(tau / 2.0 * (1.0 - math.exp(-2.0 * steps * dt / tau)))
    assert bias.std() == pytest.approx(expected_bias_sd, rel=0.05)       # 4000 samples: 2.2 % s.e.
    assert (v - bias).std() == pytest.approx(density / math.sqrt(dt), rel=0.05)
    again = noise_rows(dt, density, rw, tau, channels, on=True)
    s2 = NormalStream(np.random.default_rng(7))
    for _ in range(steps):
        s2.ensure(2 * channels)
        s2.i = apply_noise(again, np.zeros(channels), s2.z, s2.i)
    assert np.array_equal(again, table)
    off = noise_rows(dt, density, rw, tau, 3, on=False)
    w = np.ones(3)
    assert apply_noise(off, w, stream.z, 5) == 5 and np.array_equal(w, np.ones(3))   # off: no draws


def test_compiled_checksum_and_actuator_fast_path_agree_with_the_parser():
    """The compiled X.25 equals pymavlink's; the compiled reader takes exactly one good
    HIL_ACTUATOR_CONTROLS (truncated or signed) and refuses everything else to the Parser."""
    from sitl.px4.bridge import (
        CONTROLS_APPLIED,
        CONTROLS_DISARMED,
        NOT_ONE_ACTUATOR_FRAME,
        controls_datagram_kernel,
        output_map,
    )

    rng = np.random.default_rng(3)
    for n in (1, 7, 64, 255, 1000):
        data = rng.integers(0, 256, n, dtype=np.uint8)
        extra = int(rng.integers(0, 256))
        ref = x25crc(data.tobytes())                        # pymavlink's own implementation
        ref.accumulate(bytes((extra,)))
        assert mav.crc_x25_array(data, extra) == mav.x25_crc(data.tobytes(), extra) == ref.crc
    m = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    controls = [0.5, -0.25, 0.0, 0.0, 0.75, -1.0] + [0.0] * 10
    armed = m.hil_actuator_controls_encode(40_000, controls, 129, 1).pack(m)
    disarmed = m.hil_actuator_controls_encode(42_000, controls, 0, 1).pack(m)     # zeros truncated
    m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id = bytes(32), True, 1
    signed = m.hil_actuator_controls_encode(44_000, controls, 129, 1).pack(m)
    assert signed[2] & 1 and len(disarmed) < len(armed) == 12 + 81
    # rows (control index, actuator, scale, offset, min, max): the tailsitter's layout
    idle = np.array([0.0, 0.0, 0.1, 0.1])
    omap = output_map(idle, [(0, 1, 1.0, 0.0, 0.0, 1.0), (1, 0, 1.0, 0.0, 0.0, 1.0),
                             (4, 3, -1.0, 0.0, -1.0, 1.0), (5, 2, 1.0, 0.0, -1.0, 1.0)])
    rx = np.zeros(mav.RX_BYTES, np.uint8)

    def fast(frame: bytes, u: np.ndarray) -> tuple[int, int]:
        rx[:len(frame)] = np.frombuffer(frame, np.uint8)
        status, t_reply, flags = controls_datagram_kernel(rx, len(frame), u, omap)
        assert flags == (1 if status != NOT_ONE_ACTUATOR_FRAME else 0)
        return status, t_reply

    for frame, t, expected in ((armed, 40_000, (CONTROLS_APPLIED, [0.0, 0.5, -1.0, -0.75])),   # clipped
                               (disarmed, 42_000, (CONTROLS_DISARMED, idle.tolist())),
                               (signed, 44_000, (CONTROLS_APPLIED, [0.0, 0.5, -1.0, -0.75]))):
        u = np.full(4, 0.3)
        status, t_reply = fast(frame, u)
        assert (status, u.tolist()) == expected and t_reply == t and isinstance(t_reply, int)
        assert omap[:16].tolist() == pytest.approx(controls)
        p = mav.Parser()
        (f,) = p.feed(frame)
        assert mav.decode_actuator_controls(f.payload)[0] == t and p.bad_crc == 0
    corrupt = bytearray(disarmed)
    corrupt[12] ^= 0x40
    for refused in (bytes(corrupt), armed + armed, armed[:-1], b"\x00" + armed, mav.Encoder().heartbeat()):
        u = np.full(4, 0.3)
        assert fast(refused, u)[0] == NOT_ONE_ACTUATOR_FRAME and u.tolist() == [0.3] * 4


# --- closed loop -------------------------------------------------------------------------------
class HoverPeer:
    """A PD hover controller for the tailsitter, through PX4's outputs (0, 1 motors; 4, 5 elevons).

    Attitude and altitude from HIL_STATE_QUATERNION, rate damping from HIL_SENSOR's (noisy) gyro,
    both in PX4's hover frame (level in hover: x belly, z tail).  Torques by the airframe's
    allocation signs: roll from the motors (output 0 right, 1 left), pitch and yaw from the elevons
    (output 4: pitch +, yaw -; output 5: pitch +, yaw +).
    """

    U_HOVER = 0.48

    def __init__(self, alt_ref_m: float):
        self.alt_ref = alt_ref_m
        self.state = None

    def command(self, gyro) -> list[float]:
        c = [0.0] * 16
        if self.state is None:
            c[0] = c[1] = self.U_HOVER
            return c
        s = self.state
        w, x, y, z = s.attitude_quaternion
        sgn = 1.0 if w >= 0 else -1.0                    # small-angle rotation vector from level
        e = [2 * sgn * x, 2 * sgn * y, 2 * sgn * z]
        alt = s.alt / 1000.0
        thr = self.U_HOVER + 0.05 * (self.alt_ref - alt) + 0.06 * (s.vz / 100.0)
        t_roll = -0.2 * e[0] - 0.05 * gyro[0]
        t_pitch = -0.5 * e[1] - 0.1 * gyro[1]
        t_yaw = -0.3 * e[2] - 0.08 * gyro[2]
        c[0] = thr - t_roll      # right motor: more thrust rolls left (negative)
        c[1] = thr + t_roll
        c[4] = t_pitch - t_yaw   # CA_SV_CS0: TRQ_P +, TRQ_Y -
        c[5] = t_pitch + t_yaw   # CA_SV_CS1: TRQ_P +, TRQ_Y +
        return [min(max(v, -1.0), 1.0) for v in c]


def fly_hover(tmp_path: Path, out: str, seed: int, duration_s: float = 3.0, with_heartbeat: bool = False, **kw):
    alt0 = 10.0
    br = Bridge(tmp_path, out=out, seed=seed, duration_s=duration_s,
                initial={"position_ned_m": [0.0, 0.0, -alt0], "euler_deg": [0.0, 90.0, 0.0],
                         "actuators": {"motor_left": 0.48, "motor_right": 0.48}}, **kw)
    peer = Peer.tcp(br.port)
    ctl = HoverPeer(alt0)
    try:
        peer.hello()
        for m in peer.messages():
            t = m.get_type()
            if t == "HIL_STATE_QUATERNION":
                ctl.state = m
            elif t == "HIL_SENSOR":
                peer.controls(m.time_usec, ctl.command((m.xgyro, m.ygyro, m.zgyro)), with_heartbeat=with_heartbeat)
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 0, res.message
    return br, res


def test_closed_loop_hover_through_the_actuator_path(tmp_path):
    br, res = fly_hover(tmp_path, "hover", seed=1, max_speed=True)
    rows = br.log()
    alt = np.array([-r["down_m"] for r in rows])
    assert np.abs(alt - 10.0).max() < 1.0
    assert all(abs(r["pitch_deg"] - 90.0) < 10.0 for r in rows)
    late = rows[len(rows) // 2:]
    assert all(0.3 < r["cmd_motor_left"] < 0.7 and 0.3 < r["cmd_motor_right"] < 0.7 for r in late)
    assert res.summary["source"]["reply_timeouts"] == 0


def test_same_seed_gives_byte_identical_log_with_noise(tmp_path):
    """Same seed, same log; another seed, another log; and replies that reach the bridge's
    general parser (each behind a HEARTBEAT) act exactly as the one-frame fast path."""
    # speed factor 0.5: freewheel waits one 8 ms exchange for the first reply, so lockstep starts
    # at the same exchange in every run
    logs, stats = [], []
    for name, seed, hb in (("a", 7, False), ("b", 7, False), ("c", 8, False), ("d", 7, True)):
        br, res = fly_hover(tmp_path, name, seed=seed, duration_s=0.6, speed_factor=0.5, with_heartbeat=hb)
        assert res.summary["source"]["lockstep_start_exchange"] == 1
        logs.append((br.out / "log.csv").read_bytes())
        stats.append(res.summary["source"])
    assert logs[0] == logs[1]
    assert logs[0] != logs[2]           # the noise reaches the loop
    assert logs[3] == logs[0]
    assert stats[3]["heartbeats_received"] >= stats[3]["actuator_msgs"] - 2 > 100
    assert stats[0]["heartbeats_received"] == 1     # fly_hover's hello


# --- robustness --------------------------------------------------------------------------------
def test_garbage_bad_crc_unknown_and_nan_controls_are_ignored_and_counted(tmp_path):
    br = Bridge(tmp_path, speed_factor=1.0, duration_s=0.4, noise=())
    peer = Peer.tcp(br.port)
    good = [0.3, 0.2, 0.0, 0.0, 0.5, -0.25] + [0.0] * 10
    n = 0
    try:
        for m in peer.messages():
            if m.get_type() != "HIL_SENSOR":
                continue
            n += 1
            if n == 10:
                peer.send_raw(b"\x00\x01garbage\xff")
                bad = bytearray(peer.mav.hil_actuator_controls_encode(1, [0.9] * 16, 129, 1).pack(peer.mav))
                bad[-1] ^= 0xFF
                peer.send_raw(bytes(bad))
                unknown = struct.pack("<BBBBBBBHB", 0xFD, 1, 0, 0, 0, 1, 1, 0xC350, 0) + b"\x07\x00\x00"
                peer.send_raw(unknown)                                  # message id 50000
                peer.send(peer.mav.system_time_encode(0, 0))            # valid, not for a simulator
            if n in (40, 41):           # a PX4 built without lockstep: warned about once
                peer.controls(m.time_usec, good, flags=0)
            elif n in (30, 31):
                peer.controls(m.time_usec, [math.nan] + good[1:])
            elif n == 32:
                peer.controls(m.time_usec, [math.inf] * 16)
            else:
                peer.controls(m.time_usec, good if n > 5 else [0.9] * 16, armed=n > 5)
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 0, res.message
    st = res.summary["source"]
    assert st["garbage_bytes"] >= 11 and st["bad_crc"] >= 1 and st["unknown_msgs"] == 1
    assert st["unhandled_msgs"] == 1 and st["bad_controls"] == 3 and st["warnings"]["bad_controls"] == 3
    assert st["warnings"]["no_lockstep"] == 1
    assert st["warnings"]["garbage"] >= 1 and st["warnings"]["bad_crc"] >= 1 and st["warnings"]["unknown_msgs"] == 1
    assert st["reply_timeouts"] == 0
    rows = br.log()
    assert rows[1]["cmd_motor_left"] == 0.0 and rows[1]["cmd_motor_right"] == 0.0    # disarmed: all zero
    # the first armed reply answers sensor 6, which freewheel sent lockstep_start_exchange - 1 early
    armed_from_s = (6 + st["lockstep_start_exchange"]) * 0.004
    assert armed_from_s < 0.1
    for r in (r for r in rows if r["t_s"] >= armed_from_s):   # armed, mapped; NaN/inf: last kept
        assert (r["cmd_motor_right"], r["cmd_motor_left"], r["cmd_elevon_right"], r["cmd_elevon_left"]) == \
            pytest.approx((0.3, 0.2, -0.5, 0.25), abs=1e-6)      # both elevons: PX4 + = trailing edge up


def test_peer_disconnects_and_reconnects(tmp_path):
    br = Bridge(tmp_path, max_speed=True, duration_s=1.0, noise=(), reply_timeout_s=1.0, max_timeouts=5)
    peer = Peer.tcp(br.port)
    try:
        peer.hello()
        assert reply_all(peer, n_max=50) == 50
    finally:
        peer.close()
    peer = Peer.tcp(br.port)
    try:
        peer.hello()
        seen = 0
        for m in peer.messages():
            if m.get_type() == "HIL_SENSOR":
                seen += 1
                if seen > 3:            # freewheel again until we answer
                    peer.controls(m.time_usec, [0.0] * 16)
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 0, res.message
    st = res.summary["source"]
    assert st["connections"] == 2 and st["disconnects"] == 1 and st["lockstep_starts"] == 2
    assert st["warnings"]["disconnect"] == 1 and st["exchanges"] == 250


def test_late_reply_after_a_timeout_does_not_shift_lockstep(tmp_path):
    # paced (speed factor 1) so that lockstep has begun long before exchange 20
    br = Bridge(tmp_path, speed_factor=1.0, duration_s=0.4, noise=(), reply_timeout_s=0.2, max_timeouts=3)
    peer = Peer.tcp(br.port)
    n, late_t, held = 0, None, False
    try:
        for m in peer.messages():
            if m.get_type() != "HIL_SENSOR":
                continue
            n += 1
            if n == 20:                 # answer this one only after the bridge gave up on it
                late_t = m.time_usec
                continue
            if late_t is not None:
                peer.controls(late_t, [0.0] * 16)
                late_t = None
            if n == 25:                 # still in step: nothing comes while the reply is held
                held = not peer.pending(0.1)
            peer.controls(m.time_usec, [0.0] * 16)
    finally:
        peer.close()
    res = br.join()
    st = res.summary["source"]
    assert res.exit_code == 0 and held
    assert st["reply_timeouts"] == 1 and st["stale_replies"] == 1 and st["warnings"]["timeout"] == 1


def test_paced_lockstep_runs_at_the_speed_factor(tmp_path):
    br = Bridge(tmp_path, speed_factor=2.0, duration_s=0.6, noise=())
    peer = Peer.tcp(br.port)
    arrivals = []
    try:
        for m in peer.messages(alive=br.thread.is_alive):
            if m.get_type() == "HIL_SENSOR":
                arrivals.append(time.perf_counter())
                peer.controls(m.time_usec, [0.0] * 16, armed=False)
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 0, res.message
    assert res.summary["source"]["lockstep_exchanges"] >= 148
    # 4 ms simulated per exchange at speed factor 2: 2 ms wall on average. Never faster (the pacing
    # works); a loaded machine can only make it slower, so the upper bound is loose (the pacing rule
    # itself is tested on an injected clock in test_clock.py, the figure is in bench_bridge.py)
    span = arrivals[-1] - arrivals[10]
    expected = (len(arrivals) - 11) * 0.002
    assert 0.97 * expected < span < 3.0 * expected


def test_autopilot_that_never_sends_controls_fails_after_the_boot_timeout(tmp_path):
    """Freewheel is paced at real time even at max speed (PX4 boots on a sane clock) and ends
    after ``boot_timeout_s`` without a HIL_ACTUATOR_CONTROLS: exit 1, log and summary written."""
    br = Bridge(tmp_path, max_speed=True, duration_s=100.0, noise=(), boot_timeout_s=0.4)
    peer = Peer.tcp(br.port)
    try:
        t0 = time.monotonic()
        sensors = sum(m.get_type() == "HIL_SENSOR" for m in peer.messages(timeout_s=5.0))
        waited = time.monotonic() - t0
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 1 and "no HIL_ACTUATOR_CONTROLS" in res.message and "within 0.4 s" in res.message
    assert waited < 2.0 and 0.3 * 250 < sensors < 0.6 * 250       # about 250 Hz wall, not flat out
    assert json.loads((br.out / "summary.json").read_text())["exit_code"] == 1
    assert len(br.log()) >= 2


def test_run_the_autopilot_never_flew_is_a_failure_and_freewheel_keeps_its_pace(tmp_path):
    br = Bridge(tmp_path, speed_factor=2.0, duration_s=0.5, noise=())
    peer = Peer.tcp(br.port)
    arrivals = []
    try:
        for m in peer.messages(timeout_s=5.0):
            if m.get_type() == "HIL_SENSOR":
                arrivals.append(time.perf_counter())
    finally:
        peer.close()
    res = br.join()
    assert res.exit_code == 1 and "before the autopilot sent any HIL_ACTUATOR_CONTROLS" in res.message
    assert res.summary["simulated_s"] == pytest.approx(0.5) and res.summary["source"]["freewheel_exchanges"] == 125
    # 124 intervals of 2 ms wall (4 ms simulated at speed factor 2): never faster, at most a loaded
    # machine's slower (the make-up rule: test_clock.py)
    assert 0.97 * 124 * 0.002 < arrivals[-1] - arrivals[0] < 3.0 * 124 * 0.002


def _bridge_cli(out: Path) -> tuple[threading.Thread, dict, Peer]:
    """``vtol-sitl bridge`` (0.2 s reply timeout, 3 of them fail it) in a thread, its peer connected;
    the exit code lands in the dict under "rc"."""
    port = free_tcp_port()
    code: dict = {}
    th = threading.Thread(target=lambda: code.setdefault("rc", main(
        ["bridge", "--port", str(port), "--max-speed", "--duration", "10", "--reply-timeout", "0.2",
         "--max-timeouts", "3", "--out", str(out), "--quiet"])), daemon=True)
    th.start()
    return th, code, Peer.tcp(port)


def test_silent_peer_fails_within_the_timeout(tmp_path, capsys):
    out = tmp_path / "silent"
    th, code, peer = _bridge_cli(out)
    try:
        assert reply_all(peer, n_max=20) == 20
        t0 = time.monotonic()
        for _ in peer.messages(timeout_s=5.0):      # stay connected, answer nothing
            pass
        waited = time.monotonic() - t0
    finally:
        peer.close()
    th.join(DEADLINE_S)
    assert not th.is_alive()
    assert code["rc"] == 1 and waited < 0.2 * 3 + 1.0
    err = capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["exit_code"] == 1 and s["source"]["reply_timeouts"] == 3 and (out / "log.csv").stat().st_size > 0
    step = f"exchange {s['source']['exchanges']} (t = {s['simulated_s']:.3f} s"
    assert "run failed" in err and "no HIL_ACTUATOR_CONTROLS" in err and step in err


def test_a_peer_that_answers_only_now_and_then_fails_too(tmp_path, capsys):
    """Every other HIL_SENSOR unanswered: never two timeouts in a row, but three within 250
    exchanges fail the run (an autopilot answering now and then would crawl for ever)."""
    out = tmp_path / "sparse"
    th, code, peer = _bridge_cli(out)
    n = 0
    try:
        assert reply_all(peer, n_max=20) == 20
        for m in peer.messages(timeout_s=10.0):
            if m.get_type() == "HIL_SENSOR":
                n += 1
                if n % 2 == 0:
                    peer.controls(m.time_usec, [0.0] * 16, armed=False)
    finally:
        peer.close()
    th.join(DEADLINE_S)
    assert not th.is_alive()
    assert code["rc"] == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["source"]["reply_timeouts"] == 3 and n <= 6
    assert "answers only now and then" in s["message"] and "3 of the last 5 exchanges" in s["message"]


def test_shipped_px4_mission_runs_in_lockstep(tmp_path):
    """missions/px4_tailsitter_lockstep.toml: TCP 4560 for PX4 instance 0; here on a free port
    and 0.4 s, answered by the stand-in (disarmed), it completes in lockstep from the ground."""
    import dataclasses

    from sitl.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[1] / "missions" / "px4_tailsitter_lockstep.toml")
    assert (sc.controller_kind, sc.external.transport, sc.external.port, sc.external.max_speed) == \
        ("external", "tcp", 4560, True)
    port = free_tcp_port()
    sc = dataclasses.replace(sc, duration_s=0.4, external=dataclasses.replace(sc.external, port=port))
    box: dict = {}
    th = threading.Thread(target=lambda: box.setdefault("res", run_scenario(sc, tmp_path / "px4")), daemon=True)
    th.start()
    peer = Peer.tcp(port)
    try:
        peer.hello()
        assert reply_all(peer, alive=th.is_alive) >= 95
    finally:
        peer.close()
    th.join(DEADLINE_S)
    res = box["res"]
    assert res.exit_code == 0, res.message
    assert res.summary["source"]["lockstep_exchanges"] >= 95 and res.summary["final"]["down_m"] < 0.0


def test_home_and_speed_factor_from_px4_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("PX4_HOME_LAT", "-33.5")
    monkeypatch.setenv("PX4_HOME_LON", "151.25")
    monkeypatch.setenv("PX4_HOME_ALT", "488")
    monkeypatch.setenv("PX4_SIM_SPEED_FACTOR", "3")
    raw = {"controller": {"kind": "external"}}
    sc = parse_scenario(raw, tmp_path / "s.toml")
    assert (sc.home_lat_deg, sc.home_lon_deg, sc.home_alt_msl_m) == (-33.5, 151.25, 488.0)
    assert sc.external.speed_factor == 3.0 and sc.external.port == 4560
    raw = {"environment": {"home_alt_msl_m": 10.0},
           "controller": {"kind": "external", "speed_factor": 2.0, "instance": 2, "transport": "udp"}}
    sc = parse_scenario(raw, tmp_path / "s.toml")
    assert sc.home_alt_msl_m == 10.0 and sc.external.speed_factor == 2.0 and sc.external.port == 14562
    assert parse_scenario({}, tmp_path / "s.toml").home_alt_msl_m == 0.0     # open loop: no PX4 variables


# --- bad input ---------------------------------------------------------------------------------
def test_bad_input_exits_2_with_one_message(tmp_path, capsys):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    try:
        assert main(["bridge", "--port", str(busy.getsockname()[1]), "--out", str(tmp_path / "o")]) == 2
    finally:
        busy.close()
    assert "cannot listen on TCP" in capsys.readouterr().err
    assert main(["bridge", "--udp", "localhost", "--out", str(tmp_path / "o")]) == 2
    assert "HOST:PORT" in capsys.readouterr().err
    assert main(["bridge", "--udp", "no.such.host.invalid:14560", "--out", str(tmp_path / "o")]) == 2
    assert "cannot use UDP" in capsys.readouterr().err
    for args, flag in ((["--port", "99999"], "--port:"), (["--instance", "70000"], "--port:"),
                       (["--max-timeouts", "0"], "--max-timeouts:"), (["--seed", "-3"], "--seed:")):
        assert main(["bridge", *args, "--out", str(tmp_path / "o")]) == 2       # the option, not the key
        err = capsys.readouterr().err
        assert flag in err and "controller." not in err and "Traceback" not in err, err
    sc = tmp_path / "s.toml"
    sc.write_text('[controller]\nkind = "external"\ntransport = "serial"\n')
    assert main(["run", str(sc)]) == 2
    err = capsys.readouterr().err
    assert "controller.transport" in err and "Traceback" not in err
    sc.write_text('[controller]\nkind = "open_loop"\nport = 4560\n')
    assert main(["run", str(sc)]) == 2
    assert "controller.port" in capsys.readouterr().err


def test_a_datagram_is_parsed_alone_so_a_broken_frame_cannot_take_the_next_one():
    """Over UDP each read is one datagram of whole frames: a frame cut short at a datagram's end is
    broken, and its bytes go (garbage) instead of waiting for the next datagram, whose first frame
    would otherwise be read as its rest (and lost whenever the 16-bit CRC passed by chance). A TCP
    read (a stream) keeps them: there a frame may span reads."""
    enc = mav.Encoder()
    good = enc.hil_actuator_controls(7, [0.25] * 16, 129)
    cut = enc.hil_actuator_controls(8, [0.5] * 16, 129)[:20]     # a frame's first 20 bytes
    for whole in (True, False):
        p = mav.Parser()
        assert [f.msg_id for f in p.feed(good + cut, whole=whole)] == [mav.MSG_HIL_ACTUATOR_CONTROLS]
        assert len(p.buf) == (0 if whole else 20)
        assert p.garbage_bytes == (20 if whole else 0)
    p = mav.Parser()
    p.feed(cut, whole=True)
    frames = p.feed(good, whole=True)
    assert len(frames) == 1 and mav.decode_actuator_controls(frames[0].payload)[0] == 7
