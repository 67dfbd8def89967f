"""The built-in tilt-wing's region 1 across the stall break of the wing's slipstream strips (issue 22,
step 2; docs/controller.md, cause 3): the figures the robust region-1 gains are designed from.

    python bench/bench_corridor.py [--lo 3.0] [--hi 7.0]

Prints, along the corridor: the slipstream strips' stall margin (``tiltwing_ctrl.
slipstream_stall_margin``), the wing tilt, and the worst-case closed-loop abscissa (the largest real
part of a pole of ``A_j - B_j K_i`` over the design models ``j`` within ``robust_window_m_s`` of the
point ``i``) with each point's own LQR and with the shipped gains; then the margin of level trims at
5 m/s whatever the pitch (theta does not move the break).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    from sitl.control import tiltwing_ctrl as tc
    from vehicle_models import state as S
    from vehicle_models.tiltwing import Tiltwing

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lo", type=float, default=3.0, help="lowest speed shown, m/s")
    ap.add_argument("--hi", type=float, default=7.0, help="highest speed shown, m/s")
    a = ap.parse_args()
    st = tc.SETTINGS
    v = Tiltwing()
    cor, g = tc.build_tables(v)
    sp = cor["speed"]
    w = st["robust_window_m_s"]
    idx = [i for i in range(len(sp)) if a.lo - w - 1e-9 <= sp[i] <= a.hi + w + 1e-9 and sp[i] < st["U_raise_m_s"]]
    mods = {}
    for i in idx:
        A, B = tc._design_model(v, cor, i)
        mods[i] = {"long": (A[np.ix_(tc.LONG_Z, tc.LONG_Z)], B[np.ix_(tc.LONG_Z, tc.LONG_V2)]),
                   "lat": (A[np.ix_(tc.LAT_Z, tc.LAT_Z)], B[np.ix_(tc.LAT_Z, tc.LAT_V2)])}
    Q = {"long": tc._weights([tc.Z_NAMES[i] for i in tc.LONG_Z], st["max_long"], st),
         "lat": tc._weights([tc.Z_NAMES[i] for i in tc.LAT_Z], st["max_lat"], st)}
    v2 = {"long": tc.LONG_V2, "lat": tc.LAT_V2}
    print("| speed, m/s | wing tilt, deg | slipstream stall margin, deg | worst abscissa long, own / shipped, 1/s "
          "| worst abscissa lat, own / shipped, 1/s |")
    print("|---|---|---|---|---|")
    for i in idx:
        if not a.lo - 1e-9 <= sp[i] <= a.hi + 1e-9 or sp[i] < st["stage2_from_m_s"]:
            continue
        nb = [j for j in idx if abs(sp[j] - sp[i]) <= w + 1e-9]
        cells = []
        for name in ("long", "lat"):
            ms = [mods[j][name] for j in nb]
            own = tc._lqr_rows(*mods[i][name], Q[name], st, list(range(len(v2[name]))), v2[name])
            shipped = g["K_" + name][i]
            cells.append(" / ".join(f"{tc._worst_abscissa(ms, range(len(ms)), K):+.2f}" for K in (own, shipped)))
        m = math.degrees(tc.slipstream_stall_margin(v, cor["x"][i], cor["u"][i]))
        print(f"| {sp[i]:.1f} | {math.degrees(cor['x'][i, S.I_ACT0]):.1f} | {m:+.2f} | {cells[0]} | {cells[1]} |")
    tm = tc._TrimModel(v, st["altitude_m"])
    i5 = int(np.flatnonzero(sp == 5.0)[0])
    a0 = S.I_ACT0
    dc = math.radians(st["canard_start_deg"])
    print("\nlevel trims at 5.0 m/s, canard 5 deg, by pitch:")
    for sign in (-1.0, 1.0):
        y = [cor["x"][i5, a0], cor["x"][i5, a0 + 7], cor["x"][i5, a0 + 9]]
        for th in np.arange(0.0, 10.1, 2.0) * sign:
            y = tc._square_solve(tm, 5.0, math.radians(th), dc, y)
            z = (math.radians(th), y[0], dc, y[1], y[2])
            x, u = tm.set(5.0, *z)
            print(f"  theta {th:+5.1f} deg: wing tilt {math.degrees(y[0]):5.1f} deg, slipstream stall margin "
                  f"{math.degrees(tc.slipstream_stall_margin(v, x, u)):+.2f} deg, power {tm.power(5.0, *z):.0f} W")
    return 0


if __name__ == "__main__":
    sys.exit(main())
