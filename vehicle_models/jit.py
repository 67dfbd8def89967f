"""The one numba decorator of the physics code, and where its compiled cache lives.

``error_model="numpy"``: a float division by zero gives inf/nan (caught by the run's finite-state
check) instead of a Python exception, which removes a branch from every division.

No fast-math: with LLVM's ``reassoc``/``contract``/``afn`` the tilt-wing's derivatives differed in
the last bits between a freshly compiled process and one that loaded numba's on-disk cache
(7e-14 m/s^2), enough for the trim-corridor solver to pick another branch, so a run on a fresh
machine did not reproduce a run on a warm one.  Strict IEEE costs 13 % (tailsitter 2.3 -> 2.6 µs
per step, tilt-wing 6.3 -> 7.1 µs) and makes results independent of the cache state.

**The cache is keyed on every source that can be compiled in.**  numba checks only the file of
the function it compiles: a helper inlined from another file (``frames.rot_b2n`` in the
tailsitter's derivatives) can change and the old machine code is still loaded.  Every file that
uses this decorator is hashed (:func:`source_digest`; jitted code can only call jitted code, so
these are all the sources that can end up in a kernel), and numba's cache goes to
``<cache>/numba/<digest>``: ``$NUMBA_CACHE_DIR`` if set, else ``$VTOL_SITL_CACHE`` or
``~/.cache/vtol-sitl``. A changed source gets a fresh directory; old ones are left for the
user to delete.
"""
from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

import numba
from numba import njit

FASTMATH = False   # see the module docstring
_PROJECT = Path(__file__).resolve().parents[1]
# a module that imports the decorator defines jitted functions (importing cache_root does not)
_USES_DECORATOR = re.compile(r"^from\s+(?:\.|\.\.|vehicle_models\.)jit\s+import\s+[^\n]*\bjit(?:_inline)?\b", re.M)


def jitted_sources(root: Path = _PROJECT) -> list[Path]:
    """The project's source files that define jitted functions (they import this decorator)."""
    files = [*(root / "vehicle_models").glob("*.py"), *(root / "sitl").rglob("*.py")]
    out = []
    for f in sorted(files):
        try:
            text = f.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            continue
        if f.name == "jit.py" and f.parent.name == "vehicle_models" or _USES_DECORATOR.search(text):
            out.append(f)
    return out


def source_digest(root: Path = _PROJECT) -> str:
    """sha256 over the jitted sources (relative names and contents), with numba's version."""
    h = hashlib.sha256(numba.__version__.encode())
    for f in jitted_sources(root):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def cache_root() -> Path:
    base = os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("VTOL_SITL_CACHE") or \
        str(Path.home() / ".cache" / "vtol-sitl")
    return Path(base) / "numba" / source_digest()


numba.config.CACHE_DIR = str(cache_root())     # read by numba when each cached function is decorated


def jit(fn):
    """``numba.njit`` with the project's settings and an on-disk cache."""
    return njit(cache=True, error_model="numpy", fastmath=FASTMATH)(fn)


def jit_inline(fn):
    """As :func:`jit`, inlined into jitted callers at numba-IR level.

    For helpers that take arrays and run several times per right-hand side: an out-of-line call
    reference-counts every array argument (atomic operations), which measured ~150 ns per call
    of the tailsitter's force function, more than its arithmetic.
    """
    return njit(cache=True, error_model="numpy", fastmath=FASTMATH, inline="always")(fn)
