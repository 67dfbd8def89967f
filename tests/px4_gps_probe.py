"""A flight script for tests/test_px4_sitl.py: what PX4 reports of its GPS while the bridge's GPS
fault acts (pymavlink on the MAVSDK port, URL as argv[1]).  It waits for a 3D fix, then for the fix
to be lost (GPS_RAW_INT fix_type 0: PX4's sensor_gps went stale) and to come back, noting PX4's
boot time (``time_boot_ms`` of its streams; lockstep: simulated) of each, prints them as one JSON line and exits 0 if
it saw all three within its wall-time bound, 1 otherwise."""
import json
import sys
import time

from pymavlink import mavutil


def main() -> int:
    url = sys.argv[1].replace("udpin://", "udpin:")
    conn = mavutil.mavlink_connection(url, source_system=245)
    seen = {"fix_s": None, "lost_s": None, "back_s": None}
    boot_s, last_fix_s, asked = 0.0, None, False
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and seen["back_s"] is None:
        m = conn.recv_match(blocking=True, timeout=1.0)
        if m is None:
            continue
        t = m.get_type()
        if t == "HEARTBEAT" and not asked:
            conn.mav.request_data_stream_send(1, 1, 0, 10, 1)
            asked = True
        if hasattr(m, "time_boot_ms"):          # ATTITUDE and the others: PX4's clock, at 10 Hz and more
            boot_s = max(boot_s, m.time_boot_ms * 1e-3)
        if t == "GPS_RAW_INT":
            if m.fix_type >= 3:
                last_fix_s = m.time_usec * 1e-6
                if seen["fix_s"] is None:
                    seen["fix_s"] = last_fix_s
                elif seen["lost_s"] is not None:
                    seen["back_s"] = last_fix_s
            elif seen["fix_s"] is not None and seen["lost_s"] is None:
                seen["lost_s"] = boot_s
                seen["last_fix_s"] = last_fix_s
    print(json.dumps(seen), flush=True)
    return 0 if seen["back_s"] is not None else 1


if __name__ == "__main__":
    sys.exit(main())
