"""``vtol-sitl sweep``: the samples are a function of the file (derived seeds, draws within their
distributions, grids multiplied), any sample re-run alone gives its log byte for byte, ``--resume``
keeps what was done, and the same sweep on a Dask LocalCluster gives the same table."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl.ci.sweep import load_sweep, run_sweep, samples, write_results
from sitl.runner import run_scenario
from sitl.scenario import load_scenario
from vehicle_models import ConfigError

ROOT = Path(__file__).resolve().parents[1]
HOVER = ROOT / "missions" / "tailsitter_hover.toml"


def _sweep(tmp_path: Path, n: int = 4, extra: str = "") -> Path:
    f = tmp_path / "sweep.toml"
    f.write_text(f'''
[sweep]
name = "hover_wind"
scenario = "{HOVER}"
samples = {n}
seed = 7
[[param]]
key = "initial.position_ned_m"
dist = "uniform"
low = [-10.0, -10.0, -150.0]
high = [10.0, 10.0, -50.0]
[[param]]
key = "duration_s"
dist = "choice"
values = [2.0, 3.0]
{extra}''')
    return f


def test_samples_are_the_files_with_derived_seeds_and_draws_in_range(tmp_path):
    sw = load_sweep(_sweep(tmp_path, 50, '[[param]]\nkey = "seed_unused.x"\ndist = "grid"\nvalues = [1, 2]\n'))
    a, b = samples(sw), samples(sw)
    assert a == b and len(a) == 100                              # 50 samples x a 2-value grid
    assert len({s["seed"] for s in a}) == 100
    for s in a:
        w = s["inputs"]["initial.position_ned_m"]
        assert -10.0 <= w[0] <= 10.0 and -10.0 <= w[1] <= 10.0 and -150.0 <= w[2] <= -50.0
        assert s["inputs"]["duration_s"] in (2.0, 3.0)
    assert [s["inputs"]["seed_unused.x"] for s in a] == [1] * 50 + [2] * 50
    assert len({s["inputs"]["duration_s"] for s in a}) == 2


def test_a_sweep_on_two_workers_a_sample_alone_and_resume(tmp_path):
    f = _sweep(tmp_path)
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "sitl.cli", "sweep", str(f), "--workers", "2", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 1, p.stderr              # the hover's 99.9..100.1 m band: other heights fail it
    assert "Traceback" not in p.stderr
    lines = (out / "results.csv").read_text().splitlines()
    assert len(lines) == 5 and lines[0].startswith("index,seed,")
    assert (out / "summary.md").read_text().startswith("# hover_wind:")
    # sample 2 re-run alone, as its row says: the same log, byte for byte
    s = samples(load_sweep(f))[2]
    sc = load_scenario(HOVER, {**s["inputs"], "seed": s["seed"]})
    run_scenario(sc, tmp_path / "alone")
    assert (tmp_path / "alone" / "log.csv").read_bytes() == (out / "samples" / "0002" / "log.csv").read_bytes()
    # resume: nothing run again
    before = (out / "samples" / "0001" / "log.csv").stat().st_mtime_ns
    rows = run_sweep(load_sweep(f), out, workers=1, resume=True)
    assert all(r.get("resumed") for r in rows) and len(rows) == 4
    assert (out / "samples" / "0001" / "log.csv").stat().st_mtime_ns == before


def test_the_same_sweep_on_a_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    f = _sweep(tmp_path, 3)
    local = run_sweep(load_sweep(f), tmp_path / "local", workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster:
        remote = run_sweep(load_sweep(f), tmp_path / "dask", dask=cluster.scheduler_address)
    keep = ("index", "seed", "ok", "message", "min_altitude_m")
    assert [{k: r.get(k) for k in keep} for r in remote] == [{k: r.get(k) for k in keep} for r in local]
    write_results(load_sweep(f), remote, tmp_path / "dask")
    assert (tmp_path / "dask" / "results.csv").is_file()


@pytest.mark.parametrize("param,key", [
    ('[[param]]\nkey = "x"\ndist = "beta"\n', "param[0].dist"),
    ('[[param]]\nkey = "x"\ndist = "uniform"\nlow = 1\n', "param[0].high"),
    ('[[param]]\nkey = "x"\ndist = "uniform"\nlow = [1, 2]\nhigh = 3\n', "param[0].high"),
    ('[[param]]\nkey = "x"\ndist = "choice"\nvalues = []\n', "param[0].values"),
    ('[[param]]\nkey = "x"\ndist = "normal"\nmean = 1\nstd = -1\n', "param[0].std"),       # numpy's ValueError before
    ('[[param]]\nkey = "x"\ndist = "normal"\nmean = [0, 0]\nstd = [1, -0.5]\n', "param[0].std"),
    ('[[param]]\nkey = "x"\ndist = "uniform"\nlow = nan\nhigh = 1\n', "param[0].low"),
    ('[[param]]\nkey = "x"\ndist = "normal"\nmean = 0\nstd = inf\n', "param[0].std"),
])
def test_a_bad_parameter_is_named(tmp_path, param, key):
    f = tmp_path / "s.toml"
    f.write_text(f'[sweep]\nscenario = "{HOVER}"\n{param}')
    with pytest.raises(ConfigError) as e:
        load_sweep(f)
    assert e.value.key == key


def test_ctrl_c_stops_a_sweep_at_once_and_resume_finishes_it(tmp_path):
    import os
    import signal
    import time
    f = _sweep(tmp_path, 40)
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "sitl.cli", "sweep", str(f), "--workers", "2", "--out", str(out),
                          "--quiet"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not (out / "samples" / "0003" / "summary.json").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(p.pid, signal.SIGINT)                  # a terminal's Ctrl-C reaches the whole group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err and "--resume" in err
    done = len([d for d in (out / "samples").iterdir() if (d / "summary.json").exists()])
    # sample 3 had finished (two workers finish out of order: 0-2 need not have); not all 40
    assert (out / "samples" / "0003" / "summary.json").exists() and 1 <= done < 40
    rows = run_sweep(load_sweep(f), out, workers=2, resume=True)
    assert len(rows) == 40 and sum(bool(r.get("resumed")) for r in rows) == done


def test_a_normal_parameter_is_drawn_with_its_mean_and_standard_deviation(tmp_path):
    """``dist = "normal"``: per component, mean ``mean`` and standard deviation ``std`` (2000
    draws: the sample mean within 4 standard errors, the sample std within 10 %)."""
    f = tmp_path / "s.toml"
    f.write_text(f'[sweep]\nscenario = "{HOVER}"\nsamples = 2000\nseed = 3\n'
                 '[[param]]\nkey = "a"\ndist = "normal"\nmean = [50.0, -2.0]\nstd = [0.5, 4.0]\n'
                 '[[param]]\nkey = "b"\ndist = "normal"\nmean = 10.0\nstd = 2.0\n')
    got = samples(load_sweep(f))
    a = np.array([s["inputs"]["a"] for s in got])
    b = np.array([s["inputs"]["b"] for s in got])
    for x, mean, std in ((a[:, 0], 50.0, 0.5), (a[:, 1], -2.0, 4.0), (b, 10.0, 2.0)):
        assert abs(x.mean() - mean) < 4.0 * std / math.sqrt(len(x))
        assert x.std() == pytest.approx(std, rel=0.1)


def test_the_summary_counts_passes_and_landings_and_gives_each_figures_range(tmp_path):
    sw = load_sweep(_sweep(tmp_path))
    rows = [{"index": i, "seed": 100 + i, "initial.position_ned_m": "[0, 0, -50]", "duration_s": "2.0",
             "ok": ok, "message": "" if ok else f"missed {i}", "wall_s": 1.0, "altitude_lost_m": lost,
             "min_altitude_m": h}
            for i, (ok, lost, h) in enumerate(((True, 0.5, 40.0), (False, 3.0, 0.2), (True, 1.0, 30.0),
                                               (False, 2.0, 25.0)))]
    out = tmp_path / "out"
    out.mkdir()
    write_results(sw, rows, out)
    md = (out / "summary.md").read_text()
    assert md.startswith("# hover_wind: 2 of 4 samples passed")
    assert "1 of 4 samples came down below 1 m" in md
    assert "| altitude_lost_m | 0.500 | 1.500 | 3.000 | 1.625 |" in md         # min, median, max, mean
    assert "* 1 (seed 101): missed 1" in md and "* 3 (seed 103): missed 3" in md and "missed 0" not in md
    with open(out / "results.csv") as fh:
        table = list(csv.DictReader(fh))
    assert [r["ok"] for r in table] == ["True", "False", "True", "False"]


def test_the_summary_counts_each_value_of_a_choice_parameter(tmp_path):
    """summary.md has a table per ``choice`` parameter: samples, passes, came down below 1 m and the
    largest altitude error per value (the tilt-wing sweep is judged per turbulence intensity)."""
    sw = load_sweep(_sweep(tmp_path))
    rows = [{"index": i, "seed": i, "initial.position_ned_m": "[0, 0, -50]", "duration_s": json.dumps(d),
             "ok": ok, "message": "", "wall_s": 1.0, "max_altitude_error_m": err, "min_altitude_m": h}
            for i, (d, ok, err, h) in enumerate(((2.0, True, 1.5, 40.0), (3.0, False, 49.0, 0.5),
                                                 (2.0, False, 7.25, 30.0), (3.0, True, 2.0, 45.0),
                                                 (3.0, True, 0.5, 48.0)))]
    out = tmp_path / "out"
    out.mkdir()
    write_results(sw, rows, out)
    md = (out / "summary.md").read_text()
    assert "By `duration_s`:" in md
    assert "| 2.0 | 2 | 1 | 0 | 7.25 |" in md
    assert "| 3.0 | 3 | 2 | 1 | 49.00 |" in md
