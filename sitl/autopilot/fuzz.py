"""Seeded hostile MAVLink traffic, for the fuzz test (``tests/test_endpoint_fuzz.py``) and the
fuzz bench (``bench/bench_fuzz.py``): valid-CRC frames of every message of pymavlink's ``common``
dialect with random fields (NaN, inf, extremes, random text), corrupted and random datagrams,
adversarial commands (every parameter NaN, inf, huge, INT32_MAX/MIN) and mission-protocol
sequences (counts too large, items out of order or repeated, NaN items, abandoned uploads).

Everything comes from one ``random.Random(seed)``: the same seed gives the same bytes.
"""
from __future__ import annotations

import math
import os
import random
import socket
import struct
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1)}
FLOAT_SPECIALS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 3.4e38, -3.4e38, 1e-38, -1.0, 1.0)
# the common dialect's messages, by id (PROTOCOL_VERSION, added by the endpoint, included if registered)
MESSAGES = [mavlink.mavlink_map[k] for k in sorted(mavlink.mavlink_map)]


class Fuzzer:
    """Datagrams of hostile traffic from ``random.Random(seed)`` (module docstring)."""

    def __init__(self, seed: int, src_system: int = 250, src_component: int = 190):
        self.rng = random.Random(seed)
        self.mav = mavlink.MAVLink(None, src_system, src_component)

    # --- values ---
    def _float(self) -> float:
        r = self.rng
        if r.random() < 0.3:
            return r.choice(FLOAT_SPECIALS)
        return r.uniform(-1.0, 1.0) * 10.0 ** r.randint(-3, 9)

    def _value(self, ftype: str, length: int):
        r = self.rng
        if ftype == "char":
            return bytes(r.randrange(256) for _ in range(r.randint(0, max(length, 1))))
        if length:
            return [self._value(ftype, 0) for _ in range(length)]
        if ftype in ("float", "double"):
            v = self._float()
            if ftype == "float" and math.isfinite(v) and abs(v) > 3.4e38:
                v = math.copysign(3.4e38, v)
            return v
        lo, hi = INT_RANGES[ftype]
        return r.choice((lo, hi, 0, 1)) if r.random() < 0.2 else r.randint(lo, hi)

    def message(self, cls):
        """``cls`` (a pymavlink message class) with random fields."""
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        args = [self._value(t, lengths.get(name, 0)) for name, t in zip(cls.fieldnames, cls.fieldtypes)]
        return cls(*args)

    def pack(self, msg, mavlink1: bool = False) -> bytes:
        self.mav.srcSystem = self.rng.randint(0, 255)
        self.mav.srcComponent = self.rng.randint(0, 255)
        return msg.pack(self.mav, force_mavlink1=mavlink1)

    # --- datagrams ---
    def common_frames(self, per_message: int) -> list[bytes]:
        """``per_message`` valid-CRC frames of every message (MAVLink 1 framing for a tenth of those
        with an id below 256), in a shuffled order."""
        out = []
        for cls in MESSAGES:
            for _ in range(per_message):
                out.append(self.pack(self.message(cls), mavlink1=cls.id < 256 and self.rng.random() < 0.1))
        self.rng.shuffle(out)
        return out

    def corrupt(self, frame: bytes) -> bytes:
        """A frame with flipped bits, cut short, doubled, or replaced by random bytes."""
        r = self.rng
        k = r.randrange(4)
        if k == 0 and frame:
            b = bytearray(frame)
            for _ in range(r.randint(1, 4)):
                b[r.randrange(len(b))] ^= 1 << r.randrange(8)
            return bytes(b)
        if k == 1:
            return frame[:r.randrange(max(len(frame), 1))]
        if k == 2:
            return frame + frame[:r.randrange(max(len(frame), 1))]
        return bytes(r.randrange(256) for _ in range(r.randint(0, 300)))

    def commands(self, target: tuple[int, int], ids, kinds=("nan", "inf", "huge", "random")) -> list[bytes]:
        """COMMAND_LONG and COMMAND_INT for each command id in ``ids``, addressed to ``target``,
        with hostile parameters of each of ``kinds``: all NaN, all inf, huge, random (the
        COMMAND_INT position INT32_MAX, INT32_MIN or random)."""
        r = self.rng
        out = []
        for cmd in ids:
            for kind in kinds:
                ps = [{"nan": math.nan, "inf": math.inf, "huge": 3.4e38}.get(kind) or self._float() for _ in range(7)]
                out.append(self.pack(mavlink.MAVLink_command_long_message(*target, cmd, r.randint(0, 255), *ps)))
                extremes = ((2**31 - 1, 2**31 - 1), (-2**31, -2**31), (2**31 - 1, -2**31))
                xy = r.choice(extremes) if kind != "random" else (r.randint(-2**31, 2**31 - 1), r.randint(-2**31, 2**31 - 1))
                out.append(self.pack(mavlink.MAVLink_command_int_message(*target, r.randint(0, 255), cmd, 0, 0,
                                                                         *ps[:4], *xy, ps[6])))
        return out

    def mission_sequences(self, target: tuple[int, int], n: int) -> list[bytes]:
        """``n`` mission-protocol exchanges from one side only: counts (0, 1, too many, 65535),
        items with random or NaN fields, out of order, repeated, an upload left midway, downloads of
        items that do not exist, clears of every type, set-current anywhere."""
        r = self.rng
        out = []
        for _ in range(n):
            k = r.randrange(6)
            mtype = r.choice((0, 0, 0, 1, 2, 255, r.randint(0, 255)))
            if k == 0:
                out.append(self.pack(mavlink.MAVLink_mission_count_message(
                    *target, r.choice((0, 1, 3, 1000, 1001, 65535)), mtype)))
            elif k == 1:
                m = self.message(mavlink.MAVLink_mission_item_int_message)
                m.target_system, m.target_component = target
                m.seq = r.randint(0, 5)
                m.mission_type = mtype
                out.append(self.pack(m))
            elif k == 2:
                out.append(self.pack(mavlink.MAVLink_mission_request_int_message(*target, r.randint(0, 65535), mtype)))
            elif k == 3:
                out.append(self.pack(mavlink.MAVLink_mission_clear_all_message(*target, mtype)))
            elif k == 4:
                out.append(self.pack(mavlink.MAVLink_mission_set_current_message(*target, r.randint(0, 65535))))
            else:
                out.append(self.pack(mavlink.MAVLink_mission_request_list_message(*target, mtype)))
        return out

    def params(self, target: tuple[int, int], n: int) -> list[bytes]:
        """PARAM_SET / _READ with unknown names, random text, non-finite values, any index."""
        r = self.rng
        out = []
        for _ in range(n):
            name = bytes(r.randrange(256) for _ in range(r.randint(0, 16)))
            if r.random() < 0.5:
                v = r.choice((math.nan, math.inf, -math.inf, struct.unpack("<f", struct.pack("<I", r.getrandbits(32)))[0]))
                out.append(self.pack(mavlink.MAVLink_param_set_message(*target, name, v, r.randint(0, 255))))
            else:
                out.append(self.pack(mavlink.MAVLink_param_request_read_message(*target, name, r.randint(-32768, 32767))))
        return out


# What a hovering vehicle's test must not send (MAVLink common.xml, CommandServer.KNOWN):
# what flies it elsewhere whatever its parameters ...
FLY_AWAY = {mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            mavlink.MAV_CMD_MISSION_START}
# ... and what flies it elsewhere when well formed (a NaN orbit is the default orbit, a random
# position is a place, a random mode may be RTL, a random failure a motor off): sent only with
# parameters it must refuse or take as "keep"
MALFORMED_ONLY = {mavlink.MAV_CMD_DO_ORBIT: ("inf", "huge"), mavlink.MAV_CMD_DO_REPOSITION: ("nan", "inf", "huge"),
                  mavlink.MAV_CMD_DO_SET_MODE: ("nan", "inf", "huge"),
                  mavlink.MAV_CMD_INJECT_FAILURE: ("nan", "inf", "huge")}


def hover_traffic(fz: Fuzzer, target: tuple[int, int], n: int, known: set[int]) -> tuple[list[bytes], list[bytes]]:
    """``n`` datagrams for an endpoint whose vehicle must keep its hover: (the valid frames among
    them, all of them shuffled).  55 % frames of every common message, 20 % adversarial commands
    (``known`` but ``FLY_AWAY``, ``MALFORMED_ONLY`` malformed, unknown ids) and mission and
    parameter sequences addressed to ``target``, 25 % corrupted copies and random bytes."""
    valid = fz.common_frames(max(1, int(0.55 * n) // len(MESSAGES)))
    ids = sorted(known - FLY_AWAY - set(MALFORMED_ONLY)) + [fz.rng.randint(0, 65535) for _ in range(40)]
    n_valid = int(0.75 * n)
    while len(valid) < n_valid:
        valid += fz.commands(target, ids)
        for cmd, kinds in MALFORMED_ONLY.items():
            valid += fz.commands(target, [cmd], kinds)
        valid += fz.mission_sequences(target, 400) + fz.params(target, 200)
    valid = valid[:n_valid]
    out = valid + [fz.corrupt(fz.rng.choice(valid)) for _ in range(n - n_valid)]
    fz.rng.shuffle(out)
    return valid, out


def receive_until(sock: socket.socket, mav, pred, timeout_s: float = 5.0):
    """The first message ``sock`` receives (parsed with ``mav``) for which ``pred`` holds, and
    where it came from; AssertionError after ``timeout_s`` (the socket needs a timeout set)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            continue
        m = next((m for m in mav.parse_buffer(data) or [] if pred(m)), None)
        if m is not None:
            return m, addr
    raise AssertionError(f"nothing that {getattr(pred, '__name__', 'the test')} wants within {timeout_s} s")
