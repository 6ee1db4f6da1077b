"""Fixture-run endpoints (DESIGN section 12): create, read, at-pose, write, finish, cancel, events.

A run is several devices in one fixture with one pose sequence; each slot is an
ordinary session (``/api/sessions/{id}`` works for it too). Errors are the
API's typed bodies; ``run_not_found`` is 404.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Request, Response
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from station.api.errors import responses
from station.api.lookup import LiveRun, find_run
from station.api.models import NAME_PATTERN, PLAIN_TEXT, DeviceRef, DeviceText, ErrorInfo
from station.api.services import Services, get_services
from station.api.sse import session_stream

router = APIRouter(prefix="/api/runs", tags=["runs"])
Svc = Annotated[Services, Depends(get_services)]

Quaternion = Annotated[list[float], Field(min_length=4, max_length=4)]
Matrix = Annotated[
    list[Annotated[list[float], Field(min_length=3, max_length=3)]],
    Field(min_length=3, max_length=3),
]


class CreateRunBody(BaseModel):
    """``POST /api/runs``: one device per fixture slot."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "devices": ["sim:?seed=1&fixture=A", "sim:?seed=2&fixture=A&mount=0,1,0,0"],
                    "serials": ["DUT-1", "DUT-2"],
                    "plan": "fixture8",
                    "slots": [[1, 0, 0, 0], [0, 1, 0, 0]],
                }
            ]
        },
    )

    devices: list[DeviceText | DeviceRef] = Field(
        min_length=1, max_length=32, description="slot by slot: device strings, profiles or parts"
    )
    serials: list[Annotated[str, Field(max_length=200, pattern=PLAIN_TEXT)]] = Field(
        default_factory=list, max_length=32, description="the units' serials by slot"
    )
    plan: str | None = Field(default=None, pattern=NAME_PATTERN, description="configs/plans NAME")
    product: str | None = Field(default=None, pattern=NAME_PATTERN, description="product spec")
    slots: list[Quaternion | Matrix] | None = Field(
        default=None,
        max_length=32,
        description="rotation body → fixture of each slot: [w, x, y, z] (scalar-first "
        "Hamilton, v_fixture = q v_body q*) or a 3×3 matrix; default: the plan's "
        "[fixture] slots, else identity",
    )
    operator: str = Field(default="", max_length=200, pattern=PLAIN_TEXT)
    poses: int | None = Field(default=None, ge=1, le=200)
    warmup_s: float | None = Field(default=None, ge=2, le=600, description="device-clock s")
    robot: bool = Field(
        default=False,
        description="a robot moves the fixture: a pose is decided only after POST at-pose",
    )
    gyro_bias: Literal["pooled", "interpolated", "auto"] | None = None
    reconnect_s: float | None = Field(default=None, ge=0, le=3600)

    def device_requests(self) -> list[Any]:
        out: list[Any] = []
        for dev in self.devices:
            if isinstance(dev, DeviceRef):
                url = dev.url
                if dev.options:
                    from urllib.parse import urlencode

                    url += ("&" if "?" in url else "?") + urlencode(dev.options)
                ref: dict[str, Any] = {"driver": dev.driver, "url": url}
                if dev.profile:
                    ref["profile"] = dev.profile
                out.append(ref)
            else:
                out.append(dev.strip())
        return out


class Rotation(BaseModel):
    """The fixture's motion to the target, fixture frame (docs/contracts.md "Fixture runs")."""

    model_config = ConfigDict(extra="allow")
    quaternion: list[float] = Field(description="[w, x, y, z], scalar-first Hamilton, unit")
    axis: list[float]
    angle_deg: float
    frame: str = "fixture"


class RunPrompt(BaseModel):
    model_config = ConfigDict(extra="allow")
    seq: int = Field(description="1, 2, ... per prompt; answer at-pose with it")
    text: str = ""
    target: list[float] | None = Field(default=None, description="gravity (up), fixture frame")
    rotation: Rotation | None = None


class RunSlot(BaseModel):
    model_config = ConfigDict(extra="allow")
    slot: int
    session: str
    device: str
    serial: str = ""
    rotation: list[float] = Field(description="body → fixture, [w, x, y, z]")
    state: str
    result: str | None = Field(
        default=None, description="verified | written | failed | cancelled; null while live"
    )
    error: ErrorInfo | None = None
    calibration_ids: list[int] = Field(default_factory=list)


class RunSnapshot(BaseModel):
    """``GET /api/runs/{id}``."""

    model_config = ConfigDict(extra="allow")
    id: str
    state: str = Field(
        description="starting | collecting | fitting | review | writing | done | cancelled"
    )
    plan: str
    prompt: RunPrompt
    progress: dict[str, Any]
    slots: list[RunSlot]
    summary: dict[str, Any]


class AtPoseBody(BaseModel):
    """``POST /api/runs/{id}/at-pose``."""

    model_config = ConfigDict(extra="forbid")
    prompt: int | None = Field(
        default=None, ge=0, description="the seq of the prompt the robot answers"
    )
    timeout_s: float = Field(default=30.0, ge=0, le=120, description="wall s to wait at most")


class AtPoseAnswer(BaseModel):
    model_config = ConfigDict(extra="allow")
    result: Literal["accepted", "rejected", "pending"]
    reason: str | None = None
    text: str = ""
    pose: dict[str, Any] | None = None
    prompt: RunPrompt
    run: str


class RunWriteBody(BaseModel):
    """``POST /api/runs/{id}/write``: the explicit confirm, for every slot in review."""

    model_config = ConfigDict(extra="forbid")
    confirm: Literal[True] = Field(description="must be true: parameters are written")
    force: bool = Field(default=False, description="write slots whose review failed too")
    reboot: bool = True
    wait_s: float = Field(
        default=30.0, ge=0, le=120, description="wall s to wait for slots still fitting"
    )


class RunWriteAnswer(BaseModel):
    model_config = ConfigDict(extra="allow")
    slots: list[dict[str, Any]]
    run: RunSnapshot


@router.get("", response_model=list[RunSnapshot], summary="fixture runs of this station")
def list_runs(svc: Svc) -> list[dict[str, Any]]:
    if not svc.has_manager:
        return []
    return [r.snapshot() for r in reversed(svc.runs.list())]


@router.post(
    "",
    status_code=201,
    response_model=RunSnapshot,
    responses=responses(401, 403, 409, 413, 422, 503),
    summary="start a fixture run: one session per slot, one pose sequence",
)
def create_run(body: CreateRunBody, svc: Svc, response: Response) -> dict[str, Any]:
    """Opens every device in the background; answers at once with the run and its sessions."""
    from station.sessions.runs import CreateRun

    req = CreateRun(
        devices=body.device_requests(),
        serials=list(body.serials),
        plan=body.plan,
        product=body.product,
        slots=body.slots,
        operator=body.operator,
        poses=body.poses,
        warmup_s=body.warmup_s,
        robot=body.robot,
        gyro_bias=body.gyro_bias,
        reconnect_s=body.reconnect_s,
    )
    run = svc.runs.create(req)
    response.headers["Location"] = f"/api/runs/{run.id}"
    return run.snapshot()


@router.get(
    "/{run_id}",
    response_model=RunSnapshot,
    responses=responses(404),
    summary="the run's state, prompt (with its rotation), progress and slots",
)
async def get_run(run: LiveRun) -> dict[str, Any]:
    # an in-memory copy: cheap enough for the event loop (the polling hot path)
    return run.snapshot()


@router.post(
    "/{run_id}/at-pose",
    response_model=AtPoseAnswer,
    responses=responses(401, 403, 404, 409, 422),
    summary="the robot is at the prompted pose: wait for accepted or rejected",
)
def at_pose(run_id: str, body: AtPoseBody, svc: Svc) -> dict[str, Any]:
    """Waits at most ``timeout_s`` (wall) for the pose to be decided: ``accepted`` (with the
    next prompt), ``rejected`` (with the reason; move and answer again) or ``pending``."""
    return find_run(svc, run_id).at_pose(body.prompt, body.timeout_s)


@router.post(
    "/{run_id}/write",
    status_code=202,
    response_model=RunWriteAnswer,
    responses=responses(401, 403, 404, 409, 422),
    summary="write every slot in review, each on its own",
)
def write_run(run_id: str, body: RunWriteBody, svc: Svc) -> dict[str, Any]:
    """Needs ``{"confirm": true}``; waits up to ``wait_s`` for slots still fitting. A slot
    whose review failed is skipped (unless ``force``); the others are written."""
    run = find_run(svc, run_id)
    slots = run.write(force=body.force, reboot=body.reboot, wait_s=body.wait_s)
    return {"slots": slots, "run": run.snapshot()}


@router.post(
    "/{run_id}/finish",
    status_code=202,
    response_model=RunSnapshot,
    responses=responses(401, 403, 404, 409),
    summary="stop collecting now: every slot fits the poses it has",
)
def finish_run(run: LiveRun) -> dict[str, Any]:
    run.finish()
    return run.snapshot()


@router.post(
    "/{run_id}/cancel",
    response_model=RunSnapshot,
    responses=responses(401, 403, 404, 409),
    summary="cancel every live slot (devices keep their parameters)",
)
def cancel_run(run: LiveRun) -> dict[str, Any]:
    run.cancel()
    return run.snapshot()


@router.get(
    "/{run_id}/events",
    responses={200: {"content": {"text/event-stream": {}}, "description": "server-sent events"}}
    | responses(404),
    summary="the run's live events (server-sent events)",
)
async def run_events(run_id: str, request: Request, svc: Svc, run: LiveRun) -> StreamingResponse:
    """As for sessions: first a ``snapshot`` of the run, then ``prompt``, ``pose_accepted``,
    ``pose_rejected``, ``slot`` (a slot's session changed state), ``state``, ``write``;
    ``end`` when every slot has ended. Each slot's own events: its session's stream."""
    stream = session_stream(
        run, run_id, svc.settings.sse_keepalive_s, request.app.state.metrics, svc.closing
    )
    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return StreamingResponse(stream, media_type="text/event-stream", headers=headers)
