"""``vtol-sitl sweep SWEEP.toml``: Monte Carlo and grid sweeps of a scenario over any dotted key,
on a local process pool or a Dask cluster, resumable.

A sweep file::

    [sweep]
    name = "transition_in_wind"
    scenario = "tiltwing_transition_0_30.toml"     # relative to the sweep file
    samples = 64
    seed = 1                                       # the sweep's seed: sample i gets its own, derived
    [[param]]
    key = "environment.wind_ned_m_s"
    dist = "uniform"                               # uniform (low, high), normal (mean, std),
    low = [-6.0, -6.0, 0.0]                        # choice (values), grid (values)
    high = [6.0, 6.0, 0.0]
    [[param]]
    key = "environment.turbulence.intensity"
    dist = "choice"
    values = ["light", "moderate", "severe"]

Every sample is the scenario with its drawn values set (as ``run --set``) and its own ``seed``
(from ``numpy.random.SeedSequence(seed).spawn``; the draws come from the same per-sample
generator), so any sample is re-run alone with ``vtol-sitl run SCENARIO --seed S --set ...`` (the
table lists both).  Grid parameters multiply: every combination of their values, ``samples`` times
each.  A sample writes ``OUT/samples/NNNN/`` (log, summary); ``--resume`` keeps the samples whose
summary is there with the same inputs.  Results: ``OUT/results.csv`` (one row per sample: inputs,
figures, checks, ok), ``OUT/summary.md`` (pass rate, figure statistics), and with matplotlib
``OUT/histograms.png``, ``OUT/margins.png`` (inputs against margins) and ``OUT/envelope.png``
(success over the first two numeric inputs).

Workers: ``--workers N`` processes (default: the cores; each with one numba/BLAS thread, its
compiled physics and gain tables loaded once), or ``--dask tcp://HOST:8786`` (``distributed``:
``pip install -e ".[dask]"``).
"""
from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vehicle_models import ConfigError

from .checks import SUMMARY_FIGURES

DISTS = ("uniform", "normal", "choice", "grid")


@dataclass
class Param:
    key: str
    dist: str
    spec: dict


@dataclass
class Sweep:
    name: str
    path: Path
    scenario: Path
    samples: int
    seed: int
    params: list[Param]


def load_sweep(path: str | Path) -> Sweep:
    from .suite import read_top
    path = Path(path)
    raw = read_top(path, "sweep", ("sweep", "param"))
    head = raw.get("sweep")
    if not isinstance(head, dict):
        raise ConfigError(path, "sweep", "a [sweep] table")
    for k in head:
        if k not in ("name", "scenario", "samples", "seed"):
            raise ConfigError(path, f"sweep.{k}", "a known key (name, scenario, samples, seed)")
    if "scenario" not in head:
        raise ConfigError(path, "sweep.scenario", "the scenario file to sweep")
    sc = (path.parent / str(head["scenario"])).resolve()
    if not sc.is_file():
        raise ConfigError(path, "sweep.scenario", f"an existing file, got {head['scenario']!r}")
    n = head.get("samples", 16)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(path, "sweep.samples", f"an integer >= 1, got {n!r}")
    seed = head.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(path, "sweep.seed", f"an integer >= 0, got {seed!r}")
    params = []
    for i, p in enumerate(raw.get("param", [])):
        where = f"param[{i}]"
        if not isinstance(p, dict):
            raise ConfigError(path, where, "a table")
        key, dist = p.get("key"), p.get("dist")
        if not isinstance(key, str) or not key:
            raise ConfigError(path, f"{where}.key", "a dotted scenario key")
        if dist not in DISTS:
            raise ConfigError(path, f"{where}.dist", f"one of {', '.join(DISTS)}, got {dist!r}")
        need = {"uniform": ("low", "high"), "normal": ("mean", "std"), "choice": ("values",), "grid": ("values",)}[dist]
        for k in p:
            if k not in ("key", "dist") + need:
                raise ConfigError(path, f"{where}.{k}", f"a key of a {dist} parameter ({', '.join(need)})")
        for k in need:
            if k not in p:
                raise ConfigError(path, f"{where}.{k}", f"a value (needed by dist {dist!r})")
        if dist in ("choice", "grid") and not (isinstance(p["values"], list) and p["values"]):
            raise ConfigError(path, f"{where}.values", "a non-empty list")
        if dist in ("uniform", "normal"):
            a, b = (p[k] for k in need)
            shape_a = len(a) if isinstance(a, list) else None
            shape_b = len(b) if isinstance(b, list) else None
            nums = (a if isinstance(a, list) else [a]) + (b if isinstance(b, list) else [b])
            if shape_a != shape_b or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in nums):
                raise ConfigError(path, f"{where}.{need[1]}", f"numbers (or lists of the same length) for {need}")
            for k in need:
                vals = p[k] if isinstance(p[k], list) else [p[k]]
                if not all(math.isfinite(v) for v in vals):
                    raise ConfigError(path, f"{where}.{k}", f"finite numbers, got {p[k]!r}")
            if dist == "normal" and min(b if isinstance(b, list) else [b]) < 0:
                raise ConfigError(path, f"{where}.std", f"standard deviations >= 0, got {b!r}")
        params.append(Param(key, dist, {k: p[k] for k in need}))
    return Sweep(str(head.get("name", path.stem)), path, sc, n, seed, params)


def _draw(p: Param, rng: np.random.Generator):
    s = p.spec
    if p.dist == "uniform":
        v = rng.uniform(np.asarray(s["low"], float), np.asarray(s["high"], float))
    elif p.dist == "normal":
        v = rng.normal(np.asarray(s["mean"], float), np.asarray(s["std"], float))
    else:
        v = s["values"][int(rng.integers(len(s["values"])))]
        return v
    return [round(float(e), 6) for e in v] if np.ndim(v) else round(float(v), 6)


def samples(sw: Sweep) -> list[dict]:
    """The sample list: ``{"index", "seed", "inputs": {key: value}}``, the same for the same file."""
    grid = [p for p in sw.params if p.dist == "grid"]
    combos = list(itertools.product(*[p.spec["values"] for p in grid])) or [()]
    children = np.random.SeedSequence(sw.seed).spawn(sw.samples * len(combos))
    out = []
    for i, child in enumerate(children):
        rng = np.random.default_rng(child)
        inputs = {p.key: v for p, v in zip(grid, combos[i // sw.samples])}
        for p in sw.params:
            if p.dist != "grid":
                inputs[p.key] = _draw(p, rng)
        seed = int(child.generate_state(1)[0] & 0x7FFFFFFF)
        out.append({"index": i, "seed": seed, "inputs": inputs})
    return out


def _inputs_hash(s: dict) -> str:
    return hashlib.sha256(json.dumps([s["seed"], s["inputs"]], sort_keys=True).encode()).hexdigest()[:16]


THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _ignore_sigint() -> None:
    """In a worker: a terminal's Ctrl-C reaches the whole process group; the parent handles it."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_sample(scenario: str, sample: dict, out_dir: str) -> dict:
    """One sample in this process: the scenario with its inputs and seed; the row of the table."""
    from ..runner import run_scenario
    from ..scenario import load_scenario
    d = Path(out_dir) / "samples" / f"{sample['index']:04d}"
    t0 = time.monotonic()
    row = {"index": sample["index"], "seed": sample["seed"], **{k: json.dumps(v) for k, v in sample["inputs"].items()}}
    # the inputs first, an old summary gone: a summary (written last) then marks a finished run
    # of these inputs, even when the worker is stopped at any moment (--resume trusts it)
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary.json").unlink(missing_ok=True)
    (d / "inputs.json").write_text(json.dumps({"hash": _inputs_hash(sample), **sample}))
    try:
        sc = load_scenario(scenario, {**sample["inputs"], "seed": sample["seed"]})
        res = run_scenario(sc, d)
        s = res.summary
    except ConfigError as e:            # a drawn value the scenario cannot take: this sample's failure
        return {**row, "ok": False, "message": f"bad input: {e}", "wall_s": round(time.monotonic() - t0, 3)}
    return _row(sample, s, round(time.monotonic() - t0, 3))


def _row(sample: dict, s: dict, wall_s) -> dict:
    """A sample's row of the table from its summary: inputs, figures, check margins, ok."""
    row = {"index": sample["index"], "seed": sample["seed"], **{k: json.dumps(v) for k, v in sample["inputs"].items()},
           "ok": bool(s.get("ok")), "message": s.get("message", ""), "wall_s": wall_s}
    src = s.get("source") or {}
    for k in SUMMARY_FIGURES:
        v = src.get(k, s.get(k))
        if isinstance(v, (int, float)):
            row[k] = round(float(v), 6)
    for c in s.get("checks", []):
        row[f"margin: {c['name']}"] = c.get("margin")
    row["min_altitude_m"] = round(float(s.get("min_altitude_m", math.nan)), 6)
    return row


def _done(out: Path, sample: dict) -> dict | None:
    """The row of a sample already run with the same inputs (``--resume``)."""
    d = out / "samples" / f"{sample['index']:04d}"
    try:
        meta = json.loads((d / "inputs.json").read_text())
        s = json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if meta.get("hash") != _inputs_hash(sample) or s.get("exit_code") == 130:     # other inputs, or interrupted
        return None
    return {**_row(sample, s, s.get("wall_time_s")), "resumed": True}


def run_sweep(sw: Sweep, out: Path, workers: int | None = None, dask: str | None = None, resume: bool = False,
              progress=None) -> list[dict]:
    out.mkdir(parents=True, exist_ok=True)
    todo, rows = [], []
    for s in samples(sw):
        r = _done(out, s) if resume else None
        if r is not None:
            rows.append(r)
        else:
            todo.append(s)
    t0 = time.monotonic()
    total = len(todo) + len(rows)

    def note(r):
        rows.append(r)
        if progress is not None:
            progress(r, len(rows), total, time.monotonic() - t0)
    if dask:
        try:
            from distributed import Client, as_completed as dask_done
        except ImportError:
            raise ConfigError("vtol-sitl sweep", "--dask", "the distributed package (pip install -e \".[dask]\")") from None
        with Client(dask) as client:
            futs = [client.submit(run_sample, str(sw.scenario), s, str(out), pure=False) for s in todo]
            for f in dask_done(futs):
                note(f.result())
    elif (workers or 1) == 1:
        for s in todo:
            note(run_sample(str(sw.scenario), s, str(out)))
    else:
        # fresh interpreters, one BLAS/numba thread each: a forked child of a parent whose BLAS
        # has started its threads keeps them (2 workers x 2 threads on 2 cores: measured 1.03x)
        # (the variables are read when a worker starts, at a submit: set for the pool's lifetime;
        # OpenBLAS's idle threads spin: 1.5 s of wall time cost 2.1-2.9 s of CPU, measured)
        import multiprocessing
        saved = {k: os.environ.get(k) for k in THREAD_VARS}
        os.environ.update({k: "1" for k in THREAD_VARS})
        try:
            ex = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                     initializer=_ignore_sigint)
            try:
                futs = [ex.submit(run_sample, str(sw.scenario), s, str(out)) for s in todo]
                for f in as_completed(futs):
                    note(f.result())
            except KeyboardInterrupt:
                # the samples not started are dropped; the running ones stopped (SIGTERM: no
                # traceback; their directories have no summary, so --resume runs them again)
                for proc in list(getattr(ex, "_processes", {}).values()):
                    proc.terminate()
                raise
            finally:
                ex.shutdown(wait=True, cancel_futures=True)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    rows.sort(key=lambda r: r["index"])
    return rows


def write_results(sw: Sweep, rows: list[dict], out: Path) -> None:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    ok = sum(1 for r in rows if r.get("ok"))
    grounded = sum(1 for r in rows if isinstance(r.get("min_altitude_m"), (int, float)) and r["min_altitude_m"] < 1.0)
    lines = [f"# {sw.name}: {ok} of {len(rows)} samples passed", "",
             f"Scenario `{sw.scenario.name}`, sweep seed {sw.seed}; re-run sample i alone: "
             "`vtol-sitl run SCENARIO --seed S --set KEY=VALUE ...` with its row of `results.csv`. "
             f"{grounded} of {len(rows)} samples came down below 1 m.", "",
             "| figure | min | median | max | mean |", "|---|---|---|---|---|"]
    for c in cols:
        vals = [r[c] for r in rows if isinstance(r.get(c), (int, float)) and not isinstance(r.get(c), bool)
                and math.isfinite(r[c])]
        if vals and c not in ("index", "seed"):
            lines.append(f"| {c} | {min(vals):.3f} | {float(np.median(vals)):.3f} | {max(vals):.3f} | "
                         f"{float(np.mean(vals)):.3f} |")
    lines += _by_choice(sw, rows)
    failed = [r for r in rows if not r.get("ok")]
    if failed:
        lines += ["", "Failed samples:", ""] + [f"* {r['index']} (seed {r['seed']}): {r['message'][:160]}" for r in failed[:50]]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    _plots(sw, rows, out)


def _by_choice(sw: Sweep, rows: list[dict]) -> list[str]:
    """summary.md's tables of the samples per value of each ``choice`` parameter (a weather's
    intensity, a fault's unit): samples, passed, came down below 1 m, the largest altitude error."""
    lines: list[str] = []
    for p in sw.params:
        if p.dist != "choice":
            continue
        lines += ["", f"By `{p.key}`:", "", "| value | samples | passed | below 1 m | max altitude error, m |",
                  "|---|---|---|---|---|"]
        for v in p.spec["values"]:
            group = [r for r in rows if r.get(p.key) == json.dumps(v)]
            low = sum(1 for r in group if isinstance(r.get("min_altitude_m"), (int, float)) and r["min_altitude_m"] < 1.0)
            errs = [r["max_altitude_error_m"] for r in group if isinstance(r.get("max_altitude_error_m"), (int, float))]
            lines.append(f"| {json.dumps(v)} | {len(group)} | {sum(1 for r in group if r.get('ok'))} | {low} | "
                         + (f"{max(errs):.2f} |" if errs else "- |"))
    return lines


def _numeric_inputs(sw: Sweep, rows) -> list[tuple[str, list[float]]]:
    out = []
    for p in sw.params:
        vals = [json.loads(r[p.key]) for r in rows]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            out.append((p.key, [float(v) for v in vals]))
        elif all(isinstance(v, list) for v in vals):
            for j in range(len(vals[0])):
                comp = [float(v[j]) for v in vals]
                if max(comp) > min(comp):
                    out.append((f"{p.key}[{j}]", comp))
        elif all(isinstance(v, str) for v in vals):
            levels = sorted(set(vals))
            out.append((p.key, [float(levels.index(v)) for v in vals]))
    return out


def _plots(sw: Sweep, rows: list[dict], out: Path) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    figs = [c for c in SUMMARY_FIGURES if any(isinstance(r.get(c), (int, float)) for r in rows)]
    margins = [c for c in dict.fromkeys(k for r in rows for k in r) if c.startswith("margin: ")]
    shown = figs + margins
    if shown:
        fig, axes = plt.subplots(1, len(shown), figsize=(4 * len(shown), 3), squeeze=False)
        for ax, c in zip(axes[0], shown):
            ax.hist([r[c] for r in rows if isinstance(r.get(c), (int, float))], bins=20)
            ax.set_title(c, fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "histograms.png", dpi=90)
        plt.close(fig)
    inputs = _numeric_inputs(sw, rows)
    ok = np.array([bool(r.get("ok")) for r in rows])
    target = margins[0] if margins else (figs[0] if figs else None)
    if inputs and target:
        fig, axes = plt.subplots(1, len(inputs), figsize=(4 * len(inputs), 3), squeeze=False)
        y = [r.get(target) if isinstance(r.get(target), (int, float)) else np.nan for r in rows]
        for ax, (name, xs) in zip(axes[0], inputs):
            ax.scatter(xs, y, c=np.where(ok, "tab:green", "tab:red"), s=12)
            ax.set_xlabel(name, fontsize=8)
            ax.set_ylabel(target, fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "margins.png", dpi=90)
        plt.close(fig)
    if len(inputs) >= 2:
        (n1, x1), (n2, x2) = inputs[0], inputs[1]
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.scatter(x1, x2, c=np.where(ok, "tab:green", "tab:red"), s=16)
        ax.set_xlabel(n1)
        ax.set_ylabel(n2)
        ax.set_title(f"{sw.name}: passed (green) / failed (red)", fontsize=9)
        fig.tight_layout()
        fig.savefig(out / "envelope.png", dpi=90)
        plt.close(fig)
