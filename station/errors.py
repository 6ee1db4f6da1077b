"""Base of the station's own typed errors (drivers have theirs in drivers.errors).

Each error has a stable ``code`` (used in HTTP error bodies and exit messages),
a plain-language ``message`` and an optional ``hint`` saying what to do.
"""

from __future__ import annotations


class StationError(Exception):
    code = "station_error"

    def __init__(self, message: str, *, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return self.message if not self.hint else f"{self.message} ({self.hint})"


class InputError(StationError):
    """A file or request the station cannot use as given."""

    code = "bad_input"
