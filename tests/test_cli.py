"""`vtol-sitl run`: outputs, exit codes, messages for bad input, determinism."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.cli import main

REPO = Path(__file__).resolve().parents[1]
TAILSITTER_TOML = REPO / "vehicle_models" / "tailsitter.toml"

GOOD = """
vehicle = "tailsitter"
duration_s = 1.0
physics_rate_hz = 1000
log_rate_hz = 50
seed = 3
[environment]
wind_ned_m_s = [1.0, -2.0, 0.0]
[initial]
position_ned_m = [0.0, 0.0, -50.0]
euler_deg = [5.0, 80.0, 10.0]
velocity_ned_m_s = [3.0, 0.0, 0.0]
rates_frd_rad_s = [0.1, -0.2, 0.3]
[controller]
kind = "open_loop"
commands = { motor_left = 0.6, motor_right = 0.55, elevon_left = 0.2, elevon_right = -0.1 }
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_run_writes_log_and_summary(tmp_path, capsys):
    sc = write(tmp_path, GOOD)
    code, out, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    header = (tmp_path / "o" / "log.csv").read_text().splitlines()[0].split(",")
    for col in ("t_s north_m east_m down_m vn_m_s ve_m_s vd_m_s qw qx qy qz roll_deg pitch_deg "
                "yaw_deg p_rad_s q_rad_s r_rad_s airspeed_m_s alpha_deg cg_north_m cg_east_m "
                "cg_down_m charge_used_mAh energy_J battery_V battery_A act_motor_left act_motor_right act_elevon_left "
                "act_elevon_right").split():
        assert col in header
    rows = (tmp_path / "o" / "log.csv").read_text().splitlines()[1:]
    assert len(rows) == 51                       # 0, 0.02, ..., 1.0 s at 50 Hz
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["ok"] is True and s["steps"] == 1000 and s["simulated_s"] == pytest.approx(1.0)
    assert s["battery"]["charge_used_mAh"] > 0 and not s["battery"]["empty"] and s["real_time_factor"] > 0 and s["wall_time_s"] > 0
    assert s["final"]["t_s"] == pytest.approx(1.0)
    assert "real time" in out


def test_same_seed_gives_byte_identical_log(tmp_path, capsys):
    sc = write(tmp_path, GOOD)
    for d in ("a", "b"):
        assert run_cli(["run", str(sc), "--out", str(tmp_path / d), "--quiet"], capsys)[0] == 0
    a = (tmp_path / "a" / "log.csv").read_bytes()
    assert a == (tmp_path / "b" / "log.csv").read_bytes()
    # and the log really depends on the inputs (a different command changes it)
    sc2 = write(tmp_path, GOOD.replace("motor_right = 0.55", "motor_right = 0.56"), "s2.toml")
    assert run_cli(["run", str(sc2), "--out", str(tmp_path / "c"), "--quiet"], capsys)[0] == 0
    assert a != (tmp_path / "c" / "log.csv").read_bytes()


@pytest.mark.parametrize("edit, key, expected", [
    (("duration_s = 1.0", "duraton_s = 1.0"), "duraton_s", "a known key"),
    (("duration_s = 1.0", 'duration_s = "long"'), "duration_s", "a finite number"),
    (("duration_s = 1.0", "duration_s = -1.0"), "duration_s", "a number > 0"),
    (('vehicle = "tailsitter"', 'vehicle = "bicycle"'), "vehicle", "a built-in vehicle"),
    (("motor_left = 0.6", "motor_lefft = 0.6"), "controller.commands.motor_lefft", "an actuator of this vehicle"),
    (("motor_left = 0.6", "motor_left = 1.5"), "controller.commands.motor_left", "a command in [0, 1]"),
    (("elevon_left = 0.2", "elevon_left = -2"), "controller.commands.elevon_left", "a command in [-1, 1]"),
    (("physics_rate_hz = 1000", "physics_rate_hz = 999"), "physics_rate_hz", "divides 1000000"),
    (("log_rate_hz = 50", "log_rate_hz = 30"), "log_rate_hz", "a divisor of physics_rate_hz"),
    (("euler_deg = [5.0, 80.0, 10.0]", "euler_deg = [5.0, 80.0]"), "initial.euler_deg", "a list of 3"),
    (('kind = "open_loop"', 'kind = "telepathy"'), "controller.kind", "one of"),
    (("seed = 3", "seed = 3.5"), "seed", "an integer"),
    (("seed = 3", "seed = 3\nbogus = ["), "", "valid TOML"),
    (("duration_s = 1.0", "duration_s = 0.0004"), "duration_s", "at least one physics step"),
])
def test_bad_scenario_exit_2_with_file_and_key(tmp_path, capsys, edit, key, expected):
    sc = write(tmp_path, GOOD.replace(*edit))
    code, out, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    assert str(sc) in err and key in err and expected in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "o").exists()           # nothing ran


def test_missing_scenario_file(tmp_path, capsys):
    code, _, err = run_cli(["run", str(tmp_path / "nope.toml")], capsys)
    assert code == 2 and "nope.toml" in err and "not found" in err


def test_malformed_vehicle_file_names_key(tmp_path, capsys):
    bad = TAILSITTER_TOML.read_text().replace(
        'mass_kg = { value = 1.2, source = "build-up (this file, _mass_build_up)" }', "mass_kg = 1.2")
    vf = write(tmp_path, bad, "my_tailsitter.toml")
    sc = write(tmp_path, GOOD.replace('vehicle = "tailsitter"', 'vehicle = "my_tailsitter.toml"'))
    code, _, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and str(vf) in err and "mass.mass_kg" in err and "source" in err


def test_a_vehicle_file_that_is_not_utf8_is_one_message(tmp_path, capsys):
    vf = tmp_path / "latin1.toml"
    vf.write_bytes(TAILSITTER_TOML.read_bytes().replace(b"# ", "# caf\u00e9 ".encode("latin-1"), 1))
    sc = write(tmp_path, GOOD.replace('vehicle = "tailsitter"', 'vehicle = "latin1.toml"'))
    for argv in (["run", str(sc), "--out", str(tmp_path / "o")],
                 ["bridge", "--vehicle", str(vf), "--port", "0", "--out", str(tmp_path / "b")]):
        code, _, err = run_cli(argv, capsys)
        assert code == 2 and str(vf) in err and "UTF-8" in err and "Traceback" not in err, (argv, err)
        assert len(err.strip().splitlines()) == 1


def test_paper_tolerance_is_for_the_tiltwing_only(tmp_path, capsys):
    text = (REPO / "missions" / "tailsitter_hover_forward_hover.toml").read_text()
    sc = write(tmp_path, text.replace("[criteria]", "[criteria]\npaper_tolerance = 0.1"))
    code, _, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "criteria.paper_tolerance" in err and "tilt-wing" in err
    assert not (tmp_path / "o").exists()


def test_non_finite_state_exit_1_log_and_summary_written(tmp_path, capsys):
    sc = write(tmp_path, GOOD.replace("rates_frd_rad_s = [0.1, -0.2, 0.3]", "rates_frd_rad_s = [1e200, 1e200, 0.0]"))
    code, _, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o")], capsys)
    assert code == 1
    assert "non-finite" in err and "t = " in err and "_rad_s" in err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["ok"] is False and s["exit_code"] == 1 and "non-finite" in s["message"]
    assert s["steps"] >= 1 and s["steps"] < 1000
    rows = (tmp_path / "o" / "log.csv").read_text().splitlines()
    assert len(rows) >= 2 and rows[0].startswith("t_s,")


def test_console_script_end_to_end_no_traceback(tmp_path):
    sc = write(tmp_path, GOOD.replace("motor_left = 0.6", "motor_left = 7"))
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "run", str(sc)], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "motor_left" in p.stderr


def test_hover_trim_scenario_holds_position(tmp_path, capsys):
    """Open-loop hover from the computed trim: the equilibrium holds (no drift over 3 s)."""
    sc = write(tmp_path, """
vehicle = "tailsitter"
duration_s = 3.0
[initial]
position_ned_m = [0.0, 0.0, -100.0]
euler_deg = [0.0, 90.0, 0.0]
[controller]
trim = "hover"
commands = { elevon_left = 0.0, elevon_right = 0.0 }
""")
    code, _, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o"), "--quiet"], capsys)
    assert code == 0, err
    f = json.loads((tmp_path / "o" / "summary.json").read_text())["final"]
    assert abs(f["down_m"] + 100.0) < 1e-6 and abs(f["vd_m_s"]) < 1e-6
    assert 0.3 < f["cmd_motor_left"] == f["cmd_motor_right"] < 0.9


def test_hover_trim_impossible_attitude_is_exit_2(tmp_path, capsys):
    sc = write(tmp_path, """
vehicle = "tailsitter"
[initial]
euler_deg = [0.0, -90.0, 0.0]
[controller]
trim = "hover"
""")
    code, _, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "controller.trim" in err and "residual" in err


def test_version_and_help_name_the_exit_codes(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("vtol-sitl ")
    for argv in (["--help"], ["run", "--help"], ["fly", "--help"], ["bridge", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        out = capsys.readouterr().out
        assert "exit codes:" in out and "130" in out and "examples:" in out, argv


def test_run_overrides_seed_duration_and_keys_from_the_command_line(tmp_path, capsys):
    sc = write(tmp_path, GOOD)
    code, _, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o"), "--seed", "11", "--duration", "0.2",
                            "--set", "environment.wind_ned_m_s=[0.0, 4.0, 0.0]",
                            "--set", "controller.commands.motor_left=0.3"], capsys)
    assert code == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["seed"] == 11 and s["simulated_s"] == pytest.approx(0.2)
    rows = (tmp_path / "o" / "log.csv").read_text().splitlines()
    names = rows[0].split(",")
    assert float(rows[1].split(",")[names.index("cmd_motor_left")]) == pytest.approx(0.3)


@pytest.mark.parametrize("opt, expected", [
    ("--set=controller.commands.motor_left=7", "--set controller.commands.motor_left"),
    ("--set=nonsense", "KEY=VALUE"),
    ("--set=bogus_key=1", "--set bogus_key"),
])
def test_a_bad_override_names_the_option(tmp_path, capsys, opt, expected):
    sc = write(tmp_path, GOOD)
    code, _, err = run_cli(["run", str(sc), "--out", str(tmp_path / "o"), opt], capsys)
    assert code == 2 and expected in err and "Traceback" not in err, err


@pytest.mark.parametrize("scenario, speed, top", [("tiltwing_transition_0_30.toml", 50, "0..30"),
                                                  ("tailsitter_hover_forward_hover.toml", 30, "0..20")])
def test_a_speed_past_the_trim_corridor_is_refused_not_capped(tmp_path, capsys, scenario, speed, top):
    code, _, err = run_cli(["run", str(REPO / "missions" / scenario), "--out", str(tmp_path / "o"),
                            "--set", f"controller.speed_m_s={speed}"], capsys)
    assert code == 2 and "controller.speed_m_s" in err and top in err, err
