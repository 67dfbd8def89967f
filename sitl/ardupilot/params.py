"""ArduPilot parameter files (``NAME VALUE`` lines, ``#`` comments, as ``AP_Param::load_defaults_file``
reads them) and the vehicle's servo outputs they configure.

The vehicle file's ``[[ardupilot.output]]`` rows say what each servo output does to the vehicle;
the parameter file says what ArduPilot puts on it (``SERVOn_FUNCTION``) and its PWM range.  The two
are checked against each other here, before ArduPilot starts, so a renumbered output is one clear
message rather than a vehicle that flips over.
"""
from __future__ import annotations

from pathlib import Path

from vehicle_models import ConfigError

from .json_link import PwmChannel

PARAMS_DIR = Path(__file__).resolve().parent / "params"
SCRIPTS_DIR = Path(__file__).resolve().parent / "scripts"
COMMON = "vtolsitl_common.parm"
# The simulated hardware: every servo's full travel and every ESC's stop..full speed is 1000..2000 us,
# a servo's mechanical neutral 1500 us (the vehicle file's commands -1..1, 0..1 over it).  ArduPilot's
# SERVOn_MIN/MAX/TRIM are its settings for that hardware (a TRIM off 1500 is a trimmed surface).
HW_MIN_US, HW_NEUTRAL_US, HW_MAX_US = 1000.0, 1500.0, 2000.0


def read_parm(path: Path) -> dict[str, float]:
    """``NAME VALUE`` per line (separators: space, tab, comma, ``=``; ``#`` starts a comment)."""
    out: dict[str, float] = {}
    for i, line in enumerate(Path(path).read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.replace(",", " ").replace("=", " ").split()
        if len(parts) < 2:
            raise ConfigError(str(path), f"line {i}", f"NAME VALUE, got {line.strip()!r}")
        try:
            out[parts[0].upper()] = float(parts[1])
        except ValueError:
            raise ConfigError(str(path), f"line {i}", f"a number after {parts[0]}, got {parts[1]!r}") from None
    return out


def vehicle_parm_files(vehicle) -> list[Path]:
    """The parameter files to load for ``vehicle``, in order: the common one, then its own."""
    amap = vehicle.ardupilot_map
    if amap is None:
        raise ConfigError(str(vehicle.path), "ardupilot", "an [ardupilot] table with [[ardupilot.output]] rows "
                          "(this vehicle has no ArduPilot mapping)")
    own = Path(amap.params)
    own = own if own.is_absolute() else PARAMS_DIR / own
    if not own.is_file():
        raise ConfigError(str(vehicle.path), "ardupilot.params", f"an existing parameter file, got {str(own)!r}")
    return [PARAMS_DIR / COMMON, own]


def vehicle_scripts(vehicle, params: dict[str, float]) -> list[Path]:
    """The Lua scripts the vehicle file names (``[ardupilot] script``), checked: each exists in
    ``scripts/``, and the parameter files turn scripting on (``SCR_ENABLE 1``) if there are any."""
    names = vehicle.ardupilot_map.scripts if vehicle.ardupilot_map else ()
    paths = [SCRIPTS_DIR / n for n in names]
    for p in paths:
        if not p.is_file():
            raise ConfigError(str(vehicle.path), "ardupilot.script", f"a Lua file in {SCRIPTS_DIR}, got {p.name!r}")
    if paths and params.get("SCR_ENABLE", 0) != 1:
        raise ConfigError(str(vehicle.path), "ardupilot.script", "SCR_ENABLE 1 in its parameter file (ArduPilot "
                          "runs no script otherwise)")
    return paths


def pwm_channels(vehicle, params: dict[str, float]) -> list[PwmChannel]:
    """The bridge's PWM channels from the vehicle's rows and the parameters ArduPilot loads."""
    amap = vehicle.ardupilot_map
    out = []
    for o in amap.outputs:
        name = vehicle.actuators[o.actuator].name
        fn = params.get(f"SERVO{o.servo}_FUNCTION")
        if fn is None or int(fn) != o.function:
            raise ConfigError(str(vehicle.path), f"ardupilot.output ({name})",
                              f"SERVO{o.servo}_FUNCTION {o.function} in the parameter files, got "
                              f"{'none' if fn is None else int(fn)}")
        for key in ("MIN", "MAX", "TRIM"):
            v = params.get(f"SERVO{o.servo}_{key}")
            if v is not None and not HW_MIN_US <= v <= HW_MAX_US:
                raise ConfigError(str(vehicle.path), f"ardupilot.output ({name})", f"SERVO{o.servo}_{key} within the "
                                  f"simulated servo's {HW_MIN_US:g}..{HW_MAX_US:g} us, got {v:g}")
        if params.get(f"SERVO{o.servo}_REVERSED", 0.0):
            raise ConfigError(str(vehicle.path), f"ardupilot.output ({name})",
                              f"SERVO{o.servo}_REVERSED 0 (the vehicle file's scale_nd carries the direction)")
        try:
            out.append(PwmChannel(o.servo - 1, o.actuator, "motor" if o.kind == "range" else "servo", HW_MIN_US,
                                  HW_MAX_US, HW_NEUTRAL_US, o.scale, o.offset))
        except ValueError as e:
            raise ConfigError(str(vehicle.path), f"ardupilot.output ({name})", str(e)) from None
    return out


def load_for(vehicle, extra: dict[str, float] | None = None) -> tuple[list[Path], dict[str, float]]:
    """(the files, the parameters they set with ``extra`` on top) for ``vehicle``."""
    files = vehicle_parm_files(vehicle)
    params: dict[str, float] = {}
    for f in files:
        params.update(read_parm(f))
    params.update(extra or {})
    return files, params
