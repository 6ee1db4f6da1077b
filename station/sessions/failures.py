"""How a phase ends a session early: cancelled by request, or failed with a reason."""

from __future__ import annotations


class Cancelled(BaseException):
    """Raised in the session thread when a cancel was requested (a BaseException so
    that no ``except Exception`` on the way, e.g. inside the engine, swallows it)."""


class Failure(Exception):
    """Ends the session ``failed`` with this code, message and hint."""

    def __init__(self, code: str, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.code, self.message, self.hint = code, message, hint
