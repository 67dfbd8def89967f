"""Ctrl-C at any moment of ``vtol-sitl run``: one line, exit 130, no traceback; once the run has
begun, its log and summary are written (a real process and a real SIGINT)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "missions" / "tiltwing_transition_0_30.toml"


def _start(out: Path, cache: Path | None = None) -> subprocess.Popen:
    env = dict(os.environ)
    if cache is not None:
        env["VTOL_SITL_CACHE"] = str(cache)
    # as from a terminal: a test runner started in the background (`cmd &` in a script) passes
    # SIGINT on ignored, and Python keeps an ignored SIGINT ignored
    return subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", str(SCENARIO), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _interrupt(p: subprocess.Popen) -> tuple[str, str]:
    p.send_signal(signal.SIGINT)
    try:
        return p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.parametrize("delay_s", [0.5, 2.5])
def test_ctrl_c_while_starting_is_one_line_and_130(tmp_path, delay_s):
    # a fresh gain cache: after the imports (~0.5 s) the tilt-wing's tables take ~10 s to build
    p = _start(tmp_path / "o", cache=tmp_path / "cache")
    time.sleep(delay_s)
    out, err = _interrupt(p)
    assert p.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "interrupted" in err
    assert not (tmp_path / "o" / "log.csv").exists()       # nothing had started: nothing half-written


def test_ctrl_c_during_the_run_writes_log_and_summary(tmp_path):
    out_dir = tmp_path / "o"
    p = _start(out_dir)
    deadline = time.monotonic() + 300
    while not (out_dir / "log.csv").exists() and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)
    out, err = _interrupt(p)
    if p.returncode == 0:
        pytest.skip("the run finished before the interrupt arrived")
    assert p.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "written" in err
    s = json.loads((out_dir / "summary.json").read_text())
    assert s["exit_code"] == 130 and "interrupted at t = " in s["message"] and 0 < s["simulated_s"] < 125
    rows = (out_dir / "log.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,") and len(rows) > 10


def test_an_ignored_sigint_stays_ignored(tmp_path):
    """A background job's SIGINT is ignored by convention; the command must not take it up while it
    starts (and exit 130 with nothing done) when it would ignore it afterwards."""
    p = subprocess.Popen([sys.executable, "-c",
                          "import os, signal, sys; from sitl.cli import _DeferInterrupt\n"
                          "d = _DeferInterrupt(); os.kill(os.getpid(), signal.SIGINT); d.restore()\n"
                          "print(d.hit, signal.getsignal(signal.SIGINT) is signal.SIG_IGN)"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert out.split() == ["False", "True"]


def _processes_naming(text: str) -> list[int]:
    """Pids of live processes whose command line contains ``text`` (Linux /proc)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if text in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    found.append(int(d.name))
            except OSError:
                pass
    return found


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs Linux /proc to look for left-over processes")
def test_sigterm_stops_a_campaign_and_its_flights(tmp_path):
    """bench/missions_campaign.py sent SIGTERM while its first flights fly (the built-in autopilot):
    exit 130, each flight stopped its own way (its summary written), none started after, no process
    left behind. Before, the flights it had started flew on alone."""
    out = tmp_path / "campaign"
    p = subprocess.Popen([sys.executable, str(REPO / "bench" / "missions_campaign.py"), "--autopilot", "builtin",
                          "--runs", "3", "--max-speed", "--parallel", "2", "--first-instance", "8",
                          "--vehicles", "tailsitter", "--cases", "rtl", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        deadline = time.monotonic() + 120
        logs = [out / f"tailsitter_rtl_0{k}" / "log.csv" for k in (1, 2)]
        while not all(f.exists() for f in logs) and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        assert p.poll() is None and len(_processes_naming(f"--out {out}/")) >= 2, p.communicate()
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    runs = sorted(d.name for d in out.iterdir() if d.is_dir())
    assert runs == ["tailsitter_rtl_01", "tailsitter_rtl_02"]                  # the third never started
    for r in runs:
        assert (out / r / "summary.json").is_file()
    assert _processes_naming(str(out)) == []
