"""``vtol-sitl test``: a suite's cases run in parallel with their limits; the JUnit XML has the
structure JUnit reporters read (Jenkins xunit's ``junit-10.xsd``: testsuites > testsuite with
name/tests/failures/errors > properties/testcase; testcase with a name and at most failure /
error / skipped / system-out), a failed check is the failure's message, a case past its wall-time
limit is stopped (its log and summary written) and reported as a timeout, exit code 1."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from lxml import etree

from sitl.ci.suite import load_suite
from vehicle_models import ConfigError

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
TIME = re.compile(r"^(([0-9]{0,3},)*[0-9]{3}|[0-9]{0,3})*(\.[0-9]*)?$")     # junit-10.xsd's SUREFIRE_TIME


def _suite(tmp_path: Path) -> Path:
    f = tmp_path / "suite.toml"
    f.write_text(f'''
[suite]
name = "t"
[[case]]
name = "hover"
scenario = "{MISSIONS / 'tailsitter_hover.toml'}"
repeat = 2
[[case]]
name = "hover_lower"
scenario = "{MISSIONS / 'tailsitter_hover.toml'}"
[case.set]
"initial.position_ned_m" = [0.0, 0.0, -50.0]
[[case]]
name = "too_long"
scenario = "{MISSIONS / 'tiltwing_transition_0_30.toml'}"
timeout_s = 6
[case.set]
duration_s = 100000.0
''')
    return f


def _check_junit(path: Path) -> etree._Element:
    root = etree.parse(str(path)).getroot()
    assert root.tag == "testsuites"
    for ts in root:
        assert ts.tag == "testsuite"
        for a in ("name", "tests", "failures", "errors"):
            assert a in ts.attrib, a
        assert TIME.match(ts.get("time"))
        assert int(ts.get("tests")) == len(ts.findall("testcase"))
        for child in ts:
            assert child.tag in ("testsuite", "properties", "testcase", "system-out", "system-err")
            if child.tag == "properties":
                assert all(p.tag == "property" and {"name", "value"} <= set(p.attrib) for p in child)
            if child.tag == "testcase":
                assert "name" in child.attrib and TIME.match(child.get("time"))
                assert all(c.tag in ("skipped", "error", "failure", "system-out", "system-err") for c in child)
    return root


def test_a_suite_reports_passes_failures_and_timeouts_as_junit(tmp_path):
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "test", str(_suite(tmp_path)), "-j", "2", "--out", str(out),
                        "--junit", str(tmp_path / "j" / "junit.xml")], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    root = _check_junit(tmp_path / "j" / "junit.xml")
    suites = {ts.get("name"): ts for ts in root}
    assert set(suites) == {"t.hover", "t.hover_lower", "t.too_long"}
    assert len(suites["t.hover"].findall("testcase")) == 2 and suites["t.hover"].get("failures") == "0"
    fail = suites["t.hover_lower"].find("testcase/failure")
    assert fail is not None and "height in 99.9..100.1 m" in fail.get("message")
    props = {q.get("name"): json.loads(q.get("value")) for q in suites["t.hover_lower"].find("properties")}
    assert props["height in 99.9..100.1 m"] == [50.0, 50.0]
    tout = suites["t.too_long"].find("testcase/failure")
    assert tout is not None and tout.get("type") == "timeout"
    # the stopped case wrote its log and summary (SIGINT: interrupted, exit 130)
    s = json.loads((out / "too_long" / "summary.json").read_text())
    assert s["exit_code"] == 130 and (out / "too_long" / "log.csv").stat().st_size > 0
    report = (out / "report.md").read_text()
    assert "| hover | 2 | 2 | 0 | 0 | 0 |" in report and "| too_long | 1 | 0 | 0 | 1 |" in report
    assert "2 of 4 passed" in p.stdout


def test_case_selection_and_repeat(tmp_path):
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "test", str(_suite(tmp_path)), "--case", "hover",
                        "--repeat", "3", "--out", str(out), "--quiet"], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    res = json.loads((out / "results.json").read_text())
    assert [(r["case"], r["repeat"], r["status"]) for r in res] == [("hover", k, "passed") for k in (1, 2, 3)]


@pytest.mark.parametrize("text,key", [
    ('[[case]]\nname = "a b"\nscenario = "x.toml"\n', "case[0].name"),
    ('[[case]]\nname = "a"\n', "case[0].scenario"),
    (f'[[case]]\nname = "a"\nscenario = "{MISSIONS / "tailsitter_hover.toml"}"\nrepeat = 0\n', "case[0].repeat"),
    (f'[[case]]\nname = "a"\nmission = "{MISSIONS / "vtol_mission.plan"}"\nautopilot = "betaflight"\n',
     "case[0].autopilot"),
    ('[suite]\nnope = 1\n[[case]]\nname = "a"\nscenario = "x"\n', "suite.nope"),
])
def test_a_bad_suite_names_the_key(tmp_path, text, key):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_suite(f)
    assert e.value.key == key


def test_the_shipped_suite_covers_every_shipped_mission():
    suite = load_suite(MISSIONS / "suite.toml")
    files = {c.file.name for c in suite.cases}
    shipped = {p.name for p in MISSIONS.iterdir() if p.suffix in (".toml", ".py", ".plan")}
    # the suite itself, the sweeps, and a PX4-by-hand run
    assert {f for f in shipped - files if not f.startswith("sweep_")} == {"suite.toml", "px4_tailsitter_lockstep.toml"}
    for script in ("vtol_takeoff_transition_rtl.py", "vtol_mission.plan", "vtol_figure_eight.py",
                   "vtol_airspeed_failure.py", "vtol_waypoints_rtl.py"):
        for vehicle in ("tailsitter", "tiltwing"):
            assert any(c.file.name == script and c.vehicle == vehicle and c.autopilot == "builtin"
                       for c in suite.cases), (script, vehicle)


def test_case_checks_and_faults_add_to_a_cases_own(tmp_path):
    """``[[case.assert]]`` / ``[[case.faults]]``: a scenario case keeps its file's checks and gains
    these (run, judged: the added one missed, the file's met); a mission case passes them to
    ``fly --set`` (its command, checked without flying)."""
    f = tmp_path / "s.toml"
    f.write_text(f'''
[[case]]
name = "hover"
scenario = "{MISSIONS / 'tailsitter_hover.toml'}"
[case.set]
duration_s = 2.0
[[case.assert]]
kind = "altitude_band"
min_m = 1000
max_m = 2000
[[case]]
name = "gps_loss"
mission = "{MISSIONS / 'vtol_takeoff_transition_rtl.py'}"
autopilot = "px4"
[[case.faults]]
t_s = 30
unit = "sensor_gps"
type = "off"
[[case.assert]]
kind = "landed_within"
point_ne_m = [0, 0]
radius_m = 10
''')
    suite = load_suite(f)
    from sitl.ci.suite import command
    cmd = command(suite.cases[1], tmp_path / "o", 3)
    sets = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--set"]
    assert sets == ['assert=[{kind = "landed_within", point_ne_m = [0, 0], radius_m = 10}]',
                    'faults=[{t_s = 30, unit = "sensor_gps", type = "off"}]']
    assert cmd[cmd.index("fly") + 1:].count("--set") == 2
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "test", str(f), "--case", "hover", "--out", str(out),
                        "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 1, p.stdout + p.stderr
    checks = json.loads((out / "hover" / "summary.json").read_text())["checks"]
    added = [c for c in checks if c["kind"] == "altitude_band" and c["limit"] == [1000, 2000]]
    assert len(added) == 1 and not added[0]["ok"]
    own = [c for c in checks if c not in added]
    assert own and all(c["ok"] for c in own)


def _outcomes(tmp_path: Path):
    """A suite's results of every kind, by case: (status, figures) per repeat."""
    from sitl.ci.suite import Case, Outcome, Suite
    plan = {"steady": ["passed", "passed"], "flaky": ["passed", "failed", "timeout"], "hung": ["timeout"],
            "broken": ["error"], "px4": ["skipped", "skipped"], "bad": ["failed"], "slow": ["timeout", "passed"]}
    cases = {n: Case(n, "scenario", tmp_path / f"{n}.toml") for n in plan}
    results = [Outcome(cases[n], rep, st, 1.5, f"{n} r{rep}: {st}", tmp_path, figures={"altitude_lost_m": 0.5},
                       failed=[f"missed {n}"] if st == "failed" else [])
               for n, sts in plan.items() for rep, st in enumerate(sts, 1)]
    return Suite("t", tmp_path / "suite.toml", list(cases.values())), results


def test_junit_counts_are_the_sums_of_what_each_testcase_holds(tmp_path):
    """JUnit's counts: a testsuite's tests, failures (failed and timed-out runs: each a <failure>),
    errors and skipped are the numbers of its testcases with each; <testsuites> carries the sums
    over its suites (what CI dashboards show as the headline)."""
    from sitl.ci.suite import junit_xml
    suite, results = _outcomes(tmp_path)
    (tmp_path / "junit.xml").write_text(junit_xml(suite, results))
    root = _check_junit(tmp_path / "junit.xml")
    total = {"tests": 0, "failures": 0, "errors": 0}
    for ts in root:
        cases = ts.findall("testcase")
        held = {"tests": len(cases), "failures": len(ts.findall("testcase/failure")),
                "errors": len(ts.findall("testcase/error")), "skipped": len(ts.findall("testcase/skipped"))}
        assert {k: int(ts.get(k)) for k in held} == held, ts.get("name")
        for k in total:
            total[k] += held[k]
    assert {k: int(root.get(k)) for k in total} == total
    assert total == {"tests": 12, "failures": 5, "errors": 1}
    types = sorted(f.get("type") for f in root.iter("failure"))
    assert types == ["failed", "failed", "timeout", "timeout", "timeout"]


def test_the_report_marks_a_case_flaky_when_its_repeats_disagree(tmp_path):
    from sitl.ci.suite import flakes, report_md
    suite, results = _outcomes(tmp_path)
    assert flakes(results) == ["flaky", "slow"]
    rows = {r.split(" | ")[0].strip("| "): r for r in report_md(suite, results).splitlines() if r.startswith("| ")}
    assert rows["flaky"].startswith("| flaky | 3 | 1 | 1 | 1 | 0 | yes |")
    assert rows["steady"].startswith("| steady | 2 | 2 | 0 | 0 | 0 |  |")
    assert rows["hung"].startswith("| hung | 1 | 0 | 0 | 1 | 0 |  |")         # never passed: failing, not flaky
    assert rows["broken"].startswith("| broken | 1 | 0 | 1 | 0 | 0 |  |")
    assert rows["px4"].startswith("| px4 | 2 | 0 | 0 | 0 | 2 |  |")
    assert rows["slow"].startswith("| slow | 2 | 1 | 0 | 1 | 0 | yes |")      # a timeout is a failure too
    assert report_md(suite, results).startswith("# t: 4 of 12 passed")
