"""An internal error (a bug in a controller, the guidance, the runner) ends a run or a flight as a
failure in ``summary.json``, named, with exit code 1 (docs/usage.md) and its traceback in
``error.log``; never as ``ok: true`` / "completed" (issue 27: the runner's ``finally`` once wrote
a success for any unexpected exception)."""
from __future__ import annotations

import json

import numpy as np
from ports import free_instance

from sitl.controllers import OpenLoop
from sitl.runner import run_scenario
from sitl.scenario import parse_scenario
from vehicle_models import load_vehicle


class _Broken(OpenLoop):
    """An open-loop source whose update raises once the clock passes ``t_fail_s``: a controller bug."""
    period_steps = 10

    def __init__(self, u: np.ndarray, t_fail_s: float):
        super().__init__(u)
        self.t_fail_s = t_fail_s

    def update(self, t_us: int, x: np.ndarray) -> np.ndarray:
        if t_us * 1e-6 >= self.t_fail_s:
            raise ZeroDivisionError("the controller divided by zero")
        return super().update(t_us, x)


def test_a_controller_raising_fails_the_run_named_with_its_traceback_kept(tmp_path):
    sc = parse_scenario({"vehicle": "tailsitter", "controller": {"kind": "open_loop"}, "duration_s": 1.0},
                        tmp_path / "s.toml")
    v = load_vehicle("tailsitter")
    x = v.initial_state((0.0, 0.0, -50.0), (1.0, 0.0, 0.0, 0.0))
    res = run_scenario(sc, tmp_path / "out", built=(v, x, _Broken(np.zeros(len(v.actuators)), 0.3)))
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert res.exit_code == 1 and s["exit_code"] == 1 and s["ok"] is False
    assert "internal error" in s["message"] and "ZeroDivisionError: the controller divided by zero" in s["message"]
    assert 0.29 <= s["simulated_s"] < 0.35                  # where it stopped, not the scenario's duration
    log = (tmp_path / "out" / "error.log").read_text()
    assert "Traceback" in log and "def update" not in log and "_Broken" not in s["message"]
    assert "test_internal_errors.py" in log                 # the frame that raised is in the log, not the summary


def test_a_guidance_error_in_a_builtin_flight_fails_the_flight_with_its_block(tmp_path, monkeypatch, capsys):
    from sitl.autopilot import guidance
    from sitl.fly import FlyOptions, fly

    step = guidance.Guidance.step

    def broken(self, st):
        if st.t > 1.0:
            raise ValueError("cannot convert float NaN to integer")
        return step(self, st)
    monkeypatch.setattr(guidance.Guidance, "step", broken)
    out = tmp_path / "fly"
    code = fly(FlyOptions(vehicle="tailsitter", autopilot="builtin", max_speed=True, duration_s=5.0,
                          instance=free_instance(14540, range(3, 10), "0.0.0.0"), out=out, quiet=True))
    s = json.loads((out / "summary.json").read_text())
    assert code == 1 and s["exit_code"] == 1 and s["ok"] is False
    assert "ValueError: cannot convert float NaN to integer" in s["message"]
    assert s["flight"]["autopilot"] == "builtin"            # the flight's block is written too
    assert s["simulated_s"] < 1.5
    err = capsys.readouterr().err
    assert err.count("ValueError") == 1 and "Traceback" not in err      # one line, the traceback in the log
    assert "Traceback" in (out / "error.log").read_text()
