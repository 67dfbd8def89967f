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


class deferred_interrupt:
    """``with deferred_interrupt():`` holds a Ctrl-C until the block has finished, then raises it
    (KeyboardInterrupt).  For compiling: an interrupt that lands inside numba's (llvmlite's)
    ctypes callbacks is swallowed there with a traceback and can leave the process to crash
    later (seen: SIGSEGV).  Only where Python's own handler is installed, in the main thread."""

    def __enter__(self):
        import signal
        import threading
        self.hit, self.previous = False, None
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self.previous = signal.signal(signal.SIGINT, self._note)
        return self

    def _note(self, signum, frame):
        self.hit = True

    def __exit__(self, *exc):
        import signal
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        if self.hit and exc[0] is None:
            raise KeyboardInterrupt
        return False
