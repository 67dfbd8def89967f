"""What a command says while it gets ready (compiling the physics, building gain tables).

On an interactive terminal (:func:`enable` by the command line) one line on stderr, updated in
place; in CI (``$CI`` set, or stderr not a terminal) and with ``--quiet`` nothing: the logs keep
only results.  Modules that take long call :func:`say` / :func:`progress` and never print
themselves.
"""
from __future__ import annotations

import sys
import time

_enabled = False
_shown = False
_last = 0.0


def enable(on: bool) -> None:
    global _enabled
    _enabled = bool(on)


def interactive(quiet: bool = False) -> bool:
    """The rule for "say what is happening": a terminal, not CI, not ``--quiet``."""
    import os
    return sys.stderr.isatty() and not os.environ.get("CI") and not quiet


def say(message: str) -> None:
    global _shown
    if _enabled:
        sys.stderr.write(f"\r\x1b[Kvtol-sitl: {message}")
        sys.stderr.flush()
        _shown = True


def progress(what: str, i: int, n: int) -> None:
    """``what: i of n``, at most ten times a second."""
    global _last
    now = time.monotonic()
    if _enabled and (now - _last > 0.1 or i >= n):
        _last = now
        say(f"{what}: {i} of {n}")


def done() -> None:
    """End the status line (before results are printed)."""
    global _shown
    if _shown:
        sys.stderr.write("\r\x1b[K")
        sys.stderr.flush()
        _shown = False
