"""What a command says while it gets ready: on a terminal only, never in CI or with --quiet."""
import io
import sys

import pytest

from sitl import status


def test_status_lines_only_when_enabled(monkeypatch):
    buf = io.StringIO()
    monkeypatch.setattr(sys, "stderr", buf)
    status.enable(False)
    status.say("compiling")
    status.progress("gains", 3, 10)
    status.done()
    assert buf.getvalue() == ""
    status.enable(True)
    try:
        status.say("compiling the tailsitter's physics")
        status.progress("tailsitter LQR gains", 10, 10)
        status.done()
    finally:
        status.enable(False)
    out = buf.getvalue()
    assert "compiling the tailsitter's physics" in out and "10 of 10" in out and out.endswith("\r\x1b[K")


def test_interactive_means_a_terminal_outside_ci(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True
    monkeypatch.setattr(sys, "stderr", Tty())
    monkeypatch.delenv("CI", raising=False)
    assert status.interactive() and not status.interactive(quiet=True)
    monkeypatch.setenv("CI", "true")
    assert not status.interactive()
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    monkeypatch.delenv("CI")
    assert not status.interactive()


def test_a_huge_log_is_warned_about_before_the_run(tmp_path):
    from sitl.runner import run_scenario
    from sitl.scenario import parse_scenario
    sc = parse_scenario({"vehicle": "tailsitter", "duration_s": 1e5, "log_rate_hz": 1000, "physics_rate_hz": 1000,
                         "controller": {"commands": {"motor_left": 0.0, "motor_right": 0.0}},
                         "initial": {"on_ground": True, "position_ned_m": [0.0, 0.0, 0.0],
                                     "euler_deg": [0.0, 90.0, 0.0]}}, tmp_path / "s.toml")
    said = []

    class Stop(Exception):
        pass

    def warn(msg):
        said.append(msg)
        raise Stop        # the warning comes before anything is written: stop the test there
    with pytest.raises(Stop):
        run_scenario(sc, tmp_path / "o", warn=warn)
    assert said and "GB" in said[0] and "log_rate_hz" in said[0]
    assert not (tmp_path / "o" / "log.csv").exists()
