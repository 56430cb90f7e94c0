"""Exception classes; the CLI maps them to exit codes (README.md, Commands)."""

from __future__ import annotations


class MsoError(Exception):
    """Base of msotool's errors. ``path`` names the file the problem is about, if any."""

    exit_code = 1

    def __init__(self, message: str, path: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.path = path

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message

    def __reduce__(self) -> tuple[type[MsoError], tuple[str, str | None]]:
        # raised in an acquisition worker process, it comes back through pickle with its path
        return type(self), (self.message, self.path)


class UsageError(MsoError):
    """Bad command line or settings (exit 2)."""

    exit_code = 2


class SettingsError(UsageError):
    """A settings file or --set value that is not valid (exit 2)."""


class InputError(MsoError):
    """Input data that cannot be used (exit 3)."""

    exit_code = 3


class OutputError(MsoError):
    """An output that cannot be written: read-only or full disk, a parent that is a file (exit 3)."""

    exit_code = 3
