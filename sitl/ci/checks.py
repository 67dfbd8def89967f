"""Pass/fail checks of a run, for every run kind (open loop, built-in, an external autopilot, the
built-in autopilot): ``[[assert]]`` tables in a scenario, judged on the log rows as they are
written (streaming: nothing is read back), each reported in ``summary.json`` with its figure, its
limit and its margin (how far inside the limit it stayed; negative when missed).

Kinds (times in simulated seconds; a window ``from_s``..``to_s`` defaults to the whole run):

* ``altitude_band``: ``min_m`` <= height (``-down_m``) <= ``max_m`` over the window;
* ``reach``: within ``radius_m`` of ``point_ned_m`` (N, E; D too if three numbers) at some time
  before ``by_s``;
* ``landed_within``: at the end of the run, at rest on the ground (vertical speed under 0.3 m/s and
  within 0.5 m of the lowest height seen) within ``radius_m`` of ``point_ne_m``;
* ``max_roll_deg``, ``max_pitch_deg``: ``|bank|``, ``|pitch - pitch_ref_deg|`` at most ``limit`` over the
  window, where the bank is the wing's span axis out of the horizontal, ``asin(y_B . d_N)``
  (``asin(sin(roll) cos(pitch))``: Euler's roll when level, and defined where Euler's is not, as
  for a tailsitter standing or hovering at 90 deg of pitch), and the pitch Euler's,
  ``asin(-x_B . d_N)``; ``max_rate_deg_s``: the body rate's norm;
* ``max_sideslip_deg``: ``|beta|`` while the airspeed is over 5 m/s;
* ``vtol_state``: the built-in autopilot's VTOL state (``FW``, ``MC``) reached before ``by_s``;
* ``energy_budget``: at most ``max_mAh`` drawn from the pack.

A run whose state goes non-finite fails by itself (exit 1), whatever the checks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from vehicle_models import ConfigError

# the figures a run's summary gives (under "source" or at the top) that the CI reports carry
SUMMARY_FIGURES = ("max_altitude_error_m", "altitude_lost_m", "max_sideslip_deg", "transition_time_s")
KINDS = ("altitude_band", "reach", "landed_within", "max_roll_deg", "max_pitch_deg", "max_rate_deg_s",
         "max_sideslip_deg", "vtol_state", "energy_budget")
KEYS = {"kind", "name", "from_s", "to_s", "min_m", "max_m", "point_ned_m", "point_ne_m", "radius_m", "by_s",
        "limit", "pitch_ref_deg", "state", "max_mAh"}
VTOL_CODES = {"TRANSITION_TO_FW": 1, "TRANSITION_TO_MC": 2, "MC": 3, "FW": 4}


@dataclass
class Check:
    """One ``[[assert]]``: its parameters; :meth:`update` per log row, :meth:`result` at the end."""
    kind: str
    spec: dict
    name: str = ""
    value: float | None = None
    ok: bool | None = None
    extra: dict = field(default_factory=dict)

    def window(self, t: float) -> bool:
        return self.spec.get("from_s", -math.inf) <= t <= self.spec.get("to_s", math.inf)


def parse_checks(raw, path) -> list[Check]:
    """The scenario's ``[[assert]]`` array, checked (one message naming the entry and key)."""
    if raw is None:
        return []
    if not isinstance(raw, list) or not all(isinstance(a, dict) for a in raw):
        raise ConfigError(path, "assert", "an array of tables ([[assert]])")
    out = []
    for i, a in enumerate(raw):
        where = f"assert[{i}]"
        for k in a:
            if k not in KEYS:
                raise ConfigError(path, f"{where}.{k}", f"a known key (one of {', '.join(sorted(KEYS))})")
        kind = a.get("kind")
        if kind not in KINDS:
            raise ConfigError(path, f"{where}.kind", f"one of {', '.join(KINDS)}, got {kind!r}")
        for k, v in a.items():
            if k in ("kind", "name", "state"):
                if not isinstance(v, str):
                    raise ConfigError(path, f"{where}.{k}", f"a string, got {v!r}")
            elif k in ("point_ned_m", "point_ne_m"):
                if not (isinstance(v, list) and len(v) in (2, 3) and all(
                        isinstance(e, (int, float)) and not isinstance(e, bool) and math.isfinite(e) for e in v)):
                    raise ConfigError(path, f"{where}.{k}", f"a list of 2 or 3 finite numbers, got {v!r}")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(path, f"{where}.{k}", f"a finite number, got {v!r}")
        need = {"altitude_band": ("min_m", "max_m"), "reach": ("point_ned_m", "radius_m", "by_s"),
                "landed_within": ("point_ne_m", "radius_m"), "max_roll_deg": ("limit",),
                "max_pitch_deg": ("limit",), "max_rate_deg_s": ("limit",), "max_sideslip_deg": ("limit",),
                "vtol_state": ("state", "by_s"), "energy_budget": ("max_mAh",)}[kind]
        for k in need:
            if k not in a:
                raise ConfigError(path, f"{where}.{k}", f"a value (needed by kind {kind!r})")
        if kind == "vtol_state" and a["state"] not in VTOL_CODES:
            raise ConfigError(path, f"{where}.state", f"one of {', '.join(VTOL_CODES)}, got {a['state']!r}")
        spec = {k: (list(map(float, v)) if isinstance(v, list) else v) for k, v in a.items() if k not in ("kind", "name")}
        out.append(Check(kind, spec, a.get("name") or _default_name(kind, spec)))
    return out


def _default_name(kind: str, s: dict) -> str:
    w = ""
    if "from_s" in s or "to_s" in s:
        w = f" from {s.get('from_s', 0):g} to {s.get('to_s', math.inf):g} s"
    names = {
        "altitude_band": lambda: f"height in {s['min_m']:g}..{s['max_m']:g} m{w}",
        "reach": lambda: f"within {s['radius_m']:g} m of {s['point_ned_m']} by {s['by_s']:g} s",
        "landed_within": lambda: f"landed within {s['radius_m']:g} m of {s['point_ne_m']}",
        "max_roll_deg": lambda: f"bank at most {s['limit']:g} deg{w}",
        "max_pitch_deg": lambda: f"pitch within {s['limit']:g} deg of {s.get('pitch_ref_deg', 0):g}{w}",
        "max_rate_deg_s": lambda: f"body rate at most {s['limit']:g} deg/s{w}",
        "max_sideslip_deg": lambda: f"sideslip at most {s['limit']:g} deg{w}",
        "vtol_state": lambda: f"VTOL state {s['state']} by {s['by_s']:g} s",
        "energy_budget": lambda: f"at most {s['max_mAh']:g} mAh drawn"}
    return names[kind]()


class CheckMonitor:
    """Feeds the checks from the log rows (``columns`` the log's) and reports them."""

    def __init__(self, checks: list[Check], columns: list[str], path):
        self.checks = checks
        self.c = {n: i for i, n in enumerate(columns)}
        if any(ch.kind == "vtol_state" for ch in checks) and "ap_vtol_state" not in self.c:
            raise ConfigError(path, "assert.kind", "vtol_state only where the built-in autopilot flies (its "
                                                   "ap_vtol_state column); a PX4 mission reports its own")
        self.t_last = 0.0
        self.rows = 0
        for ch in checks:
            ch.extra = {"best": math.inf, "worst": -math.inf, "lo": math.inf, "hi": -math.inf, "t_hit": None,
                        "end": None, "h_min": math.inf}

    def update(self, row: list[float]) -> None:
        c = self.c
        t = row[0]
        self.t_last = t
        self.rows += 1
        for ch in self.checks:
            s, e = ch.spec, ch.extra
            k = ch.kind
            if k == "altitude_band":
                if ch.window(t):
                    h = -row[c["down_m"]]
                    e["lo"], e["hi"] = min(e["lo"], h), max(e["hi"], h)
            elif k == "reach":
                if t <= s["by_s"] and e["t_hit"] is None:
                    p = s["point_ned_m"]
                    d2 = (row[c["north_m"]] - p[0]) ** 2 + (row[c["east_m"]] - p[1]) ** 2
                    if len(p) == 3:
                        d2 += (row[c["down_m"]] - p[2]) ** 2
                    d = math.sqrt(d2)
                    e["best"] = min(e["best"], d)
                    if d <= s["radius_m"]:
                        e["t_hit"] = t
            elif k == "landed_within":
                e["h_min"] = min(e["h_min"], -row[c["down_m"]])
                e["end"] = (row[c["north_m"]], row[c["east_m"]], -row[c["down_m"]], row[c["vd_m_s"]])
            elif k in ("max_roll_deg", "max_pitch_deg", "max_rate_deg_s", "max_sideslip_deg"):
                if not ch.window(t):
                    continue
                if k == "max_roll_deg":       # bank = asin(R_NB[2, 1]), R_NB[2, 1] = 2 (y z + w x)
                    qw, qx, qy, qz = row[c["qw"]], row[c["qx"]], row[c["qy"]], row[c["qz"]]
                    v = math.degrees(math.asin(max(-1.0, min(1.0, 2.0 * (qy * qz + qw * qx)))))
                    v = abs(v)
                elif k == "max_pitch_deg":
                    v = abs(row[c["pitch_deg"]] - s.get("pitch_ref_deg", 0.0))
                elif k == "max_rate_deg_s":
                    v = math.degrees(math.sqrt(row[c["p_rad_s"]] ** 2 + row[c["q_rad_s"]] ** 2 + row[c["r_rad_s"]] ** 2))
                else:
                    v = abs(row[c["beta_deg"]]) if row[c["airspeed_m_s"]] > 5.0 else 0.0
                e["worst"] = max(e["worst"], v)
            elif k == "vtol_state":
                if e["t_hit"] is None and t <= s["by_s"] and row[c["ap_vtol_state"]] == VTOL_CODES[s["state"]]:
                    e["t_hit"] = t
            elif k == "energy_budget":
                e["worst"] = max(e["worst"], row[c["charge_used_mAh"]])

    def results(self) -> list[dict]:
        out = []
        for ch in self.checks:
            s, e, k = ch.spec, ch.extra, ch.kind
            unit, limit = "m", None
            if k == "altitude_band":
                if e["lo"] == math.inf:
                    value, ok, margin, limit = None, False, None, [s["min_m"], s["max_m"]]
                else:
                    value = [round(e["lo"], 3), round(e["hi"], 3)]
                    margin = min(e["lo"] - s["min_m"], s["max_m"] - e["hi"])
                    ok, limit = margin >= 0.0, [s["min_m"], s["max_m"]]
            elif k == "reach":
                value = None if e["best"] == math.inf else round(e["best"], 3)
                ok = e["t_hit"] is not None
                limit = s["radius_m"]
                margin = None if value is None else s["radius_m"] - e["best"]
            elif k == "landed_within":
                end = e["end"]
                if end is None:
                    value, ok, margin = None, False, None
                else:
                    p = s["point_ne_m"]
                    d = math.hypot(end[0] - p[0], end[1] - p[1])
                    at_rest = abs(end[3]) < 0.3 and end[2] - e["h_min"] < 0.5
                    value, margin = round(d, 3), s["radius_m"] - d
                    ok = at_rest and d <= s["radius_m"]
                    if not at_rest:
                        ch.extra["detail"] = "not at rest on the ground at the end"
                limit = s["radius_m"]
            elif k in ("max_roll_deg", "max_pitch_deg", "max_rate_deg_s", "max_sideslip_deg", "energy_budget"):
                lim = s["max_mAh"] if k == "energy_budget" else s["limit"]
                value = None if e["worst"] == -math.inf else round(e["worst"], 3)
                ok = value is not None and e["worst"] <= lim
                margin = None if value is None else lim - e["worst"]
                limit = lim
                unit = {"max_rate_deg_s": "deg/s", "energy_budget": "mAh"}.get(k, "deg")
            else:                                   # vtol_state
                value = e["t_hit"]
                ok = value is not None
                margin = None if value is None else s["by_s"] - value
                limit, unit = s["by_s"], "s"
            out.append({"name": ch.name, "kind": k, "ok": bool(ok), "value": value, "limit": limit,
                        "margin": None if margin is None else round(margin, 3), "unit": unit,
                        **({"detail": ch.extra["detail"]} if ch.extra.get("detail") else {})})
        return out
