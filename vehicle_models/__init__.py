"""Vehicle dynamics for vtol-sitl: quaternion 6-DOF core and the built-in vehicles."""
from __future__ import annotations

from pathlib import Path

from .errors import ConfigError
from .vehicle import Environment, Vehicle

BUILTIN = ("tailsitter", "tiltwing")


def load_vehicle(name_or_path: str | Path, origin: str = "") -> Vehicle:
    """A built-in vehicle by name, or a vehicle TOML file (its ``name`` picks the model).

    ``origin`` names the file that asked for it (for error messages).
    """
    import tomllib

    s = str(name_or_path)
    if s == "tailsitter":
        from .tailsitter import Tailsitter
        return Tailsitter()
    if s == "tiltwing":
        try:
            from .tiltwing import Tiltwing
        except ImportError:
            raise ConfigError(origin or s, "vehicle", "'tailsitter' (the tilt-wing is not built yet)") from None
        return Tiltwing()
    path = Path(s)
    if not path.suffix == ".toml" and not path.exists():
        raise ConfigError(origin or s, "vehicle", f"a built-in vehicle ({', '.join(BUILTIN)}) or a vehicle .toml file, got {s!r}")
    try:
        kind = tomllib.loads(path.read_text()).get("name")
    except FileNotFoundError:
        raise ConfigError(path, "", "vehicle file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "", f"not valid TOML ({e})") from None
    if kind == "tailsitter":
        from .tailsitter import Tailsitter
        return Tailsitter(path)
    if kind == "tiltwing":
        from .tiltwing import Tiltwing
        return Tiltwing(path)
    raise ConfigError(path, "name", f"the vehicle model, one of {', '.join(BUILTIN)}")


__all__ = ["ConfigError", "Environment", "Vehicle", "load_vehicle", "BUILTIN"]
