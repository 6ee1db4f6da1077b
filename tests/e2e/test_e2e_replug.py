"""A serial IMU unplugged and plugged back in while collecting (issue 10): the pty of the
simulated device closes (the station's reads fail, the port vanishes) and a new one comes
up at the same stable path, as a USB serial device comes back at its
``/dev/serial/by-id`` name. The session waits in ``reconnecting``, refuses another device
at that path, and continues with the same device: poses kept, one recording with one
monotonic clock, nothing lost outside the gap."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from e2e_helpers import wait_for_state

from drivers.simulated.serial_peer import SerialPeer
from station.recordings.imurec import read_imurec
from station.sessions.signature import MIN_POSES

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def lost_outside_gaps(t: np.ndarray, gap_s: float = 0.5) -> int:
    """Samples missing between consecutive samples, gaps of ``gap_s`` or more not counted."""
    dt = np.diff(t)
    step = float(np.median(dt))
    small = dt < gap_s
    return int(np.clip(np.rint(dt[small] / step).astype(int) - 1, 0, None).sum())


def reviewed_with_one_recording(api, sid: str, poses_before: int) -> tuple[dict, np.ndarray]:
    """Wait for review after a resume: no error, the poses kept, one recording across the
    gap (one monotonic device clock, nothing lost outside the gap). (snapshot, its t)."""
    snap = wait_for_state(api, sid, {"review"}, 150)
    assert snap["error"] is None and snap["review"] is not None
    assert snap["progress"]["poses_done"] >= max(poses_before, 14)
    rows = read_imurec(snap["recording"]["path"]).rows
    assert rows.shape[0] == snap["recording"]["samples"]  # one file across the gap
    t = rows[:, 0]
    assert (t[1:] > t[:-1]).all(), "one monotonic device clock across the gap"
    assert lost_outside_gaps(t) == 0
    return snap, t


def snap_of(api, sid: str) -> dict:
    return api.get(f"/api/sessions/{sid}").json()


def wait_until(api, sid: str, cond, timeout: float, what: str) -> dict:
    end = time.monotonic() + timeout
    while True:
        snap = snap_of(api, sid)
        if cond(snap):
            return snap
        assert snap["state"] not in ("failed", "cancelled"), snap["error"]
        assert time.monotonic() < end, f"{what}: {snap['state']} {snap.get('reconnect')}"
        time.sleep(0.1)


@pytest.fixture
def peer(request, tmp_path: Path):
    fmt, power_cycle = request.param
    # the stable name udev would make for the adapter (the pty behind it changes)
    link = tmp_path / f"usb-Station_SIM_IMU_SERSIM-31-{fmt}-if00-port0"
    p = SerialPeer(fmt, rate_hz=50.0, speed=20.0, seed=31, warmup_s=60.0, link=str(link))
    p.start()
    p.power_cycle = power_cycle
    yield p
    p.stop()


@pytest.mark.parametrize(
    "peer",
    [("csv", True), ("vectornav", False)],
    ids=["csv-power-cycled", "vectornav-clock-runs-on"],
    indirect=True,
)
def test_serial_replug_at_the_same_path_resumes_and_refuses_another_device(api, peer):
    first_pty = peer.pty_path
    device = f"serial:{peer.path}?baud=921600&format={peer.fmt}&rate=50"
    sid = api.post(
        "/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20, "reconnect_s": 90}
    ).json()["id"]
    snap = wait_until(api, sid, lambda s: s["progress"]["poses_done"] >= 4, 120, "4 poses")
    peer.unplug()
    snap = wait_for_state(api, sid, {"reconnecting"}, 30)
    before = snap["progress"]["poses_done"]
    assert before >= 4
    assert snap["prompt"]["kind"] == "reconnect" and "Plug it back in" in snap["prompt"]["text"]
    assert "disconnected" in snap["reconnect"]["reason"]
    time.sleep(1.0)  # the station keeps trying a path that is not there
    assert snap_of(api, sid)["state"] == "reconnecting"

    # another device at the same path: refused, the session keeps waiting
    peer.replug(unique_id="SERSIM-999", power_cycle=True)
    snap = wait_until(
        api, sid, lambda s: "SERSIM-999" in str(s["reconnect"].get("last_error")), 60, "refusal"
    )
    assert snap["state"] == "reconnecting"
    text = snap["reconnect"]["last_error"]
    assert "different device" in text and "SERSIM-31" in text
    assert "SERSIM-999" in snap["prompt"]["text"]

    # the right device comes back at the same path (another pty behind it)
    peer.unplug()
    peer.replug(unique_id="SERSIM-31", power_cycle=peer.power_cycle)
    assert peer.pty_path != first_pty or peer.replugs == 2
    t_back = time.monotonic()
    snap = wait_until(api, sid, lambda s: (s.get("reconnect") or {}).get("resumed"), 60, "resume")
    resume_s = time.monotonic() - t_back
    assert resume_s < 60
    reviewed_with_one_recording(api, sid, before)
    result = api.get(f"/api/sessions/{sid}/result").json()
    assert result["recording"]["breaks"], "the reconnect seam is a break between poses"


@pytest.fixture
def can_channel():
    from drivers.simulated.can_node import SimulatedCanNode

    yield f"replug-{time.monotonic_ns()}"  # virtual buses are shared per process
    SimulatedCanNode.stop_shared()


@pytest.mark.parametrize("power_cycle", [True, False], ids=["power-cycled", "clock-runs-on"])
def test_can_node_pulled_resumes_with_the_same_unique_id_only(api, can_channel, power_cycle):
    from drivers.simulated.can_node import _SHARED

    device = (
        f"can:virtual:{can_channel}?protocol=dronecan&node=42&simulate=1&speed=50&seed=3&rate=50"
        "&timeout=2"  # a loaded machine: the node answers late, not never
    )
    sid = api.post(
        "/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20, "reconnect_s": 90}
    ).json()["id"]
    snap = wait_until(api, sid, lambda s: s["progress"]["poses_done"] >= 4, 120, "4 poses")
    node = next(n for key, n in _SHARED.items() if key[0] == f"virtual:{can_channel}")
    uid = node.unique_id.hex()
    node.unplug()  # silent: no NodeStatus, no RawIMU, no answers
    snap = wait_for_state(api, sid, {"reconnecting"}, 30)
    before = snap["progress"]["poses_done"]
    assert "went silent" in snap["reconnect"]["reason"]
    time.sleep(1.0)
    assert snap_of(api, sid)["state"] == "reconnecting"

    # node 42 again, but another unit (another unique id): refused
    node.replug(unique_seed=99, power_cycle=False)  # its clock: not the session's concern
    other = node.unique_id.hex()
    snap = wait_until(
        api, sid, lambda s: other in str(s["reconnect"].get("last_error")), 60, "refusal"
    )
    assert snap["state"] == "reconnecting" and uid in snap["reconnect"]["last_error"]

    node.unplug()
    node.unique_id = bytes.fromhex(uid)  # the session's own node is plugged back in
    node.replug(power_cycle=power_cycle)
    snap = wait_until(api, sid, lambda s: (s.get("reconnect") or {}).get("resumed"), 60, "resume")
    reviewed_with_one_recording(api, sid, before)
    if not power_cycle:  # the gap the clock ran on through is closed for the fit
        closed = api.get(f"/api/sessions/{sid}/result").json()["recording"]["breaks"]
        assert closed and closed[0]["gap_s"] > 1.0


def test_can_adapter_pulled_resumes_on_a_reopened_bus(api, can_channel):
    """The USB-CAN adapter goes, not the node: the station's own bus fails under it (a
    receive error, at once), is shut down and opened again until the node answers."""
    from e2e_helpers import manager_of

    device = (
        f"can:virtual:{can_channel}?protocol=dronecan&node=42&simulate=1&speed=50&seed=4&rate=50"
        "&timeout=2"
    )
    sid = api.post(
        "/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20, "reconnect_s": 90}
    ).json()["id"]
    snap = wait_until(api, sid, lambda s: s["progress"]["poses_done"] >= 4, 120, "4 poses")
    before = snap["progress"]["poses_done"]
    driver = manager_of(api).get(sid).driver
    old_bus = driver.bus
    old_bus.shutdown()  # what python-can does when the adapter vanishes: recv fails
    snap = wait_until(api, sid, lambda s: (s.get("reconnect") or {}).get("resumed"), 60, "resume")
    assert "CAN bus" in snap["reconnect"]["reason"] and "failed" in snap["reconnect"]["reason"]
    assert driver.bus is not None and driver.bus is not old_bus  # opened again
    snap = wait_for_state(api, sid, {"review"}, 150)
    assert snap["error"] is None and snap["progress"]["poses_done"] >= max(before, 14)
    t = read_imurec(snap["recording"]["path"]).rows[:, 0]
    assert (t[1:] > t[:-1]).all() and lost_outside_gaps(t) == 0


@pytest.mark.parametrize("power_cycle", [True, False], ids=["power-cycled", "clock-runs-on"])
def test_dbc_imu_pulled_resumes_with_the_same_serial_only(api, can_channel, power_cycle):
    """A DBC-described CAN IMU (no unique id on the bus: its identity is the serial
    parameter the mapping names) pulled while collecting: another unit with another serial
    is refused, the same one resumes the session, one recording across the gap."""
    from drivers.simulated.can_node import _SHARED

    device = (
        f"can:virtual:{can_channel}?protocol=dbc&map=configs/can/imu.toml&simulate=1"
        "&speed=50&seed=5&rate=50&timeout=2"  # a loaded machine: late answers, not none
    )
    sid = api.post(
        "/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20, "reconnect_s": 90}
    ).json()["id"]
    snap = wait_until(api, sid, lambda s: s["progress"]["poses_done"] >= 4, 120, "4 poses")
    node = next(n for key, n in _SHARED.items() if key[:2] == (f"virtual:{can_channel}", "dbc"))
    serial = f"{node.mapping.kind}-{node.serial}"  # DbcDriver._identity
    assert snap["device"]["unique_id"] == serial
    node.unplug()  # silent: no sample frames, no acknowledges
    snap = wait_for_state(api, sid, {"reconnecting"}, 30)
    before = snap["progress"]["poses_done"]
    assert "went silent" in snap["reconnect"]["reason"]
    time.sleep(1.0)
    assert snap_of(api, sid)["state"] == "reconnecting"

    # another IMU of the same type on the bus (another serial): refused, still waiting
    node.replug(unique_seed=99, power_cycle=True)
    other = f"{node.mapping.kind}-{node.serial}"
    assert other != serial
    snap = wait_until(
        api, sid, lambda s: other in str(s["reconnect"].get("last_error")), 60, "refusal"
    )
    assert snap["state"] == "reconnecting" and serial in snap["reconnect"]["last_error"]

    node.unplug()
    node.replug(unique_seed=5, power_cycle=power_cycle)  # the session's own IMU is back
    assert f"{node.mapping.kind}-{node.serial}" == serial
    snap = wait_until(api, sid, lambda s: (s.get("reconnect") or {}).get("resumed"), 60, "resume")
    snap, t = reviewed_with_one_recording(api, sid, before)
    breaks = api.get(f"/api/sessions/{sid}/result").json()["recording"]["breaks"]
    if power_cycle:  # the restarted clock continues one step after the recording: no gap
        assert np.all(np.diff(t) < 0.5)
    else:  # the gap the clock ran on through is closed for the fit
        assert breaks and breaks[0]["gap_s"] > 1.0


@pytest.fixture
def anonymous_peer(tmp_path: Path):
    """A plain CSV serial IMU that sends no id (``params=none``): only its port names it."""
    link = tmp_path / "usb-Plain_CSV_IMU-if00-port0"
    p = SerialPeer("csv", rate_hz=50.0, speed=20.0, seed=41, warmup_s=60.0, link=str(link))
    p.start()
    yield p
    p.stop()


def test_a_device_known_only_by_its_port_is_told_apart_by_its_reading(api, anonymous_peer):
    """Another unit of the same type on the same port has the same identity: its reading
    of gravity, against what the session's poses so far predict, refuses it; the unit of
    the session is taken back, and the check's samples are not in the recording."""
    peer = anonymous_peer
    device = f"serial:{peer.path}?baud=921600&format=csv&rate=50&params=none"
    sid = api.post(
        "/api/sessions", json={"device": device, "poses": 24, "warmup_s": 20, "reconnect_s": 120}
    ).json()["id"]
    snap = wait_until(api, sid, lambda s: s["progress"]["poses_done"] >= 13, 150, "13 poses")
    assert snap["device"]["identity_source"] == "port"
    peer.unplug()
    snap = wait_for_state(api, sid, {"reconnecting"}, 30)
    before = snap["progress"]["poses_done"]

    # another unit of the same type at the same path: same identity, another reading
    peer.replug(unit_seed=4242, power_cycle=True)
    snap = wait_until(
        api, sid, lambda s: "different unit" in str(s["reconnect"].get("last_error")), 90, "refusal"
    )
    assert snap["state"] == "reconnecting"
    check = snap["reconnect"]["reading_check"]
    assert check["checked"] is True and check["ok"] is False
    worst = max(abs(v["error"]) - v["limit"] for v in check["imus"].values())
    assert worst > 0
    assert "plug in the unit this session calibrates" in snap["prompt"]["text"]

    # the session's own unit comes back
    peer.unplug()
    peer.replug(unit_seed=41, power_cycle=True)
    snap = wait_until(api, sid, lambda s: (s.get("reconnect") or {}).get("resumed"), 90, "resume")
    check = snap["reconnect"]["reading_check"]
    assert check["checked"] is True and check["ok"] is True, check
    for v in check["imus"].values():
        assert abs(v["error"]) <= v["limit"] and v["poses"] >= MIN_POSES
    reviewed_with_one_recording(api, sid, before)
    result = api.get(f"/api/sessions/{sid}/result").json()
    assert result["recording"]["breaks"], "the reconnect seam is a break between poses"
