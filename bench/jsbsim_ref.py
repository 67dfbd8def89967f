"""Reference timing of JSBSim's F450 quadcopter model.

Measures the wall-clock cost of one ``FGFDMExec.run()`` call for the F450
model shipped inside the ``jsbsim`` PyPI package, so benchmark scripts can
put our own vehicle step next to it in the same process.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import jsbsim

HOVER_THROTTLE = 0.415  # near hover for F450 (1.4 kg) at ~300 ft AGL
N_MOTORS = 4
WARMUP_STEPS = 500
MIN_RPM = 1000.0


@contextlib.contextmanager
def _silenced_fds() -> Iterator[None]:
    """Send C/C++ level stdout and stderr to /dev/null inside the block.

    JSBSim prints its banner, a "version 3.0 vs 2.0 CFG" warning and
    "Failed to tie property" messages for the F450 regardless of the
    debug level, straight from C++, so ``sys.stdout`` redirection won't do.
    """
    try:
        libc_fflush = ctypes.CDLL(None).fflush
    except (OSError, AttributeError):  # non-POSIX: skip the C buffer flush
        libc_fflush = None

    def flush() -> None:
        sys.stdout.flush()
        sys.stderr.flush()
        if libc_fflush is not None:
            libc_fflush(None)

    flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def _reset_hover(fdm: jsbsim.FGFDMExec) -> None:
    """Put the F450 airborne at ~300 ft AGL with motors near hover thrust."""
    fdm["ic/terrain-elevation-ft"] = 0.0
    fdm["ic/h-agl-ft"] = 300.0
    fdm["ic/lat-geod-deg"] = 44.7258
    fdm["ic/long-gc-deg"] = -93.0759
    fdm["ic/vt-fps"] = 0.0
    fdm["ic/psi-true-deg"] = 90.0
    if not fdm.run_ic():
        raise RuntimeError("JSBSim F450: run_ic() failed")
    # The F450 FCS mixes the single collective fcs/throttle-cmd-norm into the
    # four ESCs (fcs/throttle-pos-norm[0..3]); ScasEngage closes its rate loops.
    fdm["fcs/throttle-cmd-norm"] = HOVER_THROTTLE
    fdm["fcs/ScasEngage"] = 1.0


def jsbsim_f450_step_us(
    n_steps: int = 20000, rate_hz: float = 1000.0, repeats: int = 3
) -> dict | None:
    """Return {'us_per_step': best-of-repeats µs per FGFDMExec.run() call,
    'rate_hz':..., 'n_steps':..., 'jsbsim_version':...}, or None if jsbsim
    is not installed.

    Each repeat re-initialises the F450 in a near-hover at 300 ft AGL, warms
    up for ``WARMUP_STEPS`` steps (motor spin-up) and then times ``n_steps``
    calls of ``fdm.run()``.  Raises RuntimeError if the model did not
    actually integrate (sim time, motor RPM, vertical state).
    """
    try:
        import jsbsim
    except ImportError:
        return None
    if n_steps <= 0 or rate_hz <= 0 or repeats <= 0:
        raise ValueError("n_steps, rate_hz and repeats must be positive")

    dt = 1.0 / rate_hz
    best = float("inf")
    with _silenced_fds():
        fdm = jsbsim.FGFDMExec(root_dir=jsbsim.get_default_root_dir(), pm=None)
        fdm.set_debug_level(0)
        if not fdm.load_model("F450"):
            raise RuntimeError("JSBSim: could not load aircraft F450")
        fdm.set_dt(dt)
        run = fdm.run
        for _ in range(repeats):
            _reset_hover(fdm)
            for _ in range(WARMUP_STEPS):
                run()
            t_sim0 = fdm.get_sim_time()
            h0, hdot0 = fdm["position/h-agl-ft"], fdm["velocities/h-dot-fps"]

            t0 = time.perf_counter()
            for _ in range(n_steps):
                run()
            elapsed = time.perf_counter() - t0
            best = min(best, elapsed)

            advanced = fdm.get_sim_time() - t_sim0
            rpm = [fdm[f"propulsion/engine[{i}]/propeller-rpm"] for i in range(N_MOTORS)]
            h1, hdot1 = fdm["position/h-agl-ft"], fdm["velocities/h-dot-fps"]
            if abs(advanced - n_steps * dt) > 1e-6 * max(1.0, n_steps * dt):
                raise RuntimeError(
                    f"JSBSim F450 did not integrate: sim time advanced {advanced:.6f} s, "
                    f"expected {n_steps * dt:.6f} s"
                )
            if min(rpm) < MIN_RPM:
                raise RuntimeError(f"JSBSim F450 motors not spinning: rpm={rpm}")
            if h1 == h0 and hdot1 == hdot0:
                raise RuntimeError("JSBSim F450 state frozen: altitude and climb rate unchanged")
            if h1 <= 0.0:
                raise RuntimeError(f"JSBSim F450 hit the ground (h-agl={h1:.1f} ft)")

    return {
        "us_per_step": best / n_steps * 1e6,
        "rate_hz": rate_hz,
        "n_steps": n_steps,
        "jsbsim_version": jsbsim.__version__,
    }


if __name__ == "__main__":
    res = jsbsim_f450_step_us()
    if res is None:
        print("jsbsim not installed")
    else:
        print(
            f"JSBSim {res['jsbsim_version']} F450: {res['us_per_step']:.2f} us/step "
            f"at {res['rate_hz']:g} Hz (best of runs of {res['n_steps']} steps)"
        )
