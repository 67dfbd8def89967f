"""What every autopilot child process shares (PX4, ArduPilot): dying with vtol-sitl, and the state
:class:`sitl.fly.Flight` reads of it (running, why it exited, why it is not ready)."""
from __future__ import annotations

import ctypes
import signal


def die_with_parent() -> None:
    """In the child before exec: SIGKILL when the thread that started it goes (Linux prctl)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class AutopilotChild:
    """Mixin over ``proc`` (a Popen or None), ``workdir``, ``echo`` (None or a callable taking each
    console line) and ``console`` (``feed(line)``, ``tail``: its last lines): ``NAME`` the autopilot,
    ``LOG`` its console file, ``CHECKS`` what its readiness failures are called, ``failures()`` the
    ones it reported."""
    NAME, LOG, CHECKS = "", "", ""

    def _read(self, log) -> None:
        """The console thread: every line to ``log`` and the console, until the process exits."""
        assert self.proc is not None and self.proc.stdout is not None
        with log:
            for raw in iter(self.proc.stdout.readline, b""):
                line = raw.decode("utf-8", "replace")
                log.write(line)
                self.console.feed(line)
                if self.echo is not None:
                    self.echo(line.rstrip("\n"))
        self.exit_code = self.proc.wait()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def _tail(self, n: int) -> str:
        return " | ".join(t for t in list(self.console.tail)[-n:] if t)

    def describe_exit(self) -> str:
        code = self.proc.poll() if self.proc else None
        return (f"{self.NAME} exited with code {code}{self.exit_detail()} "
                f"(console {self.workdir / self.LOG}: ... {self._tail(6)})")

    def exit_detail(self) -> str:
        """What the child said about its exit, if it did (": ..."), else ""."""
        return ""

    def failures(self) -> list[str]:
        return []

    def not_ready_reason(self) -> str:
        found = self.failures()
        if found:
            return f"{self.NAME}'s {self.CHECKS}: " + "; ".join(found)
        return f"{self.NAME} reported no {self.CHECKS} failure (last console lines: {self._tail(5)})"
