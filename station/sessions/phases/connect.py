"""Connect: open the driver, identify the device and its IMUs, one stream per IMU."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from drivers.base import ImuInfo
from station.sessions.link import DeviceLink
from station.sessions.phases import reconnect
from station.sessions.stream import SensorStream

if TYPE_CHECKING:
    from station.sessions.session import Session


def run(s: Session) -> None:
    s.events.publish("state", {"from": None, "to": "connecting", "reason": "created"})
    s.set_prompt("Connecting to the device…", None)
    driver = s.driver_factory(s.cfg.device)
    s.driver = driver
    s.check_cancel()
    info = driver.open()
    with s.lock:
        s.info = info
        if not s.cfg.serial:
            s.cfg.serial = info.unique_id
    device_id = s.store_call(
        "upsert_device", info.unique_id, info.kind, s.cfg.serial, info.firmware, info.name
    )
    s.store_call("update_session", s.id, device_id=device_id, serial=s.cfg.serial)
    rot = driver.board_rotation()
    s.board_rotation = None if rot is None else np.asarray(rot, float).reshape(3, 3)
    streams = [
        SensorStream(imu, _recording_path(s, i, imu), primary=i == 0)
        for i, imu in enumerate(info.imus or [ImuInfo(0)])
    ]
    for stream in streams:
        stream.convention = driver.convention(stream.instance)
    with s.lock:
        s.streams = streams
    # the sequence's frame: a fixture slot's (body → fixture), else the vehicle's
    frame = s.board_rotation
    if s.cfg.slot_rotation is not None:  # a flight controller in a fixture slot: both
        slot = np.asarray(s.cfg.slot_rotation, float).reshape(3, 3)
        frame = slot if frame is None else slot @ frame
    for stream in streams:
        s.sequencer.join(s.id, s, s.pid(stream), frame)
    s.link = DeviceLink(
        driver,
        {st.instance: st for st in streams},
        check_cancel=s.check_cancel,
        no_data_timeout_s=s.cfg.no_data_timeout_s,
        on_lost=lambda exc: reconnect.run(s, exc),
        state_fn=lambda: s.state,
    )
    driver.set_corrected_output(False)
    if s.plan.thermal is not None:  # the messages with each IMU's temperature (DESIGN 13)
        driver.require_temperature()
    driver.start(s.cfg.rate_hz)


def _recording_path(s: Session, index: int, imu: ImuInfo):  # -> Path | None
    """The first IMU keeps the session's recording path; others get ``.imuN`` beside it."""
    path = s.cfg.recording_path
    if path is None or index == 0:
        return path
    return path.with_name(f"{path.stem}.imu{imu.instance}{path.suffix}")
