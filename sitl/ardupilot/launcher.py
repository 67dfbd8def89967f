"""Start and stop an ArduPlane SITL binary for one flight, and watch it.

:class:`ArduPilotProcess` runs ``arduplane --model JSON:127.0.0.1 -I N`` in a working directory of
its own (ArduPilot writes ``eeprom.bin``, ``logs/`` and ``terrain/`` there; ``-w`` wipes the
eeprom so that the parameter files apply afresh), with:

* ``--defaults`` the project's files for the vehicle (``params/``), then a file of this flight's
  overrides (``--param``, ``SYSID_THISMAV`` = N + 1 as PX4's instances number themselves);
* the vehicle's Lua scripts (``scripts/``, the vehicle file's ``[ardupilot] script``) copied into
  the working directory's ``scripts/``, where ArduPilot's SITL runs them;
* ``--rate`` the physics' frame rate, ``--speedup`` (100 for "as fast as it goes": the bridge is
  then the limit), ``--home lat,lon,alt,heading``;
* ``--serial0 tcp:0`` (TCP 5760 + 10 N, without waiting for a client: the watcher below connects),
  ``--serial1 udpclient:127.0.0.1:14540+N`` (MAVSDK's port, as PX4's API link) and
  ``--serial2 udpclient:127.0.0.1:14550`` (QGroundControl);
* in a session of its own with ``PR_SET_PDEATHSIG``, its console copied to ``ardupilot.log``.

Ready to arm: a pymavlink watcher on TCP 5760 + 10 N sees ``SYS_STATUS`` report the pre-arm checks
healthy (``MAV_SYS_STATUS_PREARM_CHECK``) with a 3D GPS fix; its "PreArm: ..." texts are kept for
the message when it never gets there.  Stopping is SIGKILL of its process group: ArduPilot has no
shutdown command, and a SITL whose physics has gone silent ignores SIGTERM.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from ..children import AutopilotChild, die_with_parent

PREARM_BIT = 0x10000000          # MAV_SYS_STATUS_PREARM_CHECK
SHARED_BINARY = Path(__file__).resolve().parents[3] / "shared" / "ardupilot" / "arduplane"
MAVSDK_BASE_PORT, GCS_PORT, TCP_BASE_PORT = 14540, 14550, 5760


class ArduPilotError(Exception):
    """ArduPilot cannot be found or started (``user_error``: a bad option, exit 2)."""

    def __init__(self, message: str, user_error: bool = False):
        super().__init__(message)
        self.user_error = user_error


def find_arduplane() -> Path | None:
    """``$ARDUPILOT_ARDUPLANE``, else ``../shared/ardupilot/arduplane`` beside the project; None if neither."""
    env = os.environ.get("ARDUPILOT_ARDUPLANE")
    for p in ([Path(env)] if env else []) + [SHARED_BINARY]:
        if p.is_file() and os.access(p, os.X_OK):
            return p.resolve()
    return None


def locate(explicit: str | os.PathLike | None) -> Path:
    """The ArduPlane SITL binary to run (``--ardupilot``, ``$ARDUPILOT_ARDUPLANE`` or the shared one)."""
    if explicit is not None:
        p = Path(explicit)
        if p.is_dir():
            p = p / "arduplane" if (p / "arduplane").is_file() else p / "bin" / "arduplane"
        if not (p.is_file() and os.access(p, os.X_OK)):
            raise ArduPilotError(f"--ardupilot: an ArduPlane SITL binary (build/sitl/bin/arduplane), got "
                                 f"{str(explicit)!r}", user_error=True)
        return p.resolve()
    found = find_arduplane()
    if found is None:
        raise ArduPilotError("--ardupilot: no ArduPlane SITL binary given: pass --ardupilot PATH or set "
                             "ARDUPILOT_ARDUPLANE (an ArduPilot build's build/sitl/bin/arduplane)", user_error=True)
    return found


@dataclass
class ArduPilotConsole:
    """What ArduPilot has said: readiness, pre-arm failures, the last lines (console and STATUSTEXT)."""
    ready: threading.Event = field(default_factory=threading.Event)
    prearm: deque = field(default_factory=lambda: deque(maxlen=8))
    unknown_params: list = field(default_factory=list)
    tail: deque = field(default_factory=lambda: deque(maxlen=30))
    texts: list = field(default_factory=list)       # every STATUSTEXT, (time_boot_s, text)
    crash: str | None = None                        # its "ERROR: ..." line when it aborted itself
    _in_dump: bool = False

    def feed(self, line: str) -> None:
        """One console line. The crash handler's "ERROR: ..." is kept; the backtrace it prints
        (between dumpstack.sh's begin and end lines, also in its own file) stays out of the tail."""
        line = line.rstrip()
        if "dumpstack.sh output" in line:
            self._in_dump = "begin" in line
            return
        if self._in_dump:
            return
        if line.startswith("ERROR:"):
            self.crash = line
        self.tail.append(line)

    def status_text(self, t_s: float, text: str) -> None:
        self.texts.append((round(t_s, 3), text))
        if text.startswith("PreArm:") and text not in self.prearm:
            self.prearm.append(text)


class ArduPilotProcess(AutopilotChild):
    """One ArduPlane SITL instance for one flight (module docstring)."""
    NAME, LOG, CHECKS = "ArduPilot", "ardupilot.log", "pre-arm checks"

    def __init__(self, binary: Path, workdir: str | os.PathLike, instance: int, speedup: float,
                 home: tuple[float, float, float], parm_files: list[Path], params: dict[str, str] | None,
                 rate_hz: int, echo=None, scripts: list[Path] = ()):
        self.binary, self.workdir = Path(binary), Path(workdir).resolve()
        self.instance, self.speedup, self.home, self.rate_hz = instance, speedup, home, rate_hz
        self.parm_files = list(parm_files)
        self.params = dict(params or {})
        self.scripts = list(scripts)
        self.echo = echo
        self.console = ArduPilotConsole()
        self.proc: subprocess.Popen | None = None
        self.exit_code: int | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._conn = None                # the watcher's MAVLink connection
        self.autostart = None           # what sitl.fly asks of a PX4; none here

    # --- start ---------------------------------------------------------------------------------
    def command(self) -> list[str]:
        lat, lon, alt = self.home
        n = self.instance
        overrides = self.workdir / "vtolsitl_flight.parm"
        return [str(self.binary), "--model", "JSON:127.0.0.1", "-I", str(n), "-w",
                "--speedup", f"{self.speedup:g}", "--rate", str(self.rate_hz),
                "--home", f"{lat!r},{lon!r},{alt!r},0",
                "--defaults", ",".join(str(p) for p in self.parm_files + [overrides]),
                "--serial0", "tcp:0", "--serial1", f"udpclient:127.0.0.1:{MAVSDK_BASE_PORT + n}",
                "--serial2", f"udpclient:127.0.0.1:{GCS_PORT}"]

    def _write_dumpstack(self) -> None:
        """ArduPilot's SITL runs ``sh dumpstack.sh PID`` from its directory when it crashes (a floating
        point exception, a segfault; HAL_SITL's signal handler) into ``dumpstack.sh_arduplane.PID.out``:
        with gdb on the PATH, that is a backtrace of every thread."""
        path = self.workdir / "dumpstack.sh"
        if shutil.which("gdb") is None:
            path.unlink(missing_ok=True)
            return
        path.write_text("#!/bin/sh\n# written by vtol-sitl: ArduPilot runs this when it crashes\n"
                        'exec gdb -p "$1" -batch -nx -ex "set pagination off" -ex "thread apply all bt" 2>&1\n')

    def stacks(self) -> list[Path]:
        """The backtraces of crashes (see :meth:`_write_dumpstack`)."""
        return sorted(self.workdir.glob("dumpstack.sh_*.out"))

    def exit_detail(self) -> str:
        """Its crash line and the backtrace file, if it crashed (: ERROR: ...; its stack: PATH)."""
        stacks = self.stacks()
        return ((f": {self.console.crash}" if self.console.crash else "")
                + (f"; its stack: {stacks[-1]}" if stacks else ""))

    def prepare(self) -> None:
        """The working directory as ArduPilot will find it: this flight's parameter overrides, the
        vehicle's Lua scripts in ``scripts/`` (and none other), ``dumpstack.sh``."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        lines = [f"SYSID_THISMAV {self.instance + 1}   # PX4's numbering of SITL instances (MAV_SYS_ID = N + 1)"]
        lines += [f"{k} {v}   # vtol-sitl fly --param" for k, v in self.params.items()]
        (self.workdir / "vtolsitl_flight.parm").write_text("\n".join(lines) + "\n")
        for old in (*self.workdir.glob("dumpstack.sh_*.out"), *self.workdir.glob("dumpcore.sh_*.out")):
            old.unlink()                                 # an earlier flight's crash
        self._write_dumpstack()
        scripts_dir = self.workdir / "scripts"          # ArduPilot's SITL runs ./scripts/*.lua
        shutil.rmtree(scripts_dir, ignore_errors=True)
        if self.scripts:
            scripts_dir.mkdir()
            for p in self.scripts:
                shutil.copyfile(p, scripts_dir / p.name)

    def start(self) -> None:
        self.prepare()
        log = open(self.workdir / "ardupilot.log", "w", buffering=1)
        cmd = self.command()
        try:
            self.proc = subprocess.Popen(cmd, cwd=self.workdir, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT, start_new_session=True,
                                         preexec_fn=die_with_parent)
        except OSError as e:
            log.close()
            raise ArduPilotError(f"cannot start {cmd[0]}: {e.strerror}") from None
        (self.workdir / "command.txt").write_text(" ".join(cmd) + "\n")
        for target, name in ((lambda: self._read(log), "ardupilot-console"), (self._watch, "ardupilot-watch")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def _watch(self) -> None:
        """MAVLink on SERIAL0 (TCP 5760 + 10 N): readiness and STATUSTEXT, until stopped."""
        from pymavlink import mavutil
        port = TCP_BASE_PORT + 10 * self.instance
        m = None
        while m is None and not self._stop.is_set() and self.running:
            try:
                m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=253, retries=0,
                                               autoreconnect=False)
            except OSError:
                time.sleep(0.2)
        if m is None:
            return
        self._conn = m
        fix, boot_s = 0, 0.0
        asked = False
        try:
            with open(self.workdir / "statustext.log", "w", buffering=1) as texts:
                while not self._stop.is_set():
                    try:
                        msg = m.recv_match(type=["HEARTBEAT", "SYS_STATUS", "GPS_RAW_INT", "STATUSTEXT",
                                                 "SYSTEM_TIME"], blocking=True, timeout=0.5)
                    except (OSError, ConnectionError):
                        return
                    if msg is None:
                        continue
                    kind = msg.get_type()
                    if kind == "HEARTBEAT" and not asked:
                        m.mav.request_data_stream_send(msg.get_srcSystem(), 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 2, 1)
                        asked = True
                    elif kind == "GPS_RAW_INT":
                        fix = msg.fix_type
                    elif kind == "SYSTEM_TIME":
                        boot_s = msg.time_boot_ms * 1e-3
                    elif kind == "SYS_STATUS":
                        if msg.onboard_control_sensors_health & PREARM_BIT and fix >= 3:
                            self.console.ready.set()
                    elif kind == "STATUSTEXT":
                        self.console.status_text(boot_s, msg.text)
                        texts.write(f"{boot_s:9.3f} {msg.text}\n")
        finally:
            m.close()

    # --- state ---------------------------------------------------------------------------------
    def failures(self) -> list[str]:
        return list(self.console.prearm)

    def ulogs(self) -> list[Path]:
        """ArduPilot's dataflash logs of the flight (``logs/*.BIN``)."""
        return sorted((self.workdir / "logs").glob("*.BIN"))

    # --- stop ----------------------------------------------------------------------------------
    def request_shutdown(self) -> None:
        """ArduPilot has no shutdown command: :meth:`kill` ends it."""

    def kill(self, grace_s: float = 0.0) -> None:
        """SIGKILL its process group (at once: ``grace_s`` is PX4's); never leaves it."""
        self._stop.set()
        if self.proc is None:
            return
        for t in self._threads[1:]:     # the watcher first (pymavlink prints on every read of a closed socket)
            t.join(timeout=2.0)
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:       # pragma: no cover (SIGKILL cannot be ignored)
            print("vtol-sitl: warning: ArduPilot did not exit after SIGKILL", file=sys.stderr)
        for t in self._threads[:1]:
            t.join(timeout=5.0)
        self.exit_code = self.proc.returncode
