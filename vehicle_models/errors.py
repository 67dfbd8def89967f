"""User-input errors: one message naming the file, the key and what was expected."""
from __future__ import annotations


class ConfigError(Exception):
    """A malformed scenario or vehicle file (exit code 2 at the command line)."""

    def __init__(self, file: str, key: str, expected: str):
        self.file, self.key, self.expected = str(file), key, expected
        where = f"{self.file}: {key}" if key else self.file
        super().__init__(f"{where}: {expected}")
