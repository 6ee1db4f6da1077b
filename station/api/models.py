"""Request and response bodies of the HTTP API (they make /openapi.json meaningful).

Responses allow extra fields: the session snapshot and the calibration record
grow (docs/contracts.md section 6, DESIGN section 3) without breaking clients.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal
from urllib.parse import urlencode

from pydantic import BaseModel, ConfigDict, Field

NAME_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
#: one line of text: no control characters
PLAIN_TEXT = r"^[^\x00-\x1f\x7f]*$"
#: a device string or profile name: printable, not blank
DeviceText = Annotated[
    str, Field(min_length=1, max_length=500, pattern=r"^\s*[^\x00-\x20\x7f]+[^\x00-\x1f\x7f]*$")
]


class DeviceRef(BaseModel):
    """A device given by parts instead of a device string (DESIGN section 8)."""

    model_config = ConfigDict(extra="forbid")

    driver: Literal["sim", "mavlink", "can", "serial"]
    url: str = Field(
        default="", max_length=500, description="e.g. tcp:127.0.0.1:5760, /dev/ttyACM0"
    )
    profile: str | None = Field(
        default=None, max_length=64, description="firmware flavour, e.g. ardupilot or px4"
    )
    options: dict[str, str] = Field(default_factory=dict, max_length=32)

    def device_string(self) -> str:
        query = dict(self.options)
        if self.profile:
            query["profile"] = self.profile
        text = f"{self.driver}:{self.url}"
        return f"{text}?{urlencode(query)}" if query else text


class CreateSessionBody(BaseModel):
    """``POST /api/sessions``."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "device": "sim:?seed=3",
                    "poses": 24,
                    "warmup_s": 30,
                    "operator": "ann",
                    "serial": "DUT-1",
                }
            ]
        },
    )

    device: DeviceText | DeviceRef = Field(
        description="a device string (sim:, mavlink:..., can:..., serial:...), a profile name "
        "from configs/devices, or {driver, url, profile}",
    )
    poses: int | None = Field(default=None, ge=1, le=200, description="poses before the fit")
    warmup_s: float | None = Field(default=None, ge=2, le=600, description="device-clock s")
    operator: str = Field(default="", max_length=200, pattern=PLAIN_TEXT)
    serial: str = Field(
        default="", max_length=200, pattern=PLAIN_TEXT, description="the DUT's serial (barcode)"
    )
    plan: str | None = Field(default=None, pattern=NAME_PATTERN, description="configs/plans NAME")
    gyro_bias: Literal["pooled", "interpolated", "auto"] | None = Field(
        default=None,
        description="gyro bias model of the fit: pooled (one bias for the session), "
        "interpolated (drifts linearly between still poses: for gyros that warm up), "
        "auto (interpolated when the drift flag fires); default: the profile's, else pooled",
    )
    stored_values: Literal["projection", "refit"] | None = Field(
        default=None,
        description="values written to a device that stores offsets/scales only: projection "
        "(the full fit's offsets and scales, misalignment left uncorrected) or refit (a fit of "
        "the restricted model); projection falls back to refit when the poses do not "
        "determine the full model; default: the profile's, else projection",
    )
    reconnect_s: float | None = Field(
        default=None,
        ge=0,
        le=3600,
        description="wall s to wait for the device when it goes away (state reconnecting); "
        "0 fails at once; default: the profile's, else 60",
    )
    product: str | None = Field(
        default=None, pattern=NAME_PATTERN, description="configs/products NAME (pass criteria)"
    )

    def device_text(self) -> str:
        if isinstance(self.device, DeviceRef):
            return self.device.device_string()
        return self.device.strip()

    def device_request(self) -> str | dict[str, Any]:
        """What the session manager takes: the string, or the parts as a dict (so that
        ``profile`` may name a configs/devices profile as well as a firmware flavour)."""
        if not isinstance(self.device, DeviceRef):
            return self.device.strip()
        ref = self.device
        url = ref.url
        if ref.options:
            url += ("&" if "?" in url else "?") + urlencode(ref.options)
        out: dict[str, Any] = {"driver": ref.driver, "url": url}
        if ref.profile:
            out["profile"] = ref.profile
        return out


class WriteBody(BaseModel):
    """``POST /api/sessions/{id}/write``: the operator's explicit confirm."""

    model_config = ConfigDict(extra="forbid")

    confirm: Literal[True] = Field(description="must be true: parameters are written to the device")
    force: bool = Field(
        default=False, description="write even though the review failed the profile's limits"
    )
    reboot: bool = Field(
        default=True,
        description="reboot the device after writing where its parameters need it, to verify "
        "what the device itself says (false: the session ends done but unverified)",
    )


class Prompt(BaseModel):
    model_config = ConfigDict(extra="allow")
    text: str = ""
    target: list[float] | None = None


class Progress(BaseModel):
    model_config = ConfigDict(extra="allow")
    poses_done: int = 0
    poses_needed: int = 0
    hold: float = 0.0


class ErrorInfo(BaseModel):
    model_config = ConfigDict(extra="allow")
    code: str
    message: str
    hint: str | None = None


class SessionSnapshot(BaseModel):
    """``GET /api/sessions/{id}`` (docs/contracts.md section 6 lists every field).

    A session known only from the database (e.g. one interrupted by a restart)
    has ``"stored": true`` and no prompt/progress."""

    model_config = ConfigDict(extra="allow")

    id: str
    state: str
    device: dict[str, Any] | str | None = None
    prompt: Prompt | None = None
    progress: Progress | None = None
    error: ErrorInfo | None = None
    created_at: str | None = None
    updated_at: str | None = None
    serial: str | None = None
    operator: str | None = None
    plan: str | None = None


class SessionResult(BaseModel):
    """The calibration record (DESIGN section 3) plus ``params`` to be written."""

    model_config = ConfigDict(extra="allow")

    schema_: str | None = Field(default=None, alias="schema")
    params: dict[str, Any] = Field(default_factory=dict)


class CalibrationSummary(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: int
    session: str | None = None
    serial: str = ""
    pass_: bool | None = Field(default=None, alias="pass")
    created_at: str | None = None
    summary: dict[str, Any] = Field(default_factory=dict)


class CalibrationOut(CalibrationSummary):
    record: dict[str, Any]


class DeviceProfile(BaseModel):
    model_config = ConfigDict(extra="allow")

    name: str
    device: str
    description: str = ""
    plan: str | None = None


class DiscoveredPort(BaseModel):
    model_config = ConfigDict(extra="allow")

    device: str
    description: str = ""


class DevicesOut(BaseModel):
    profiles: list[DeviceProfile]
    ports: list[DiscoveredPort]


class PlanOut(BaseModel):
    model_config = ConfigDict(extra="allow")

    name: str
    description: str = ""
    poses: int | None = None


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: bool
    sessions_engine: bool
    version: str
    station_id: str
    live_sessions: int
