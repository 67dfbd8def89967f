"""The built-in controller in wind and turbulence (issue 22, step 2): each scenario in each weather,
a steady wind from several directions and seeds, judged by the weather's criteria.

    python bench/bench_weather.py [--cases NAME ...] [--weather light moderate severe] [--wind 8]
                                  [--dirs 8] [--seeds 1] [--workers 1] [--md FILE] [--keep DIR]
                                  [--tiltwing-set KEY=JSON ...]

A sample *passes* when the run completes (no fall: the state stays finite and the vehicle above
the ground), the transition completes where the scenario requires one, and the largest altitude
error is at most 5 m in light and 10 m in moderate turbulence (severe: no fall only).  The
scenario's own criteria are reported beside it (``criteria ok``).  The stall margin is the least
over the wing-borne part of the flight of the wing's and the fore surface's
(``stall_margin_*_deg`` in the log; :func:`_wingborne`): in hover and in a transit the wing is
stalled by design (the tilted wing's strips outside the slipstream, the tailsitter's wing in
hover), a margin the flight does not depend on.

``--tiltwing-set KEY=JSON`` changes a setting of the built-in tilt-wing's tables
(``sitl.control.tiltwing_ctrl.SETTINGS``; a new cache key), e.g. ``robust_abscissa_max=1e9`` keeps
every point's own LQR (the gains before issue 22's robust region 1).
``--md FILE`` writes the table (docs/controller.md quotes it through ``bench/docs_figures.py
--weather FILE``).
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CASES = {
    "tiltwing_0_30": "missions/tiltwing_transition_0_30.toml",
    "tiltwing_30_0": "missions/tiltwing_transition_30_0.toml",
    "tailsitter_hfh": "missions/tailsitter_hover_forward_hover.toml",
    "tiltwing_8_0": ("missions/tiltwing_transition_30_0.toml",       # the back transition's slow end
                     {"controller.speed_m_s": [[0.0, 8.0], [5.0, 0.0]], "duration_s": 70.0}),
    "tiltwing_3_8": ("missions/tiltwing_transition_0_30.toml",    # across the slipstream stall break
                     {"controller.speed_m_s": [[0.0, 3.0], [2.0, 8.0]], "duration_s": 45.0,
                      "criteria.paper_tolerance": None}),
    "tiltwing_hover": ("missions/tiltwing_transition_0_30.toml",
                       {"controller.speed_m_s": 0.0, "duration_s": 60.0, "criteria.paper_tolerance": None,
                        "criteria.require_transition": False}),
    "tailsitter_hover": ("missions/tailsitter_hover_forward_hover.toml",
                         {"controller.speed_m_s": 0.0, "duration_s": 60.0}),
}
LIMIT_M = {"calm": 5.0, "light": 5.0, "moderate": 10.0, "severe": None}
WINGBORNE_M_S = {"tiltwing": 16.7, "tailsitter": 12.0}


def _wingborne(r: dict) -> bool:
    """A log row in wing-borne flight, where the stall margin is one the flight depends on: the
    tilt-wing's reference on region 2 of its corridor (from 16.7 m/s), the tailsitter's on its
    wing-borne branch (from 12 m/s, not in a transit; its hover and back transit hold the wing
    stalled by design)."""
    if "U_ref_m_s" in r:
        return float(r["U_ref_m_s"]) >= WINGBORNE_M_S["tiltwing"]
    return float(r["ref_speed_m_s"]) >= WINGBORNE_M_S["tailsitter"] and float(r["in_transit"]) == 0.0


def _overrides(case: str, weather: str, wind: float, heading_deg: float, seed: int) -> tuple[str, dict]:
    spec = CASES[case]
    path, ov = (spec, {}) if isinstance(spec, str) else (spec[0], dict(spec[1]))
    ov = {k: v for k, v in ov.items()}
    ov["seed"] = seed
    a = math.radians(heading_deg)          # the wind blows FROM heading_deg
    ov["environment.wind_ned_m_s"] = [round(-wind * math.cos(a), 6), round(-wind * math.sin(a), 6), 0.0]
    if weather != "calm":
        ov["environment.turbulence"] = {"intensity": weather}
    return path, ov


def run_one(job: tuple) -> dict:
    from sitl.runner import run_scenario
    from sitl.scenario import load_scenario
    case, weather, wind, hdg, seed, keep = job
    path, ov = _overrides(case, weather, wind, hdg, seed)
    drop = [k for k, v in ov.items() if v is None]
    raw_ov = {k: v for k, v in ov.items() if v is not None}
    import tomllib
    raw = tomllib.loads((ROOT / path).read_text())
    for k in drop:                              # remove a criterion for this derived case (hover)
        parts = k.split(".")
        raw.get(parts[0], {}).pop(parts[1], None)
    from sitl.scenario import parse_with_overrides
    sc = parse_with_overrides(raw, ROOT / path, raw_ov, "bench_weather")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(keep) / f"{case}-{weather}-{wind:g}-{hdg:g}-{seed}" if keep else Path(tmp)
        res = run_scenario(sc, out)
        s = res.summary
        st = s.get("source", {})
        with open(out / "log.csv") as f:
            rows = list(csv.DictReader(f))
    mw = mf = math.inf
    min_alt = math.inf
    for r in rows:
        min_alt = min(min_alt, -float(r["down_m"]))
        if _wingborne(r):
            mw = min(mw, float(r["stall_margin_wing_deg"]))
            mf = min(mf, float(r["stall_margin_fore_deg"]))
    err = st.get("max_altitude_error_m")
    fell = res.exit_code != 0 and not s.get("criteria_failed") or min_alt < 1.0 or not s.get("simulated_s") \
        or s.get("simulated_s", 0) < sc.duration_s - 1e-6
    need_tr = sc.criteria.require_transition
    tr = st.get("transition_complete", st.get("transition_time_s") is not None)
    lim = LIMIT_M[weather]
    ok = not fell and (not need_tr or bool(tr)) and (lim is None or (err is not None and err <= lim))
    return {"case": case, "weather": weather, "wind": wind, "dir": hdg, "seed": seed, "ok": ok, "fell": bool(fell),
            "err": err, "lost": st.get("altitude_lost_m"), "transition": bool(tr) if need_tr else None,
            "margin_wing": mw, "margin_fore": mf, "min_alt": min_alt, "criteria_ok": bool(s.get("ok")),
            "criteria_failed": "; ".join(s.get("criteria_failed", [])) or s.get("message", "")}


def _tiltwing_settings(sets: list[str]) -> None:
    """Apply ``KEY=JSON`` items to the tilt-wing controller's SETTINGS (in each worker)."""
    import json
    from sitl.control import tiltwing_ctrl
    for item in sets:
        k, _, v = item.partition("=")
        if k not in tiltwing_ctrl.SETTINGS:
            raise SystemExit(f"--tiltwing-set: no setting {k!r}")
        tiltwing_ctrl.SETTINGS[k] = json.loads(v)


def table(results: list[dict]) -> str:
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((r["case"], r["weather"], r["wind"]), []).append(r)
    lines = ["| case | weather | wind, m/s | samples | pass | falls | transition done | max altitude error, m | "
             "min stall margin wing / fore, deg |", "|---|---|---|---|---|---|---|---|---|"]
    for (case, weather, wind), rs in groups.items():
        n = len(rs)
        tr = [r["transition"] for r in rs if r["transition"] is not None]
        errs = [r["err"] for r in rs if r["err"] is not None]
        mw = min(r["margin_wing"] for r in rs)
        mf = min(r["margin_fore"] for r in rs)
        lim = LIMIT_M[weather]
        lines.append(f"| {case} | {weather}{'' if lim is None else f' (<= {lim:g} m)'} | {wind:g} | {n} | "
                     f"{sum(r['ok'] for r in rs)} | {sum(r['fell'] for r in rs)} | "
                     f"{'-' if not tr else f'{sum(tr)}/{len(tr)}'} | {max(errs):.2f} | "
                     f"{'-' if math.isinf(mw) else f'{mw:.1f}'} / {'-' if math.isinf(mf) else f'{mf:.1f}'} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--weather", nargs="+", default=["light", "moderate", "severe"], choices=list(LIMIT_M))
    ap.add_argument("--wind", type=float, nargs="+", default=[8.0], help="steady wind speeds, m/s")
    ap.add_argument("--dirs", type=int, default=8, help="wind directions, evenly spread (from north)")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--md", type=Path, help="write the table to this file")
    ap.add_argument("--keep", help="keep each run's log under this directory")
    ap.add_argument("--verbose", action="store_true", help="a line per sample")
    ap.add_argument("--tiltwing-set", action="append", default=[], metavar="KEY=JSON",
                    help="a tilt-wing controller setting for these runs (e.g. robust_abscissa_max=1e9)")
    a = ap.parse_args()
    _tiltwing_settings(a.tiltwing_set)
    jobs = [(c, w, v, 360.0 * k / a.dirs, s, a.keep) for c in a.cases for w in a.weather for v in a.wind
            for k in range(a.dirs if v > 0 else 1) for s in range(a.seeds)]
    with ProcessPoolExecutor(a.workers, initializer=_tiltwing_settings, initargs=(a.tiltwing_set,)) as ex:
        results = list(ex.map(run_one, jobs))
    if a.verbose:
        for r in results:
            print(f"{r['case']:16s} {r['weather']:8s} {r['wind']:4g} {r['dir']:5.0f} {r['seed']} ok={r['ok']!s:5s} "
                  f"fell={r['fell']!s:5s} err={r['err'] if r['err'] is None else round(r['err'], 2)} "
                  f"lost={r['lost'] if r['lost'] is None else round(r['lost'], 2)} tr={r['transition']} "
                  f"mw={r['margin_wing']:.1f} mf={r['margin_fore']:.1f} minalt={r['min_alt']:.1f} | "
                  f"{r['criteria_failed']}")
    t = table(results)
    print(t)
    if a.md:
        a.md.write_text(t + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
