"""The sessions and fixture runs a route acts on, found once for every route.

Each lookup gives the API's typed answers: an unknown session is 404
``session_not_found``, one that is over (interrupted, done) is 409
``invalid_state`` for an action that needs it live, no session engine is 503
``sessions_unavailable``; an unknown run is 404 ``run_not_found`` (raised by the
run manager). Routes take them as FastAPI dependencies (:data:`LiveRun`,
:func:`live_session`). A route with a body calls the plain function in its
handler instead: dependencies run before the body is checked, and a bad body
must still be answered 422 first.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Depends

from station.api.errors import ApiError
from station.api.services import Services, get_services

Svc = Annotated[Services, Depends(get_services)]


def session_not_found(session_id: str) -> ApiError:
    return ApiError(
        404,
        "session_not_found",
        f"no session {session_id!r}",
        hint="list the sessions with GET /api/sessions",
    )


def live_session_or_error(svc: Services, session_id: str, action: str) -> Any:
    """The live session, or 404 (unknown) / 409 (known but over, e.g. interrupted)."""
    svc.require_manager()  # 503 when the session engine is missing
    session = svc.live_session(session_id)
    if session is not None:
        return session
    stored = svc.stored_snapshot(session_id)
    if stored is None:
        raise session_not_found(session_id)
    raise ApiError(
        409,
        "invalid_state",
        f"cannot {action} session {session_id}: it is {stored['state']} and no longer live",
        hint="start a new session",
    )


def live_session(action: str) -> Callable[[str, Services], Any]:
    """A dependency: the live session of the path's ``session_id``, for ``action``
    (the verb its 409 answer names)."""

    def dependency(session_id: str, svc: Svc) -> Any:
        return live_session_or_error(svc, session_id, action)

    return dependency


def find_run(svc: Services, run_id: str) -> Any:
    """The fixture run ``run_id`` (404 ``run_not_found``; 503 without the session engine)."""
    return svc.runs.get(run_id)


async def _run_of_path(run_id: str, svc: Svc) -> Any:
    # runs live in memory: cheap enough for the event loop (the polling hot path)
    return find_run(svc, run_id)


#: the fixture run of the path's ``run_id``
LiveRun = Annotated[Any, Depends(_run_of_path)]
