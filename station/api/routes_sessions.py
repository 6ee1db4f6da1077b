"""Session endpoints: create, read, finish, write, cancel, result, events, recording."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from station.api.errors import ApiError, responses
from station.api.lookup import live_session, live_session_or_error, session_not_found
from station.api.models import CreateSessionBody, SessionResult, SessionSnapshot, WriteBody
from station.api.services import Services, get_services, stored_snapshot
from station.api.sse import session_stream, stored_stream
from station.storage import json_safe

router = APIRouter(prefix="/api/sessions", tags=["sessions"])
Svc = Annotated[Services, Depends(get_services)]


def _snapshot(svc: Services, session_id: str) -> dict[str, Any]:
    session = svc.live_session(session_id)
    if session is not None:
        return session.snapshot()
    stored = svc.stored_snapshot(session_id)
    if stored is None:
        raise session_not_found(session_id)
    return stored


def _create_request(body: CreateSessionBody) -> Any:
    fields = {
        "device": body.device_request(),
        "poses": body.poses,
        "warmup_s": body.warmup_s,
        "operator": body.operator,
        "serial": body.serial,
        "plan": body.plan,
        "gyro_bias": body.gyro_bias,
        "stored_values": body.stored_values,
        "reconnect_s": body.reconnect_s,
        "product": body.product,
    }
    try:
        from station.sessions import CreateSession
    except ImportError:  # no engine: the manager (a test double) takes a plain dict
        return fields
    return CreateSession(**fields)


@router.get("", response_model=list[SessionSnapshot], summary="live and recent sessions")
def list_sessions(
    svc: Svc,
    state: Annotated[str | None, Query(max_length=32)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[dict[str, Any]]:
    """Live sessions first (newest first), then sessions known from the database."""
    live = sorted(svc.live_snapshots(), key=lambda s: str(s.get("created_at") or ""), reverse=True)
    seen = {s["id"] for s in live}
    out = [s for s in live if state is None or s.get("state") == state]
    if svc.store is not None:
        for row in svc.store.list_sessions(state=state, limit=limit):
            if row["id"] not in seen:
                out.append(stored_snapshot(row, svc.store))
    return out[:limit]


@router.post(
    "",
    status_code=201,
    response_model=SessionSnapshot,
    responses=responses(401, 403, 409, 413, 422, 503),
    summary="start a calibration session",
)
def create_session(body: CreateSessionBody, svc: Svc, response: Response) -> dict[str, Any]:
    """Opens the device in the background (state ``connecting``) and answers at once."""
    if not body.device_text():
        raise ApiError(422, "bad_request", "device is empty", hint="e.g. 'sim:' or a profile name")
    session = svc.manager.create(_create_request(body))
    snap = session.snapshot() if hasattr(session, "snapshot") else dict(session)
    response.headers["Location"] = f"/api/sessions/{snap['id']}"
    return snap


@router.get(
    "/{session_id}",
    response_model=SessionSnapshot,
    responses=responses(404),
    summary="the session's state, prompt and progress",
)
async def get_session(session_id: str, svc: Svc) -> dict[str, Any]:
    # the hot path of polling clients: a live snapshot is a short in-memory copy,
    # taken on the event loop; only a database lookup goes to a worker thread
    session = svc.live_session(session_id)
    if session is not None:
        return session.snapshot()
    return await run_in_threadpool(_snapshot, svc, session_id)


@router.post(
    "/{session_id}/finish",
    status_code=202,
    response_model=SessionSnapshot,
    responses=responses(401, 403, 404, 409, 503),
    summary="stop collecting now and fit",
    dependencies=[Depends(live_session("finish"))],
)
def finish_session(session_id: str, svc: Svc) -> dict[str, Any]:
    svc.manager.finish(session_id)
    return _snapshot(svc, session_id)


@router.post(
    "/{session_id}/fit",
    response_model=SessionResult,
    responses=responses(401, 403, 404, 409, 422, 503),
    summary="fit what an ended session collected (interrupted, failed: nothing is written)",
)
def fit_recorded(session_id: str, svc: Svc) -> dict[str, Any]:
    """For a session that ended without a result (interrupted by a restart, device lost):
    its recording is fitted offline and stored with outcome ``not_written``."""
    svc.require_manager()
    return svc.manager.fit_recorded(session_id)


@router.post(
    "/{session_id}/discard",
    response_model=SessionSnapshot,
    responses=responses(401, 403, 404, 409, 503),
    summary="discard an interrupted or failed session (its recording is kept)",
)
def discard_session(session_id: str, svc: Svc) -> dict[str, Any]:
    svc.require_manager()
    svc.manager.discard(session_id)
    return _snapshot(svc, session_id)


@router.post(
    "/{session_id}/write",
    status_code=202,
    response_model=SessionSnapshot,
    responses=responses(401, 403, 404, 409, 422, 503),
    summary="write the reviewed parameters to the device, read back, verify",
)
def write_session(session_id: str, body: WriteBody, svc: Svc) -> dict[str, Any]:
    """Needs ``{"confirm": true}``. The session goes on to ``writing`` → ``verifying`` →
    ``done``, or ``failed`` with the reason (parameters already written are rolled back)."""
    # body.confirm is True here: anything else was refused as confirm_required (422)
    live_session_or_error(svc, session_id, "write")
    svc.manager.write(session_id, confirm=True, force=body.force, reboot=body.reboot)
    return _snapshot(svc, session_id)


@router.post(
    "/{session_id}/cancel",
    response_model=SessionSnapshot,
    responses=responses(401, 403, 404, 409, 503),
    summary="cancel the session (the device keeps its parameters)",
    dependencies=[Depends(live_session("cancel"))],
)
def cancel_session(session_id: str, svc: Svc) -> dict[str, Any]:
    svc.manager.cancel(session_id)
    return _snapshot(svc, session_id)


@router.get(
    "/{session_id}/result",
    response_model=SessionResult,
    response_model_exclude_unset=True,
    responses=responses(404, 409),
    summary="the calibration record and the parameters that will be written",
)
def session_result(session_id: str, svc: Svc) -> dict[str, Any]:
    session = svc.live_session(session_id)
    result = svc.manager.result(session_id) if session is not None else None
    if result is None and svc.store is not None:
        stored = svc.store.list_calibrations(session_id=session_id, limit=1)
        if stored:
            row = svc.store.get_calibration(stored[0]["id"]) or {}
            result = dict(row.get("record") or {})
            result.setdefault("params", {})
    if result is None:
        state = (session.snapshot().get("state") if session is not None else None) or (
            (svc.stored_snapshot(session_id) or {}).get("state")
        )
        if state is None:
            raise session_not_found(session_id)
        raise ApiError(
            409,
            "no_result",
            f"session {session_id} has no result (state {state})",
            hint="the result exists once the session reaches review",
        )
    return result


@router.get(
    "/{session_id}/events",
    responses={200: {"content": {"text/event-stream": {}}, "description": "server-sent events"}}
    | responses(404),
    summary="live events (server-sent events)",
)
async def session_events(session_id: str, request: Request, svc: Svc) -> StreamingResponse:
    """``event:`` is the type, ``data:`` the JSON, ``id:`` the sequence number; first a
    ``snapshot``; ``: keep-alive`` comments; ``end`` when the session is over."""
    session = svc.live_session(session_id)
    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    if session is not None:
        stream = session_stream(
            session,
            session_id,
            svc.settings.sse_keepalive_s,
            request.app.state.metrics,
            svc.closing,
        )
    else:
        stored = svc.stored_snapshot(session_id)
        if stored is None:
            raise session_not_found(session_id)
        stream = stored_stream(stored)
    return StreamingResponse(stream, media_type="text/event-stream", headers=headers)


@router.websocket("/{session_id}/ws")
async def session_ws(websocket: WebSocket, session_id: str) -> None:
    """The same events as ``/events``, one JSON object per text message (first the
    ``snapshot``, last ``{"type": "end"}``); the socket closes when the session is over."""
    svc: Services = websocket.app.state.services
    session = svc.live_session(session_id)
    stored = (
        None if session is not None else await run_in_threadpool(svc.stored_snapshot, session_id)
    )
    if session is None and stored is None:
        await websocket.close(code=4404, reason="no such session")
        return
    await websocket.accept()
    try:
        if session is None:
            await websocket.send_json(
                json_safe({**stored, "type": "snapshot", "session": session_id})
            )
        else:
            async for event in session.events.subscribe():
                await websocket.send_json(json_safe(event))
        state = session.snapshot().get("state") if session is not None else stored["state"]
        await websocket.send_json({"type": "end", "session": session_id, "state": state})
        await websocket.close()
    except WebSocketDisconnect:
        return


@router.get(
    "/{session_id}/recording",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}} | responses(404),
    summary="the session's raw recording (for offline fits with `station calibrate`)",
)
def session_recording(session_id: str, svc: Svc) -> FileResponse:
    path = None
    session = svc.live_session(session_id)
    if session is not None:
        rec = session.snapshot().get("recording")
        path = rec.get("path") if isinstance(rec, dict) else rec
    if not path and svc.store is not None:
        row = svc.store.get_session(session_id)
        if row is None and session is None:
            raise session_not_found(session_id)
        path = (row or {}).get("recording_path")
    if not path:
        raise ApiError(404, "recording_not_found", f"session {session_id} has no recording")
    file = Path(str(path)).resolve()
    data_dir = Path(svc.settings.data_dir).resolve()
    # the path comes from our own records, never from the request; still, only
    # files inside the data folder are served
    if not file.is_relative_to(data_dir) or not file.is_file():
        raise ApiError(
            404,
            "recording_not_found",
            f"the recording of session {session_id} is not in the data folder",
            hint="it may have been moved or deleted",
        )
    return FileResponse(
        file, media_type="application/octet-stream", filename=f"{session_id}{file.suffix}"
    )
