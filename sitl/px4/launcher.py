"""Start and stop a PX4 SITL build for one run, and watch its console.

A PX4 build folder (``build/px4_sitl_default`` of a PX4 checkout, or a copy of one) holds
``bin/px4`` and ``etc/``.  For a run, :class:`Px4Process`:

* makes its own working directory (PX4 writes ``parameters.bson``, ``dataman``, ``eeprom/`` and
  ``log/`` there), with ``bin/`` links to the build's ``px4`` (the ``px4-<module>`` client
  commands are links to ``px4``; a copied build may have lost them, so they are made again) and
  an ``etc/`` overlay: the build's ``etc`` entries linked, plus the project's airframe files
  (``sitl/px4/airframes``) copied into ``etc/init.d-posix/airframes``, so PX4 finds them by their
  ``SYS_AUTOSTART`` number without any change to the build;
* starts ``px4 -d -i N etc`` there with ``PX4_SYS_AUTOSTART``, ``PX4_SIM_SPEED_FACTOR``,
  ``PX4_HOME_LAT/LON/ALT``, ``PX4_SIMULATOR=none`` (so ``px4-rc.simulator`` starts
  ``simulator_mavlink``, not SIH) and ``PX4_PARAM_<NAME>`` for parameter overrides (applied by
  PX4's ``rcS`` after the airframe); ``VTOL_SITL_UDP_PORT`` makes the project's airframes start
  ``simulator_mavlink start -u PORT`` (PX4's start scripts only start TCP);
* in a session of its own (a Ctrl-C on the terminal reaches vtol-sitl, which stops PX4 in
  order), with ``PR_SET_PDEATHSIG`` so PX4 dies if vtol-sitl is killed;
* copies PX4's console to ``px4.log`` and watches it: "Ready for takeoff" (ready to arm),
  "Preflight Fail: ..." (kept for the message when it never gets ready), PX4's exit.

Stopping: ``px4-shutdown`` while the simulator still steps PX4 (PX4's clock is the simulator's, so
a PX4 whose simulator has stopped cannot shut down), then SIGKILL of its process group if it has
not exited within a few wall seconds, as PX4's own test runner does.
"""
from __future__ import annotations

import os
import re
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

AIRFRAMES_DIR = Path(__file__).with_name("airframes")
SHARED_BUILD = Path(__file__).resolve().parents[2].parent / "shared" / "px4" / "px4_sitl_default"
READY_TEXT = "Ready for takeoff"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class Px4Error(Exception):
    """PX4 cannot be started or did not get ready: the message says why (exit code 1, or 2 for a
    missing or malformed build folder, which is a user error)."""

    def __init__(self, message: str, user_error: bool = False):
        super().__init__(message)
        self.user_error = user_error


@dataclass(frozen=True)
class Px4Build:
    """A PX4 SITL build folder: ``bin/px4`` and ``etc/init.d-posix/rcS``."""
    root: Path

    @property
    def binary(self) -> Path:
        return self.root / "bin" / "px4"

    @property
    def etc(self) -> Path:
        return self.root / "etc"

    @classmethod
    def locate(cls, explicit: str | os.PathLike | None, what: str = "--px4-build") -> "Px4Build":
        """The build given (option or ``$PX4_BUILD_DIR``), checked; a clear error otherwise."""
        path = explicit or os.environ.get("PX4_BUILD_DIR")
        if not path:
            raise Px4Error(f"{what}: no PX4 build given: pass {what} DIR or set PX4_BUILD_DIR to a PX4 SITL "
                           "build folder (PX4-Autopilot's build/px4_sitl_default: bin/px4 and etc/)",
                           user_error=True)
        b = cls(Path(path).expanduser().resolve())
        b.check(what)
        return b

    def parameter_names(self) -> frozenset[str] | None:
        """The parameters this build has (its ``etc/extras/parameters.json.xz``, PX4's parameter
        metadata), or None when the build carries no such file."""
        import json
        import lzma
        f = self.etc / "extras" / "parameters.json.xz"
        try:
            return frozenset(p["name"] for p in json.loads(lzma.decompress(f.read_bytes()))["parameters"])
        except (OSError, ValueError, KeyError, TypeError, lzma.LZMAError):
            return None

    def check(self, what: str = "--px4-build") -> None:
        if not self.root.is_dir():
            raise Px4Error(f"{what}: {self.root}: no such directory", user_error=True)
        if not (self.binary.is_file() and os.access(self.binary, os.X_OK)):
            raise Px4Error(f"{what}: {self.root}: no executable bin/px4 (a PX4 SITL build folder, "
                           "e.g. PX4-Autopilot/build/px4_sitl_default)", user_error=True)
        if not (self.etc / "init.d-posix" / "rcS").is_file():
            raise Px4Error(f"{what}: {self.root}: no etc/init.d-posix/rcS (PX4's posix start scripts)",
                           user_error=True)


def find_build() -> Px4Build | None:
    """``$PX4_BUILD_DIR`` or the shared build next to the project, if either is a PX4 build (tests)."""
    for path in (os.environ.get("PX4_BUILD_DIR"), SHARED_BUILD):
        if path:
            b = Px4Build(Path(path))
            try:
                b.check()
                return b
            except Px4Error:
                continue
    return None


def airframe_file(autostart: int) -> Path:
    """The project's airframe file with this ``SYS_AUTOSTART`` number."""
    for f in AIRFRAMES_DIR.iterdir():
        if f.name.split("_", 1)[0] == str(autostart):
            return f
    raise Px4Error(f"no airframe {autostart} in {AIRFRAMES_DIR}", user_error=True)


def prepare_workdir(build: Px4Build, workdir: Path) -> None:
    """``workdir/bin`` (links to px4 and its client commands) and the ``workdir/rootfs/etc`` overlay
    with the project's airframes; a previous run's PX4 state is removed (parameters, dataman, eeprom)."""
    workdir.mkdir(parents=True, exist_ok=True)
    for name in ("bin", "rootfs", "etc", "parameters.bson", "parameters_backup.bson", "dataman", "eeprom"):
        p = workdir / name
        if p.is_symlink() or p.is_file():
            p.unlink()
        elif p.is_dir():
            shutil.rmtree(p)
    bindir = workdir / "bin"
    bindir.mkdir()
    (bindir / "px4").symlink_to(build.binary)
    for f in (build.root / "bin").iterdir():
        if f.name.startswith("px4-") and not f.name.endswith(".sh"):
            (bindir / f.name).symlink_to("px4")
        elif f.name.endswith(".sh"):
            (bindir / f.name).symlink_to(f)
    etc = workdir / "rootfs" / "etc"
    etc.mkdir(parents=True)
    for entry in build.etc.iterdir():
        if entry.name != "init.d-posix":
            (etc / entry.name).symlink_to(entry)
    posix = etc / "init.d-posix"
    posix.mkdir()
    for entry in (build.etc / "init.d-posix").iterdir():
        if entry.name != "airframes":
            (posix / entry.name).symlink_to(entry)
    airframes = posix / "airframes"
    airframes.mkdir()
    for entry in (build.etc / "init.d-posix" / "airframes").iterdir():
        (airframes / entry.name).symlink_to(entry)
    for f in AIRFRAMES_DIR.iterdir():
        if f.is_file() and f.name[0].isdigit():
            dst = airframes / f.name
            if dst.is_symlink():
                dst.unlink()
            shutil.copyfile(f, dst)


@dataclass
class Px4Console:
    """What PX4 has printed: readiness, preflight failures, the last lines."""
    ready: threading.Event = field(default_factory=threading.Event)
    preflight: deque = field(default_factory=lambda: deque(maxlen=8))
    unknown_params: list = field(default_factory=list)      # "Parameter NAME not found" at boot
    tail: deque = field(default_factory=lambda: deque(maxlen=30))
    lines: int = 0

    def feed(self, line: str) -> None:
        text = _ANSI.sub("", line).rstrip()
        self.lines += 1
        self.tail.append(text)
        if READY_TEXT in text:
            self.ready.set()
        elif "[param] Parameter " in text and text.endswith(" not found."):
            name = text.split("[param] Parameter ", 1)[1][:-len(" not found.")]
            if name not in self.unknown_params:
                self.unknown_params.append(name)
        elif "Preflight Fail" in text or "Arming denied" in text:
            msg = text.split("]", 1)[-1].strip() if "]" in text else text
            if msg not in self.preflight:
                self.preflight.append(msg)


class Px4Process(AutopilotChild):
    """One PX4 SITL instance for one run (module docstring)."""
    NAME, LOG, CHECKS = "PX4", "px4.log", "preflight checks"

    def __init__(self, build: Px4Build, workdir: str | os.PathLike, instance: int, autostart: int,
                 speed_factor: float, home: tuple[float, float, float], params: dict[str, str] | None = None,
                 udp_port: int | None = None, echo=None):
        self.build, self.workdir = build, Path(workdir).resolve()
        self.instance, self.autostart = instance, autostart
        self.speed_factor, self.home = speed_factor, home
        self.params = dict(params or {})
        self.udp_port = udp_port
        self.echo = echo                 # callable(line) for PX4's console lines, or None
        self.console = Px4Console()
        self.proc: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None
        self._shutdown: subprocess.Popen | None = None
        self.exit_code: int | None = None

    # --- start ---------------------------------------------------------------------------------
    def environment(self) -> dict[str, str]:
        env = dict(os.environ)
        for k in list(env):
            if k.startswith("PX4_PARAM_"):
                del env[k]          # only the parameters of this run
        lat, lon, alt = self.home
        env.update({
            "PX4_SYS_AUTOSTART": str(self.autostart),
            "PX4_SIMULATOR": "none",
            "PX4_SIM_SPEED_FACTOR": f"{self.speed_factor:g}",
            "PX4_HOME_LAT": repr(lat), "PX4_HOME_LON": repr(lon), "PX4_HOME_ALT": repr(alt),
            "PATH": f"{self.workdir / 'bin'}{os.pathsep}{env.get('PATH', '')}",
        })
        env.pop("PX4_SIM_MODEL", None)
        env.pop("VTOL_SITL_UDP_PORT", None)
        if self.udp_port is not None:
            env["VTOL_SITL_UDP_PORT"] = str(self.udp_port)
        for name, value in self.params.items():
            env[f"PX4_PARAM_{name}"] = str(value)
        return env

    def start(self) -> None:
        prepare_workdir(self.build, self.workdir)
        log = open(self.workdir / "px4.log", "w", buffering=1)
        cmd = [str(self.workdir / "bin" / "px4"), "-d", "-i", str(self.instance), str(self.workdir / "rootfs" / "etc")]
        try:
            self.proc = subprocess.Popen(cmd, cwd=self.workdir, env=self.environment(), stdin=subprocess.DEVNULL,
                                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                                         preexec_fn=die_with_parent)
        except OSError as e:
            log.close()
            raise Px4Error(f"cannot start {cmd[0]}: {e.strerror}") from None
        self._reader = threading.Thread(target=self._read, args=(log,), name="px4-console", daemon=True)
        self._reader.start()

    # --- state ---------------------------------------------------------------------------------
    def failures(self) -> list[str]:
        return list(self.console.preflight)

    def ulogs(self) -> list[Path]:
        return sorted((self.workdir / "log").glob("**/*.ulg"))

    # --- stop ----------------------------------------------------------------------------------
    def request_shutdown(self) -> None:
        """Ask PX4 to shut down (returns at once; PX4 needs the simulator to keep stepping)."""
        if not self.running:
            return
        try:
            self._shutdown = subprocess.Popen(
                [str(self.workdir / "bin" / "px4-shutdown"), "--instance", str(self.instance)], cwd=self.workdir,
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except OSError:
            pass

    def kill(self, grace_s: float = 0.0) -> None:
        """Wait up to ``grace_s`` for PX4 to exit, then SIGKILL its process group; never leaves it."""
        if self.proc is None:
            return
        deadline = time.monotonic() + grace_s
        while self.proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        try:
            self.proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:       # pragma: no cover (SIGKILL cannot be ignored)
            print("vtol-sitl: warning: PX4 did not exit after SIGKILL", file=sys.stderr)
        # the process group may hold px4-shutdown or other clients
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if self._shutdown is not None and self._shutdown.poll() is None:
            self._shutdown.kill()
            self._shutdown.wait()
        if self._reader is not None:
            self._reader.join(timeout=5.0)
        self.exit_code = self.proc.returncode
