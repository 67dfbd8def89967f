"""User-input errors: one message naming the file, the key and what was expected."""
from __future__ import annotations


class ConfigError(Exception):
    """A malformed scenario or vehicle file (exit code 2 at the command line)."""

    def __init__(self, file: str, key: str, expected: str):
        self.file, self.key, self.expected = str(file), key, expected
        where = f"{self.file}: {key}" if key else self.file
        super().__init__(f"{where}: {expected}")


def read_toml(path, what: str = "TOML") -> dict:
    """A TOML file as a dict, every way it can be unreadable one ConfigError naming the file."""
    import tomllib
    from pathlib import Path
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(path, "", f"{what} file not found") from None
    except IsADirectoryError:
        raise ConfigError(path, "", f"a {what} file, got a directory") from None
    except PermissionError:
        raise ConfigError(path, "", f"a readable {what} file (permission denied)") from None
    except UnicodeDecodeError as e:
        raise ConfigError(path, "", f"a UTF-8 {what} text file (byte {e.start} is not UTF-8)") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "", f"valid TOML ({e})") from None
