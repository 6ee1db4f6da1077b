"""Typed errors of the session engine (HTTP bodies use ``code``; see station.errors)."""

from __future__ import annotations

from station.errors import StationError


class SessionError(StationError):
    code = "session_error"


class SessionNotFound(SessionError):
    """No session of that id on this station."""

    code = "session_not_found"

    def __init__(self, session_id: str) -> None:
        super().__init__(
            f"no session {session_id!r}",
            hint="list the sessions with GET /api/sessions; ids look like s-...",
        )
        self.session_id = session_id


class InvalidState(SessionError):
    """The request does not fit the session's current state (e.g. write before review)."""

    code = "invalid_state"

    def __init__(self, action: str, state: str, allowed: tuple[str, ...]) -> None:
        super().__init__(
            f"cannot {action} a session in state {state!r}",
            hint=f"{action} is possible in state {' or '.join(allowed)}",
        )
        self.action = action
        self.state = state


class TooFewPosesToFinish(SessionError):
    """Finish asked for before the fit can work: the session keeps collecting."""

    code = "too_few_poses"
    status = 409

    def __init__(self, done: int, needed: int) -> None:
        super().__init__(
            f"{done} poses so far: a fit needs at least {needed}, so the session keeps collecting",
            hint=f"hold {needed - done} more pose(s) as prompted, then finish (or cancel)",
        )
        self.done, self.needed = done, needed


class SpanTooSmallToFinish(SessionError):
    """Finish asked of a thermal session before the span allows any fit."""

    code = "thermal_span_too_small"
    status = 409

    def __init__(self, covered: float, needed: float) -> None:
        super().__init__(
            f"the temperature covered {covered:.1f} °C so far: a fit needs at least "
            f"{needed:g} °C, so the session keeps recording",
            hint="let the temperature change further, then finish (or cancel)",
        )
        self.covered, self.needed = covered, needed


class DeviceBusy(SessionError):
    """A live session already owns this device."""

    code = "device_busy"

    def __init__(self, device: str, session_id: str) -> None:
        super().__init__(
            f"device {device!r} is already in live session {session_id}",
            hint="finish or cancel that session first; one live session per device",
        )
        self.device = device
        self.session_id = session_id


class ConfirmRequired(SessionError):
    """Writing to a device needs an explicit confirm."""

    code = "confirm_required"

    def __init__(self) -> None:
        super().__init__(
            "writing parameters to the device needs an explicit confirm",
            hint='send {"confirm": true} after checking the review',
        )


class UnknownPlan(SessionError):
    code = "unknown_plan"


class BadPlan(SessionError):
    code = "bad_plan"


class BadRequest(SessionError):
    """A session request whose values cannot be used (poses, warmup, device)."""

    code = "bad_request"


class UnknownProfile(SessionError):
    code = "unknown_profile"


class ReviewFailed(SessionError):
    """The review failed the profile's limits: writing needs ``force``."""

    code = "review_failed"

    def __init__(self, failed: list[str]) -> None:
        super().__init__(
            f"the review failed: {', '.join(failed) or 'see the checks'}",
            hint="check the fixture and calibrate again, or write anyway with force",
        )
        self.failed = failed
