"""The small exception tree of robotstack.

Every error raised for bad input names where the input came from (file, field, frame), so that a
user can find and fix it.
"""

from __future__ import annotations


class RobotstackError(Exception):
    """Base of every error robotstack raises on purpose."""


class InputError(RobotstackError, ValueError):
    """Bad input data: a file, a field, a frame or a value that cannot be used.

    ``source`` names the file or stream, ``field`` the key, column or signal within it;
    ``message`` is the text without them.
    """

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None):
        self.message = message
        self.source = source
        self.field = field
        where = ": ".join(part for part in (source, field) if part)
        super().__init__(f"{where}: {message}" if where else message)


class ConfigError(InputError):
    """A configuration file, environment variable or flag that cannot be used."""


class PluginError(RobotstackError):
    """A plugin that cannot be loaded or registers something invalid."""
