"""Gain tables cached on disk, keyed by a hash of everything they depend on.

The key hashes the vehicle's parameter arrays (bytes), the controller settings, a format
version and the source of the code the table depends on (the physics package and the building
module), so a changed vehicle file, weight, corridor or model code rebuilds the table and an
unchanged one loads it.  Location: ``$VTOL_SITL_CACHE`` or ``~/.cache/vtol-sitl``.  Writes are atomic
(temporary file + rename), so parallel runs (a process pool) never read half a file.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

FORMAT_VERSION = 1


def cache_dir() -> Path:
    return Path(os.environ.get("VTOL_SITL_CACHE") or Path.home() / ".cache" / "vtol-sitl")


def _code_digest(modules: tuple[str, ...]) -> bytes:
    """sha256 over the source files of the physics package and ``modules``."""
    import vehicle_models

    files = sorted(Path(vehicle_models.__file__).parent.glob("*.py"))
    for m in modules:
        mod = sys.modules.get(m)
        if mod is not None and getattr(mod, "__file__", None):
            files.append(Path(mod.__file__))
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.digest()


def key(params: tuple, settings: dict[str, Any], kind: str, modules: tuple[str, ...] = ()) -> str:
    """Hex digest of the vehicle parameters, the settings (JSON), the table kind and the code."""
    h = hashlib.sha256()
    h.update(f"{kind}:{FORMAT_VERSION}".encode())
    h.update(_code_digest(modules))
    for a in params:
        a = np.ascontiguousarray(a)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def cached(params: tuple, settings: dict[str, Any], kind: str,
           build: Callable[[], dict[str, np.ndarray]]) -> tuple[dict[str, np.ndarray], bool]:
    """The table ``build()`` would make, from disk when present; returns ``(arrays, was_cached)``.

    ``build``'s own module is part of the key (with the physics package).
    """
    path = cache_dir() / f"{kind}-{key(params, settings, kind, (build.__module__,))}.npz"
    if path.is_file():
        try:
            with np.load(path) as z:
                return {k: z[k] for k in z.files}, True
        except (OSError, ValueError):
            pass  # a corrupt file is rebuilt below
    from .. import status
    status.say(f"building the {kind} tables (once for these settings; cached in {cache_dir()})")
    arrays = build()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    with os.fdopen(fd, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)
    return arrays, False
