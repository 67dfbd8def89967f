"""Vehicle parameter files: TOML, every value with its unit in the key and its source.

Each parameter is an inline table ``key_<unit> = { value = ..., source = "..." }``.  The unit
suffix is checked against ``UNITS``; ``_nd`` marks a non-dimensional number.  Tables without
``value`` are sections.  Keys starting with ``_`` hold free text (notes) and are not parameters.
Plain strings (a choice, a name) and booleans (a flag, e.g. a contact point's ``foot = true``)
carry no unit.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import ConfigError, read_toml

UNITS = ("kg", "m", "m2", "kg_m2", "s", "rad", "deg", "N", "Nm", "rad_s", "V", "mAh", "W",
         "nd", "per_rad", "N_m", "N_s_m", "Nm_s", "Hz", "m_s", "ohm")


def load_param_file(path: str | Path) -> dict[str, Any]:
    """Flatten a parameter file into ``{"section.key_unit": value}``; raise ConfigError on misuse."""
    path = Path(path)
    raw = read_toml(path, "parameter")
    out: dict[str, Any] = {}
    _flatten(path, raw, "", out)
    return out


def _flatten(path: Path, table: dict, prefix: str, out: dict[str, Any]) -> None:
    for key, val in table.items():
        full = f"{prefix}{key}"
        if key.startswith("_"):
            continue
        if isinstance(val, dict) and "value" in val:
            if not any(key.endswith("_" + u) for u in UNITS):
                raise ConfigError(path, full, f"a unit suffix in the key name (one of {', '.join('_' + u for u in UNITS)})")
            src = val.get("source")
            if not isinstance(src, str) or not src.strip():
                raise ConfigError(path, full, "a non-empty 'source' string next to 'value'")
            extra = set(val) - {"value", "source"}
            if extra:
                raise ConfigError(path, full, f"only 'value' and 'source' (unknown: {', '.join(sorted(extra))})")
            out[full] = val["value"]
        elif isinstance(val, dict):
            _flatten(path, val, full + ".", out)
        elif isinstance(val, list) and val and all(isinstance(v, dict) for v in val):
            for i, item in enumerate(val):
                _flatten(path, item, f"{full}[{i}].", out)
        elif isinstance(val, (str, bool)):  # a choice, a name or a flag, not a quantity
            out[full] = val
        else:
            raise ConfigError(path, full, "an inline table { value = ..., source = \"...\" }")


class ParamReader:
    """Typed access to a flattened parameter file with messages naming the file and key."""

    def __init__(self, path: str | Path, overrides: dict[str, Any] | None = None):
        self.path = Path(path)
        self.values = load_param_file(self.path)
        self.used: set[str] = set()
        for k, v in (overrides or {}).items():
            if k not in self.values:
                raise ConfigError(self.path, k, "an existing parameter to override")
            self.values[k] = v

    def _get(self, key: str) -> Any:
        if key not in self.values:
            raise ConfigError(self.path, key, "this parameter (missing)")
        self.used.add(key)
        return self.values[key]

    def float(self, key: str, lo: float = -float("inf"), hi: float = float("inf")) -> float:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(self.path, key, f"a number, got {type(v).__name__}")
        v = float(v)
        if not (lo <= v <= hi):
            raise ConfigError(self.path, key, f"a value in [{lo}, {hi}], got {v}")
        return v

    def vec(self, key: str, n: int) -> list[float]:
        v = self._get(key)
        if (not isinstance(v, list) or len(v) != n
                or not all(isinstance(e, (int, float)) and not isinstance(e, bool) for e in v)):
            raise ConfigError(self.path, key, f"a list of {n} numbers")
        return [float(e) for e in v]

    def str(self, key: str) -> str:
        v = self._get(key)
        if not isinstance(v, str):
            raise ConfigError(self.path, key, "a string")
        return v

    def flag(self, key: str, default: bool = False) -> bool:
        """A ``true``/``false`` key; ``default`` when absent."""
        if key not in self.values:
            return default
        v = self._get(key)
        if not isinstance(v, bool):
            raise ConfigError(self.path, key, f"true or false, got {v!r}")
        return v

    def count(self, prefix: str) -> int:
        """Number of entries of an array of tables ``prefix[i]``."""
        n = 0
        while any(k.startswith(f"{prefix}[{n}].") for k in self.values):
            n += 1
        return n

    def check_all_used(self) -> None:
        unused = sorted(set(self.values) - self.used)
        if unused:
            raise ConfigError(self.path, unused[0], "a known parameter (not used by this vehicle)")
