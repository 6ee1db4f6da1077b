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


class InvalidInputError(CalibrationError):
    """Arrays the engine cannot use: wrong shapes, NaN/inf, non-monotonic time, bad options."""

    code = "invalid_input"


class NotStillError(CalibrationError):
    """The initial still period is not still (or too short) to set the detector threshold."""

    code = "not_still"


class TooFewPosesError(CalibrationError):
    """Fewer static poses than the fit needs; ``found``/``needed`` say how many."""

    code = "too_few_poses"

    def __init__(self, found: int, needed: int, *, message: str | None = None) -> None:
        self.found = int(found)
        self.needed = int(needed)
        more = max(self.needed - self.found, 1)
        super().__init__(
            message or f"found {self.found} still poses, the fit needs at least {self.needed}",
            hint=f"hold the device still in {more} more distinct orientation"
            f"{'s' if more > 1 else ''} (a few seconds each) and record again",
        )


class NoMotionError(CalibrationError):
    """No motion between static intervals: the gyroscope cannot be fitted."""

    code = "no_motion"


class FitFailedError(CalibrationError):
    """The optimiser did not converge to a usable solution."""

    code = "fit_failed"
