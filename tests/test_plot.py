"""`vtol-sitl plot DIR` writes real PNG figures from a run directory."""
from __future__ import annotations

import pytest

pytest.importorskip("matplotlib")

from sitl.plot import plot_run  # noqa: E402
from sitl.runner import run_scenario  # noqa: E402
from sitl.scenario import parse_scenario  # noqa: E402
from vehicle_models.errors import ConfigError  # noqa: E402


def test_plot_run_writes_pngs(tmp_path):
    sc = parse_scenario({"vehicle": "tailsitter", "duration_s": 0.5,
                         "controller": {"commands": {"motor_left": 0.6, "motor_right": 0.6}}},
                        tmp_path / "s.toml")
    assert run_scenario(sc, tmp_path / "run").exit_code == 0
    (tmp_path / "run" / "corridor.csv").write_text("speed_m_s,pitch_deg\n0,90\n10,20\n20,5\n")
    paths = plot_run(tmp_path / "run")
    names = {p.name for p in paths}
    assert {"states.png", "actuators.png", "commands.png", "corridor.png"} <= names
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_plot_missing_log_is_a_user_error(tmp_path):
    with pytest.raises(ConfigError, match="log.csv"):
        plot_run(tmp_path)


def test_an_empty_log_is_a_user_error_not_empty_axes(tmp_path):
    (tmp_path / "log.csv").write_text("t_s,north_m\n")
    with pytest.raises(ConfigError, match="at least two rows"):
        plot_run(tmp_path)


def test_a_long_log_is_read_strided_to_at_most_max_points(tmp_path):
    from sitl.plot import MAX_POINTS, read_csv
    n = 3 * MAX_POINTS + 7
    with open(tmp_path / "log.csv", "w") as f:
        f.write("t_s,x\n")
        for k in range(n):
            f.write(f"{k * 0.01:.2f},{k}\n")
    d = read_csv(tmp_path / "log.csv", MAX_POINTS)
    assert len(d["x"]) <= MAX_POINTS + 1 and d["x"][0] == 0 and d["x"][-1] == n - 1   # first and last kept
    assert all(b > a for a, b in zip(d["x"], d["x"][1:]))


def test_a_constant_signal_gets_a_readable_range(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from sitl.plot import _sane_limits
    fig, ax = plt.subplots()
    ax.plot([0, 1], [5.0, 5.0 + 1e-14])
    _sane_limits(ax, [np.array([5.0, 5.0 + 1e-14])])
    lo, hi = ax.get_ylim()
    assert hi - lo >= 0.25 and lo < 5.0 < hi          # ±5 % of the value, not ±1e-14
    plt.close(fig)


def test_a_rerun_leaves_no_earlier_figure_or_corridor(tmp_path):
    sc = parse_scenario({"vehicle": "tailsitter", "duration_s": 0.5,
                         "controller": {"commands": {"motor_left": 0.6, "motor_right": 0.6}}},
                        tmp_path / "s.toml")
    run = tmp_path / "run"
    assert run_scenario(sc, run).exit_code == 0
    (run / "corridor.csv").write_text("speed_m_s,pitch_deg\n0,90\n10,20\n")    # as a built-in run leaves it
    plot_run(run)
    assert (run / "corridor.png").exists()
    (run / "notes.txt").write_text("mine")
    assert run_scenario(sc, run).exit_code == 0                    # an open-loop run has no corridor
    assert not (run / "corridor.csv").exists() and not (run / "states.png").exists()
    assert (run / "notes.txt").read_text() == "mine"                # what the run did not write stays
    names = {p.name for p in plot_run(run)}
    assert "corridor.png" not in names and "states.png" in names
