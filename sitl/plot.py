"""``vtol-sitl plot DIR``: PNG figures of a run directory (matplotlib, the ``plot`` extra).

From ``DIR/log.csv``: flight states (speed, altitude, attitude, rates, alpha/beta), actuator
states and commands, and, when the controller logged them, the scheduler's cost functions
``eps1..eps6`` with ``U_index`` (as the paper's Figs. 10-15).  From ``DIR/corridor.csv`` (written
by the built-in controller): the trim corridor against speed (the paper's Fig. 4).
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from vehicle_models.errors import ConfigError


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ConfigError(path, "", "a CSV file with a header row")
    header, body = rows[0], rows[1:]
    data = np.array([[float(v) for v in r] for r in body]) if body else np.zeros((0, len(header)))
    return {name: data[:, i] for i, name in enumerate(header)}


def _figure(panels: list[tuple[str, list[str]]], t: np.ndarray, d: dict[str, np.ndarray],
            title: str, path: Path, xlabel: str = "t, s") -> Path | None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(label, [c for c in cols if c in d]) for label, cols in panels]
    panels = [(label, cols) for label, cols in panels if cols]
    if not panels:
        return None
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.1 * len(panels)), sharex=True, squeeze=False)
    for ax, (label, cols) in zip(axes[:, 0], panels):
        for c in cols:
            ax.plot(t, d[c], label=c, lw=1.0)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=min(len(cols), 4))
    axes[-1, 0].set_xlabel(xlabel)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    d = read_csv(log)
    t = d["t_s"]
    d["altitude_m"] = -d["down_m"]
    d["horizontal_speed_m_s"] = np.hypot(d["vn_m_s"], d["ve_m_s"])
    out: list[Path] = []
    states = [("speed, m/s", ["airspeed_m_s", "horizontal_speed_m_s", "U_ref_m_s", "ref_speed_m_s"]),
              ("altitude, m", ["altitude_m", "ref_altitude_m"]),
              ("attitude, deg", ["roll_deg", "pitch_deg", "yaw_deg"]),
              ("rates, rad/s", ["p_rad_s", "q_rad_s", "r_rad_s"]),
              ("alpha, beta, deg", ["alpha_deg", "beta_deg"]),
              ("energy, mAh", ["energy_mAh"])]
    out.append(_figure(states, t, d, "flight states", run_dir / "states.png"))
    acts = [c for c in d if c.startswith("act_")]
    cmds = [c for c in d if c.startswith("cmd_")]
    ctrl = [(c[4:], [c]) for c in acts]
    out.append(_figure(ctrl, t, d, "actuator states (physical units)", run_dir / "actuators.png"))
    out.append(_figure([("command", cmds)], t, d, "commands (normalised)", run_dir / "commands.png"))
    eps = [(f"eps{i}", [f"eps{i}"]) for i in range(1, 7)] + [("U_index", ["U_index"])]
    out.append(_figure(eps, t, d, "scheduler cost functions", run_dir / "scheduler.png"))
    corridor = run_dir / "corridor.csv"
    if corridor.is_file():
        c = read_csv(corridor)
        speed = c.get("speed_m_s")
        if speed is not None:
            # leave out what the trim does not use (e.g. the tilt-wing's flap and elevator)
            panels = [(k, [k]) for k in c if k != "speed_m_s" and np.any(c[k] != 0.0)]
            out.append(_figure(panels, speed, c, "trim corridor", run_dir / "corridor.png",
                               xlabel="reference speed, m/s"))
    return [p for p in out if p is not None]
