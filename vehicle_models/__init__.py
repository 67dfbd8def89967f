"""Vehicle dynamics for vtol-sitl: quaternion 6-DOF core and the built-in vehicles."""
from __future__ import annotations

from pathlib import Path

from .errors import ConfigError, read_toml

BUILTIN = ("tailsitter", "tiltwing")


def vehicle_kind(name_or_path: str | Path, origin: str = "") -> str:
    """The model a vehicle name or file stands for (``tailsitter``, ``tiltwing``), without building
    it; a file that cannot be read or names no model is a ConfigError."""
    s = str(name_or_path)
    if s in BUILTIN:
        return s
    path = Path(s)
    if path.suffix != ".toml" and not path.exists():
        raise ConfigError(origin or s, "vehicle", f"a built-in vehicle ({', '.join(BUILTIN)}) or a vehicle .toml "
                                                  f"file, got {s!r}")
    kind = read_toml(path, "vehicle").get("name")
    if kind not in BUILTIN:
        raise ConfigError(path, "name", f"one of {', '.join(BUILTIN)} (the model this file parameterises), got {kind!r}")
    return kind


def load_vehicle(name_or_path: str | Path, origin: str = "") -> Vehicle:
    """A built-in vehicle by name, or a vehicle TOML file (its ``name`` picks the model).

    ``origin`` names the file that asked for it (for error messages).
    """
    kind = vehicle_kind(name_or_path, origin)
    path = None if str(name_or_path) in BUILTIN else Path(name_or_path)
    if kind == "tailsitter":
        from .tailsitter import Tailsitter
        return Tailsitter() if path is None else Tailsitter(path)
    from .tiltwing import Tiltwing
    return Tiltwing() if path is None else Tiltwing(path)


def __getattr__(name: str):
    # the vehicle base classes pull in numpy: loaded when first used, so that importing the
    # package for its errors (the command line, before it shields Ctrl-C) stays light
    if name in ("Environment", "Vehicle"):
        from . import vehicle
        return getattr(vehicle, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ConfigError", "Environment", "Vehicle", "load_vehicle", "vehicle_kind", "BUILTIN"]
