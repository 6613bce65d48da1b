"""The error type of bad user input. It sits at the bottom of the package: every layer may
raise it, and it imports nothing of `cprl`."""

from __future__ import annotations


class ConfigError(ValueError):
    """A bad config value. `str(err)` is one line that names the field."""

    def __init__(self, field_name: str, message: str):
        self.field = field_name
        super().__init__(f"{field_name}: {message}")
