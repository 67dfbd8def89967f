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
