"""Typed errors of the calibration engine (no project imports: see DESIGN section 1).

``code`` is stable (HTTP bodies, logs); ``message`` says what happened in plain
language; ``hint`` says what the operator can do.
"""

from __future__ import annotations


class CalibrationError(Exception):
    code = "calibration_error"

    def __init__(self, message: str, *, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return self.message if not self.hint else f"{self.message} ({self.hint})"
