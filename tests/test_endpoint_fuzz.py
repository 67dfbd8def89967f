"""A bounded, seeded fuzz of the built-in endpoint while the vehicle hovers (issue 27): valid-CRC
frames of every common message with random fields, corrupted and random datagrams, adversarial
commands (NaN, inf, huge, INT32_MAX/MIN) and mission and parameter sequences, from one
``random.Random``.  The vehicle keeps its hover, every valid frame is parsed (none lost: a PING
after every 100 datagrams is answered before more are sent, so the socket never overflows), no
handler raises, and afterwards the process sends heartbeats and answers a parameter read, with its
memory bounded.  The 100k-frame version is ``bench/bench_fuzz.py``.
"""
from __future__ import annotations

import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl.autopilot.endpoint import CommandServer  # noqa: E402
from sitl.autopilot.fuzz import Fuzzer, hover_traffic  # noqa: E402
from test_autopilot import HOLD_MODE  # noqa: E402
from test_endpoint import _param_read, _rss_bytes, flying  # noqa: E402,F401

SEED = 27
DATAGRAMS = 30_000


def test_seeded_fuzz_leaves_the_hover_and_the_process_untouched(flying):
    g = flying
    valid, frames = hover_traffic(Fuzzer(SEED), (1, 1), DATAGRAMS, CommandServer.KNOWN)
    n_valid = len(valid)
    hover = (float(g.x[0]), float(g.x[1]), float(-g.x[2]))
    rss0 = _rss_bytes()
    received0 = g.ep.link.received
    t0 = time.monotonic()
    pings = 0
    for k in range(0, len(frames), 100):
        for d in frames[k:k + 100]:
            g.raw(d)
        g.send(mavlink.MAVLink_ping_message(k, pings, 0, 0))
        g.expect("PING", lambda m, s=pings: m.seq == s, timeout_s=10.0)      # all before it handled
        pings += 1
        g.inbox.clear()
    wall = time.monotonic() - t0
    st = g.ep.stats()
    assert st["handler_error_count"] == 0, st["handler_errors"]
    assert g.ep.link.received - received0 >= n_valid + pings          # every valid frame parsed
    # the hover held: where it was, armed, in hover flight
    g.wait_sim(g.t_sim + 2.0)
    gd = g.ap.guidance
    assert gd.armed and gd.landed == "IN_AIR" and gd.vtol == "MC" and gd.mode == "HOLD"
    assert math.hypot(g.x[0] - hover[0], g.x[1] - hover[1]) < 1.5 and abs(-g.x[2] - hover[2]) < 1.0
    # the process: heartbeats (their default rate restored, should a frame have turned them off);
    # the acks of the fuzz's last commands (sent at the step after the PING's reply) read first
    g.send(mavlink.MAVLink_ping_message(0, pings, 0, 0))
    g.expect("PING", lambda m: m.seq == pings, timeout_s=10.0)
    g.inbox.clear()
    assert g.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0.0).result == mavlink.MAV_RESULT_ACCEPTED
    assert g.expect("HEARTBEAT", timeout_s=5.0).custom_mode == HOLD_MODE
    assert _param_read(g, "MIS_TAKEOFF_ALT").param_value == g.params["MIS_TAKEOFF_ALT"]
    assert _rss_bytes() - rss0 < 40_000_000
    assert wall < 45.0, wall
