"""Errors hoconv raises on purpose.

Every error a user can cause is a :class:`HoconvError`; the CLI prints ``str(err)`` on one line and
exits with ``err.exit_code`` (2). Anything else that escapes is a bug (exit 1).
"""
from __future__ import annotations

import os


class HoconvError(Exception):
    """Base class: a problem with the user's input or request, reported on one line."""

    exit_code = 2

    def __init__(self, message: str, path: str | os.PathLike | None = None):
        self.message = " ".join(str(message).split())  # always one line
        self.path = None if path is None else os.fspath(path)
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class UsageError(HoconvError):
    """The command line or API call itself is wrong (unknown option value, OUT == IN, ...)."""


class InputError(HoconvError):
    """An input file is missing, unreadable or malformed."""


class UnsupportedFormat(InputError):
    """No reader or writer plugin handles this file type."""


class RigError(InputError):
    """A hand rig (bundled or user supplied) is missing or inconsistent."""


class PackageError(InputError):
    """An object package is missing, corrupt or of another schema version."""
