"""``vtol-sitl plot DIR``: PNG figures of a run directory (matplotlib, the ``plot`` extra).

From ``DIR/log.csv``: flight states (speed, altitude, attitude, rates, alpha/beta, energy),
actuator states (one panel each, in their physical units) and commands (grouped by range), and,
when the controller logged them, the scheduler's cost functions ``eps1..eps6`` with ``U_index``
(as the paper's Figs. 10-15).  From ``DIR/corridor.csv`` (written by the built-in controller): the
trim corridor against speed (the paper's Fig. 4).  Every figure is titled with the scenario and
the vehicle (from ``summary.json``), legends sit beside the data, and an axis whose data is
constant shows a sane range instead of round-off noise.

A long log is read in one pass, keeping every k-th row so that at most :data:`MAX_POINTS` rows
are plotted (a 1e5 s run needs no more memory than a 1000 s one).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from vehicle_models.errors import ConfigError

MAX_POINTS = 20_000
PLOTS = ("states.png", "actuators.png", "commands.png", "scheduler.png", "corridor.png")


def read_csv(path: Path, max_rows: int | None = None) -> dict[str, np.ndarray]:
    """Columns of a CSV with a header row; at most ``max_rows`` rows, evenly strided (and the last)."""
    with open(path, newline="") as f:
        header = f.readline().strip()
        if not header:
            raise ConfigError(path, "", "a CSV file with a header row")
        names = header.split(",")
        stride = 1
        if max_rows is not None:
            n = sum(1 for _ in f)
            stride = max(1, math.ceil(n / max_rows))
            f.seek(0)
            f.readline()
        rows, last = [], None
        for k, line in enumerate(f):
            last = line
            if k % stride == 0:
                rows.append(line)
        if last is not None and rows and rows[-1] is not last:
            rows.append(last)
    try:
        data = np.array([[float(v) for v in r.split(",")] for r in rows]) if rows else np.zeros((0, len(names)))
    except ValueError:
        raise ConfigError(path, "", "numbers under the header row") from None
    if data.ndim != 2 or data.shape[1] != len(names):
        raise ConfigError(path, "", f"{len(names)} numbers on every row")
    return {name: data[:, i] for i, name in enumerate(names)}


def _sane_limits(ax, values: list[np.ndarray]) -> None:
    """A constant signal plots as a flat line in a readable range, not as ±1e-14 of noise."""
    v = np.concatenate([x[np.isfinite(x)] for x in values]) if values else np.zeros(0)
    if v.size == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    span_min = max(1e-3, 0.05 * max(abs(lo), abs(hi)))
    if hi - lo < span_min:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - span_min, mid + span_min)


def _figure(panels: list[tuple[str, list[str]]], t: np.ndarray, d: dict[str, np.ndarray], title: str,
            path: Path, xlabel: str = "t, s") -> Path | None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(label, [c for c in cols if c in d]) for label, cols in panels]
    panels = [(label, cols) for label, cols in panels if cols]
    if not panels:
        return None
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 1.2 + 1.9 * len(panels)), sharex=True, squeeze=False,
                             layout="constrained")
    for ax, (label, cols) in zip(axes[:, 0], panels):
        for c in cols:
            ax.plot(t, d[c], label=c, lw=1.0)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        _sane_limits(ax, [d[c] for c in cols])
        if len(cols) > 1:
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    axes[-1, 0].set_xlabel(xlabel)
    fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _run_title(run_dir: Path) -> tuple[str, dict[str, str]]:
    """``scenario (vehicle, seed)`` and the actuators' units, from the run's summary.json."""
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return run_dir.name, {}
    name = Path(str(s.get("scenario", run_dir.name))).stem
    return f"{name} ({s.get('vehicle', '?')}, seed {s.get('seed', '?')})", s.get("actuator_units", {})


def plot_run(run_dir: str | Path) -> list[Path]:
    """Write the PNGs for ``run_dir``; return their paths."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ConfigError("matplotlib", "", "matplotlib installed: pip install -e '.[plot]'") from None
    run_dir = Path(run_dir)
    log = run_dir / "log.csv"
    if not log.is_file():
        raise ConfigError(log, "", "a run directory with log.csv (from vtol-sitl run)")
    d = read_csv(log, MAX_POINTS)
    if "t_s" not in d or len(d["t_s"]) < 2:
        raise ConfigError(log, "", "a log with at least two rows (this run logged nothing to plot)")
    for name in PLOTS:
        (run_dir / name).unlink(missing_ok=True)      # no figure of an earlier run is left beside these
    title, units = _run_title(run_dir)
    t = d["t_s"]
    d["altitude_m"] = -d["down_m"]
    d["horizontal_speed_m_s"] = np.hypot(d["vn_m_s"], d["ve_m_s"])
    out: list[Path | None] = []
    states = [("speed, m/s", ["airspeed_m_s", "horizontal_speed_m_s", "U_ref_m_s", "ref_speed_m_s"]),
              ("altitude, m", ["altitude_m", "ref_altitude_m"]),
              ("attitude, deg", ["roll_deg", "pitch_deg", "yaw_deg"]),
              ("rates, rad/s", ["p_rad_s", "q_rad_s", "r_rad_s"]),
              ("alpha, beta, deg", ["alpha_deg", "beta_deg"]),
              ("battery, V", ["battery_V"]),
              ("charge used, mAh", ["charge_used_mAh"])]
    out.append(_figure(states, t, d, f"{title}: flight states", run_dir / "states.png"))
    acts = [c for c in d if c.startswith("act_")]
    panels = [(f"{c[4:]}, {units[c[4:]]}" if c[4:] in units else c[4:], [c]) for c in acts]
    out.append(_figure(panels, t, d, f"{title}: actuator states", run_dir / "actuators.png"))
    cmds = [c for c in d if c.startswith("cmd_")]
    motors = [c for c in cmds if "motor" in c]
    groups = [("motors, 0..1", motors), ("surfaces and tilts, -1..1", [c for c in cmds if c not in motors])]
    out.append(_figure(groups, t, d, f"{title}: commands (normalised)", run_dir / "commands.png"))
    eps = [(f"eps{i}", [f"eps{i}"]) for i in range(1, 7)] + [("U_index", ["U_index"])]
    out.append(_figure(eps, t, d, f"{title}: scheduler cost functions", run_dir / "scheduler.png"))
    corridor = run_dir / "corridor.csv"
    if corridor.is_file():
        c = read_csv(corridor)
        speed = c.get("speed_m_s")
        if speed is not None:
            # leave out what the trim does not use (e.g. the tilt-wing's flap and elevator)
            panels = [(k, [k]) for k in c if k != "speed_m_s" and np.any(c[k] != 0.0)]
            out.append(_figure(panels, speed, c, f"{title}: trim corridor", run_dir / "corridor.png",
                               xlabel="reference speed, m/s"))
    return [p for p in out if p is not None]
