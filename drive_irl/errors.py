"""The project's error types. Every reader raises these; the CLI turns them into one-line messages."""

from __future__ import annotations


class DriveIrlError(Exception):
    """Base class of every error drive-irl reports to a user (no traceback is shown for these)."""


class InputError(DriveIrlError):
    """A file or value given by the user is invalid: names the file, the key and what is allowed."""

    def __init__(self, message: str, path: object | None = None, key: str | None = None):
        where = ""
        if path is not None:
            where = f"{path}"
            if key:
                where += f": {key}"
            where += ": "
        elif key:
            where = f"{key}: "
        # one line, whatever a file or a name holds: line breaks shown as \n
        super().__init__((where + message).replace("\r", "\\r").replace("\n", "\\n"))
        self.path = path
        self.key = key


class ConfigError(InputError):
    """A configuration or weights file is invalid."""


class ResourceError(DriveIrlError):
    """A request cannot be served with the resources at hand (memory, device)."""
