"""Sweep speed on 1 and on 2 workers (local process pool): the same samples, caches warm.

    python bench/bench_sweep.py [--sweep missions/sweep_tiltwing_transition.toml] [--samples 16]

Prints the wall time of each and the speed-up (the issue's target: >= 1.8x on 2 workers; a
machine with fewer than 2 free cores cannot show it), and the machine's own ceiling: the speed-up of
two independent CPU-bound processes (a Python loop) over one, measured in the same run (a virtual
machine whose two vCPUs share a core gives about 1.5x whatever the sweep does).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sitl.ci.sweep import load_sweep, run_sample, run_sweep  # noqa: E402

_LOOP = "import time\nt = time.perf_counter()\ns = 0\nfor i in range(20_000_000):\n    s += i\nprint(time.perf_counter() - t)"


def machine_ceiling() -> float:
    """Wall time of one CPU-bound process over that of two run at once (each doing the same work)."""
    import subprocess

    def wall(n: int) -> float:
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", _LOOP], stdout=subprocess.DEVNULL) for _ in range(n)]
        for p in procs:
            p.wait()
        return time.perf_counter() - t0
    wall(1)                     # warm: the interpreter's files in the page cache
    one = min(wall(1) for _ in range(3))
    return 2.0 * one / min(wall(2) for _ in range(3))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default=str(ROOT / "missions" / "sweep_tiltwing_transition.toml"))
    ap.add_argument("--samples", type=int, default=16)
    args = ap.parse_args()
    sw = load_sweep(args.sweep)
    sw.samples = args.samples
    with tempfile.TemporaryDirectory() as tmp:
        from sitl.ci.sweep import samples
        run_sample(str(sw.scenario), samples(sw)[0], str(Path(tmp) / "warm"))      # compiled caches, gain tables
        times = {}
        for workers in (1, 2):
            t0 = time.perf_counter()
            rows = run_sweep(sw, Path(tmp) / f"w{workers}", workers=workers)
            times[workers] = time.perf_counter() - t0
            ok = sum(bool(r.get("ok")) for r in rows)
            print(f"{workers} worker{'s' if workers > 1 else ' '}: {len(rows)} samples in {times[workers]:6.1f} s "
                  f"({times[workers] / len(rows):.2f} s per sample), {ok} passed")
    print(f"speed-up on 2 workers: {times[1] / times[2]:.2f}x  (cores: {os.cpu_count()})")
    print(f"this machine's ceiling: {machine_ceiling():.2f}x (two independent CPU-bound processes over one)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
