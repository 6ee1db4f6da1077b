"""The operator is never stranded (issues 9, 10, 11): a lost device is waited for
with a plain banner, an interrupted session offers its poses, finishing asks first
and is refused below the fit's minimum without losing anything, a session with no
pose for a while says why, several IMUs show side by side, and the current prompt,
hold ring and progress stay above the fold from 1024×768 to 1920×1080.

Real ``station serve`` + simulated devices (``sim:`` in the station, a simulated
ArduPilot over TCP in this process) for every case, a restart included (SIGKILL, then
the same data folder); one route stub (``page.route``) for a snapshot no real session
gives (the pose count of an interrupted session whose device is gone).
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from test_operator_page import banner, finish_now, start_from_page, visible

pytestmark = pytest.mark.browser

#: every banner / prompt text the reconnect step showed, recorded as it appears
RECORD_RECONNECT = """
window.__reconnect = [];
document.addEventListener('DOMContentLoaded', () => {
  const obs = new MutationObserver(() => {
    const b = document.querySelector('#banner');
    const title = document.querySelector('#banner-title').textContent;
    if (b.hidden || !title.startsWith('Plug the device back in')) return;
    const entry = {title, text: b.innerText, prompt: document.querySelector('#prompt-text').textContent,
                   collect: !document.querySelector('#view-collect').hidden};
    const last = window.__reconnect[window.__reconnect.length - 1];
    if (!last || last.text !== entry.text || last.prompt !== entry.prompt) window.__reconnect.push(entry);
  });
  obs.observe(document.body, {subtree: true, childList: true, characterData: true, attributes: true});
});
"""


#: the brief's device: unplugged 40 device-s in, back after 3 wall s
UNPLUG = "sim:?speed=50&unplug_after=40&replug_s=3"


def _replug_s_known() -> bool:
    """drivers/options.py lists the sim's options; replug_s is read by drivers/sim.py."""
    from drivers.options import OPTIONS

    return "replug_s" in OPTIONS.get("sim", {})


@pytest.mark.slow
def test_unplugged_device_is_waited_for_with_a_plain_banner(page: object, station: object) -> None:
    page.add_init_script(RECORD_RECONNECT)  # type: ignore[attr-defined]
    # without replug_s in the option list the device comes back at once: the banner
    # shows for a moment only, the observer still records it
    device = UNPLUG if _replug_s_known() else "sim:?speed=50&unplug_after=40"
    sid = start_from_page(page, station, device, "DUT-RC-1")
    visible(page, "collect")
    page.wait_for_function("window.__reconnect.length > 0", timeout=40_000)  # type: ignore[attr-defined]
    seen = page.evaluate("window.__reconnect[0]")  # type: ignore[attr-defined]
    assert seen["title"] == "Plug the device back in: the session will continue", seen
    # plain words: no file path, no command line, no driver text
    assert not re.search(r"station calibrate|/tmp/|\.jsonl|Traceback|Errno", seen["text"]), seen
    assert re.search(r"\d+ poses? kept", seen["text"]), seen
    # no stale pose prompt while the device is away, and the poses step stays on screen
    assert seen["prompt"] == "Device disconnected: plug it back in", seen
    assert seen["collect"], seen
    if page.is_visible("#banner"):  # type: ignore[attr-defined]
        page.shots("reconnecting")  # type: ignore[attr-defined]
    kept = int(re.search(r"(\d+) poses? kept", seen["text"]).group(1))
    # the same device comes back: the banner goes, the session collects again, poses kept
    page.wait_for_function(  # type: ignore[attr-defined]
        "document.querySelector('#banner').hidden", timeout=40_000
    )
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    assert snap["state"] in ("collecting", "fitting", "review"), snap["state"]
    assert snap["reconnect"]["resumed"] is True
    assert len(snap["poses"]) >= kept
    if snap["state"] == "collecting":
        visible(page, "collect")
        assert page.inner_text("#prompt-text") != "Device disconnected: plug it back in"
    assert "The device is back" in page.inner_text("#messages") or snap["state"] != "collecting"
    page.shots("reconnected")  # type: ignore[attr-defined]
    station.api("POST", f"/api/sessions/{sid}/cancel")


def test_finish_asks_first_and_below_the_minimum_keeps_collecting(
    page: object, station: object
) -> None:
    # the simulated operator stays at the warm-up pose: the session stays below the minimum
    sid = start_from_page(page, station, "sim:?speed=50&seed=4&hold=600", "DUT-FIN-1")
    visible(page, "collect")
    page.wait_for_function("Number(document.querySelector('#poses-done').textContent) >= 1")
    # F opens a confirmation that says what the fit would lack; "keep collecting" is the default
    page.keyboard.press("f")  # type: ignore[attr-defined]
    page.wait_for_selector("#finish-dialog[open]")  # type: ignore[attr-defined]
    lacks = page.inner_text("#finish-lacks")  # type: ignore[attr-defined]
    needed = station.api("GET", f"/api/sessions/{sid}").json()["progress"]["poses_needed"]
    assert f"fewer than the plan's {needed}" in lacks, lacks
    assert page.evaluate("document.activeElement.id") == "finish-no"  # type: ignore[attr-defined]
    page.shots("finish-confirm")  # type: ignore[attr-defined]
    page.keyboard.press("Escape")  # type: ignore[attr-defined]
    assert station.api("GET", f"/api/sessions/{sid}").json()["state"] == "collecting"
    # confirmed below the fit's minimum: 409 too_few_poses, said plainly, nothing lost
    finish_now(page)
    banner(page, "Not enough poses to fit yet")
    msg = page.inner_text("#banner-message")  # type: ignore[attr-defined]
    assert "pose" in msg and msg.strip(), msg
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    assert snap["state"] == "collecting"
    visible(page, "collect")
    page.shots("finish-refused")  # type: ignore[attr-defined]
    station.api("POST", f"/api/sessions/{sid}/cancel")


def test_no_pose_for_a_while_raises_a_notice_with_the_way_out(
    page: object, station: object
) -> None:
    # the simulated operator stays 600 device-s at each pose: after the warm-up pose
    # nothing new is offered and the station says why (too close / wrong orientation)
    sid = start_from_page(page, station, "sim:?speed=100&seed=8&hold=600", "DUT-STUCK-1")
    visible(page, "collect")
    page.wait_for_selector("#pose-notice:not([hidden])", timeout=40_000)  # type: ignore[attr-defined]
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    notice = (snap.get("prompt") or {}).get("notice")
    assert notice and notice["reason"] in ("wrong_orientation", "too_close", "not_still"), snap
    text = page.inner_text("#pose-notice")  # type: ignore[attr-defined]
    titles = {
        "wrong_orientation": "Wrong orientation",
        "too_close": "Too close to an earlier pose",
        "not_still": "does not stay still",
    }
    assert titles[notice["reason"]] in text, text
    # the way out is on screen: finish now, or how many more poses are needed
    assert re.search(r"finish now|more pose", text), text
    # the time left is shown from the pace
    assert re.search(r"about \d+ (s|min) left", page.inner_text("#eta")), page.inner_text("#eta")  # type: ignore[attr-defined]
    page.shots("stuck-notice")  # type: ignore[attr-defined]
    station.api("POST", f"/api/sessions/{sid}/cancel")


# ------------------------------------------------------------- route stub
# The one case a real session cannot give (test_interrupted_banner_counts_the_poses_it_is_told)

SID = "stub-0001"


def _snapshot() -> dict:
    """An interrupted session's snapshot that lists its 14 poses."""
    return {
        "id": SID,
        "state": "failed",
        "created_at": "2026-12-17T10:00:00Z",
        "updated_at": "2026-12-17T10:05:00Z",
        "device": {"string": "sim:?seed=1", "kind": "sim", "unique_id": "SIM-1", "name": "sim"},
        "serial": "DUT-INT-1",
        "plan": "default",
        "prompt": None,
        "progress": {"poses_done": 14, "poses_needed": 24, "warmup": 1.0},
        "live": {},
        "poses": [{"index": i, "gravity": [0, 0, 1], "t": [i, i + 1]} for i in range(14)],
        "review": None,
        "write": None,
        "verify": None,
        "error": {
            "code": "interrupted",
            "message": "the session was interrupted by a station restart and its device is not reachable",
        },
        "imus": [],
        "warmup": {},
        "reconnect": None,
        "warnings": [],
    }


def _stub(page: object, snapshot: dict) -> None:
    """Answer the page's reads of session SID with ``snapshot`` (no event stream, no result)."""

    def handle(route: object) -> None:
        url = route.request.url  # type: ignore[attr-defined]
        if url.endswith("/events"):
            route.abort()  # type: ignore[attr-defined]
        elif url.endswith("/result"):
            route.fulfill(status=404, content_type="application/json", body="{}")  # type: ignore[attr-defined]
        else:
            route.fulfill(status=200, content_type="application/json", body=json.dumps(snapshot))  # type: ignore[attr-defined]

    page.route(f"**/api/sessions/{SID}**", handle)  # type: ignore[attr-defined]


# ------------------------------------------- interrupted sessions, for real
# A station killed (SIGKILL) mid-session and started again on the same data folder while
# the device is gone: the simulated flight controller (drivers/simulated/mavlink_vehicle.py)
# runs in this test process over TCP and is stopped with the station, so the restarted
# station cannot resume the session and ends it failed/interrupted (DESIGN section 6).


@dataclass
class Interrupted:
    station: Any  # conftest.Station
    long_sid: str  # collected enough poses to fit
    long_poses: int
    short_sid: str  # stopped before the fit's minimum


def _wait_poses(st: Any, sid: str, n: int, timeout: float = 90.0) -> int:
    deadline = time.monotonic() + timeout
    done = 0
    while time.monotonic() < deadline:
        snap = st.api("GET", f"/api/sessions/{sid}").json()
        assert snap["state"] in ("connecting", "warmup", "collecting"), snap.get("error")
        done = len(snap.get("poses") or [])
        if done >= n:
            return done
        time.sleep(0.2)
    raise AssertionError(f"session {sid}: {done} poses after {timeout} s, wanted {n}")


def _wait_interrupted(st: Any, sid: str, timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    snap: dict = {}
    while time.monotonic() < deadline:
        r = st.api("GET", f"/api/sessions/{sid}")
        snap = r.json() if r.status_code == 200 else {}
        if snap.get("state") == "failed":
            return snap
        time.sleep(0.3)
    raise AssertionError(f"session {sid} not failed after the restart: {snap}")


@pytest.fixture(scope="module")
def interrupted(
    tmp_path_factory: pytest.TempPathFactory, station_tools: Any
) -> Iterator[Interrupted]:
    from drivers.simulated.device import OperatorConfig
    from drivers.simulated.mavlink_vehicle import MavlinkVehicle

    tmp = tmp_path_factory.mktemp("interrupted")
    first = station_tools.start(tmp, token=station_tools.token)
    # still for 300 device-s (12 wall s) while the station connects and warms up, then posing
    posing = MavlinkVehicle(
        flavour="ardupilot", rate_hz=100.0, speed=25.0, seed=7, imus=1,
        operator=OperatorConfig(warmup_s=300.0, hold_s=(4.0, 4.5), move_s=(1.5, 2.0)),
    ).start()  # fmt: skip
    # an operator who never leaves the first pose: the session stays below the minimum
    still = MavlinkVehicle(
        flavour="ardupilot", rate_hz=100.0, speed=25.0, seed=8, imus=1,
        operator=OperatorConfig(warmup_s=1e6),
    ).start()  # fmt: skip
    try:
        sids = []
        for v, serial in ((posing, "DUT-INT-1"), (still, "DUT-INT-2")):
            r = first.api(
                "POST",
                "/api/sessions",
                json={
                    "device": v.device_string(profile="ardupilot"),
                    "warmup_s": 20,
                    "serial": serial,
                },
            )
            assert r.status_code == 201, r.text
            sids.append(r.json()["id"])
        long_poses = _wait_poses(first, sids[0], 13)
        _wait_poses(first, sids[1], 1)
        time.sleep(1.5)  # the recording reaches the disk every 0.5 s wall
        first.proc.kill()  # a hard kill: no shutdown code runs
        first.proc.wait(timeout=10)
    finally:
        posing.stop()  # the devices are gone when the station comes back
        still.stop()
    second = station_tools.start(tmp, token=station_tools.token)
    try:
        for sid in sids:
            snap = _wait_interrupted(second, sid)
            assert snap["error"]["code"] == "interrupted", snap["error"]
        yield Interrupted(second, sids[0], long_poses, sids[1])
    finally:
        station_tools.stop(second)


def test_interrupted_session_offers_fit_and_discard(page: object, interrupted: Interrupted) -> None:
    st, sid = interrupted.station, interrupted.long_sid
    page.goto(f"{st.url}/#session={sid}")  # type: ignore[attr-defined]
    assert banner(page, "station restarted") == "The station restarted during this session"
    # the restarted station knows no pose count of a session it could not resume (its
    # poses are rebuilt only with the device): the page must not invent one
    msg = page.inner_text("#banner-message")  # type: ignore[attr-defined]
    assert msg.startswith("The device was not reachable when the station came back"), msg
    assert not re.search(r"\b0 poses?\b", msg), msg
    assert page.is_visible("#banner-fit") and page.is_visible("#banner-discard")  # type: ignore[attr-defined]
    page.shots("interrupted-offer")  # type: ignore[attr-defined]
    with page.expect_response(lambda r: r.url.endswith(f"/api/sessions/{sid}/fit")) as fit:  # type: ignore[attr-defined]
        page.click("#banner-fit")  # type: ignore[attr-defined]
    assert fit.value.request.method == "POST" and fit.value.status == 200, fit.value.status
    record = fit.value.json()
    assert record["outcome"] == "not_written"
    visible(page, "review")
    assert "not written" in page.inner_text("#verdict")  # type: ignore[attr-defined]
    # the record is shown, each value to the digit of its σ (σ to 2 significant digits)
    value, sd = record["accelerometer"]["scale"][0], record["accelerometer"]["std"]["scale"][0]
    cells = page.query_selector_all('#params-table tr[data-param="accelerometer.scale.s_x"] td')  # type: ignore[attr-defined]
    shown, shown_sd = cells[1].inner_text(), cells[2].inner_text()
    assert abs(float(shown) - value) <= sd / 20 + 1e-12, (shown, value, sd)
    assert shown_sd.startswith("± ") and abs(float(shown_sd[2:]) - sd) <= sd * 0.06, (shown_sd, sd)
    assert shown != repr(value) and len(shown) < len(repr(value)), (shown, value)
    assert banner(page, "Fitted from what was collected")
    page.shots("interrupted-fitted")  # type: ignore[attr-defined]
    # nothing was written: the session is still ended, still offered for discard
    assert st.api("GET", f"/api/sessions/{sid}").json()["state"] == "failed"


def test_interrupted_session_can_be_discarded(page: object, interrupted: Interrupted) -> None:
    st, sid = interrupted.station, interrupted.long_sid
    page.goto(f"{st.url}/#session={sid}")  # type: ignore[attr-defined]
    banner(page, "station restarted")
    with page.expect_response(lambda r: r.url.endswith(f"/api/sessions/{sid}/discard")) as disc:  # type: ignore[attr-defined]
        page.click("#banner-discard")  # type: ignore[attr-defined]
    assert disc.value.request.method == "POST" and disc.value.status == 200
    banner(page, "cancelled")
    assert "Discarded" in page.inner_text("#banner-message")  # type: ignore[attr-defined]
    snap = st.api("GET", f"/api/sessions/{sid}").json()
    assert snap["state"] == "cancelled" and snap["error"]["code"] == "discarded", snap["error"]


def test_interrupted_banner_counts_the_poses_it_is_told(page: object, station: object) -> None:
    # stub: a real interrupted session whose device is gone has no poses in its snapshot
    # (the restarted station rebuilds them only after reconnecting to the device), so
    # only a stub can show that the banner counts them when the snapshot has them
    _stub(page, _snapshot())
    page.goto(f"{station.url}/#session={SID}")  # type: ignore[attr-defined]
    banner(page, "station restarted")
    assert "14 poses were collected" in page.inner_text("#banner-message")  # type: ignore[attr-defined]


def test_resumed_session_says_so(
    page: object, tmp_path_factory: pytest.TempPathFactory, station_tools: Any
) -> None:
    # a real restart: the station is SIGKILLed mid-session and started again on the same
    # data folder; the in-process simulated device is reachable again, so the session
    # resumes with the poses its recording holds (DESIGN section 6)
    tmp = tmp_path_factory.mktemp("resume")
    first = station_tools.start(tmp, token=station_tools.token)
    try:
        r = first.api(
            "POST",
            "/api/sessions",
            json={"device": "sim:?speed=5&seed=6&warmup=6", "warmup_s": 5, "serial": "DUT-RES-1"},
        )
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        before = _wait_poses(first, sid, 4)
        time.sleep(1.5)  # the recording reaches the disk every 0.5 s wall
    finally:
        first.proc.kill()
        first.proc.wait(timeout=10)
    second = station_tools.start(tmp, token=station_tools.token)
    try:
        page.goto(f"{second.url}/#session={sid}")  # type: ignore[attr-defined]
        visible(page, "collect", timeout=60_000)
        page.wait_for_selector("#resume-note:not([hidden])")  # type: ignore[attr-defined]
        note = page.inner_text("#resume-note")  # type: ignore[attr-defined]
        m = re.fullmatch(r"Resumed after a station restart: (\d+) poses? kept", note)
        assert m, note
        snap = second.api("GET", f"/api/sessions/{sid}").json()
        assert snap["warmup"]["resumed"] is True
        # every pose held before the kill is kept, and the note says how many (the
        # station's count after the replay; more may have come since)
        kept = snap["progress"]["resumed_poses"]
        assert int(m.group(1)) == kept >= before, (note, kept, before)
        # the time left from the pace, and one pose count: "Pose k+1 of n" follows k done of n
        page.wait_for_function(  # type: ignore[attr-defined]
            "/^about \\d+ (s|min) left/.test(document.querySelector('#eta').textContent)"
        )
        shown = page.evaluate(  # type: ignore[attr-defined]
            """() => ({done: document.querySelector('#poses-done').textContent,
                      needed: document.querySelector('#poses-needed').textContent,
                      prompt: document.querySelector('#prompt-text').textContent})"""
        )
        assert int(shown["needed"]) == snap["progress"]["poses_needed"], (shown, snap["progress"])
        k = re.match(r"Pose (\d+) of (\d+)", shown["prompt"])
        if k:  # between poses the prompt may say something else (a pose accepted)
            assert (int(k.group(1)), k.group(2)) == (int(shown["done"]) + 1, shown["needed"]), shown
        page.shots("resumed")  # type: ignore[attr-defined]
        second.api("POST", f"/api/sessions/{sid}/cancel")
    finally:
        station_tools.stop(second)


def test_tiles_and_wrong_orientation(page: object, station: object) -> None:
    # a real face-plan session (cube6: six named tiles, ±30°): the simulated operator
    # holds each pose 600 device-s (15 wall s at speed 40), so a tile is done, another is
    # current, and the still device in the wrong place raises the wrong-orientation
    # notice after STUCK_S (30 device-s: under a second)
    r = station.api(
        "POST",
        "/api/sessions",
        json={"device": "sim:?speed=40&seed=8&hold=600", "plan": "cube6", "warmup_s": 5,
              "serial": "DUT-TILES-1"},
    )  # fmt: skip
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    page.goto(f"{station.url}/#session={sid}")  # type: ignore[attr-defined]
    visible(page, "collect", timeout=60_000)
    page.wait_for_selector("#tiles:not([hidden])")  # type: ignore[attr-defined]
    page.wait_for_selector("#pose-notice:not([hidden])", timeout=40_000)  # type: ignore[attr-defined]
    page.wait_for_selector("#tiles li.tile.current.wrong")  # type: ignore[attr-defined]
    # the page follows the station a poll behind: compare once both tell the same tiles
    deadline = time.monotonic() + 20
    while True:
        snap = station.api("GET", f"/api/sessions/{sid}").json()
        tiles = snap["tiles"]
        states = page.eval_on_selector_all(  # type: ignore[attr-defined]
            "#tiles li[data-tile]", "els => els.map(e => [e.dataset.tile, e.className])"
        )
        if [s[0] + s[1].split()[1] for s in states] == [t["id"] + t["state"] for t in tiles]:
            break
        assert time.monotonic() < deadline, (states, tiles)
        time.sleep(0.2)
    notice = snap["prompt"]["notice"]
    assert snap["state"] == "collecting" and notice["reason"] == "wrong_orientation", notice
    # the page's tiles are the station's, in its order, each in its state; the current
    # one marked wrong
    assert [s[0] for s in states] == [t["id"] for t in tiles], (states, tiles)
    want = [f"tile {t['state']}{' wrong' if t['state'] == 'current' else ''}" for t in tiles]
    assert [s[1] for s in states] == want, (states, tiles)
    assert [t["state"] for t in tiles].count("current") == 1 and "done" in [
        t["state"] for t in tiles
    ]
    tol = next(t for t in tiles if t["state"] == "current")["tolerance_deg"]
    assert f"±{tol:g}°" in page.inner_text("#tiles")  # type: ignore[attr-defined]
    assert "turn until the tile lights" in page.inner_text("#tiles")  # type: ignore[attr-defined]
    assert "Wrong orientation" in page.inner_text("#pose-notice")  # type: ignore[attr-defined]
    page.shots("tiles")  # type: ignore[attr-defined]
    station.api("POST", f"/api/sessions/{sid}/cancel")


# ------------------------------------------------ several IMUs, for real
# A simulated two-IMU ArduPilot board over TCP (fresh: its sensor IDs need the reboot),
# one session for both IMUs: review side by side, then a write without the reboot.


@dataclass
class Board:
    vehicle: Any
    sid: str


def _two_imu_board(seed: int) -> Any:
    """A simulated two-IMU ArduPilot board, started: still for 200 device-s (13 wall s
    at speed 15) while the station connects and warms up, then 40 poses."""
    from drivers.simulated.device import OperatorConfig
    from drivers.simulated.mavlink_vehicle import MavlinkVehicle

    return MavlinkVehicle(
        flavour="ardupilot", rate_hz=100.0, speed=15.0, seed=seed, imus=2, fresh=True,
        reboot_s=1.0,
        operator=OperatorConfig(warmup_s=200.0, hold_s=(4.0, 4.5), move_s=(1.5, 2.0), poses=40),
    ).start()  # fmt: skip


def _start_board_session(station: Any, v: Any, serial: str) -> str:
    """A 14-pose session on board ``v``; its id. Two IMUs' MAVLink streams are this
    process's work, so a loaded machine answers parameter reads late: 5 s per read
    (the driver's param_timeout) instead of 1 s."""
    r = station.api(
        "POST",
        "/api/sessions",
        json={"device": v.device_string(profile="ardupilot", param_timeout=5), "poses": 14,
              "warmup_s": 20, "serial": serial},
    )  # fmt: skip
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.fixture(scope="module")
def board(station: Any) -> Iterator[Board]:
    v = _two_imu_board(seed=11)
    try:
        sid = _start_board_session(station, v, "DUT-IMUS-1")
        deadline = time.monotonic() + 180
        snap: dict = {}
        while time.monotonic() < deadline:
            snap = station.api("GET", f"/api/sessions/{sid}").json()
            if snap["state"] == "review":
                break
            assert snap["state"] not in ("failed", "cancelled"), snap["error"]
            time.sleep(0.3)
        assert snap["state"] == "review", (snap["state"], snap["progress"], snap["prompt"])
        yield Board(v, sid)
    finally:
        station.api("POST", f"/api/sessions/{sid}/cancel")
        v.stop()


def test_several_imus_side_by_side(page: object, station: object, board: Board) -> None:
    snap = station.api("GET", f"/api/sessions/{board.sid}").json()
    review = snap["review"]
    page.goto(f"{station.url}/#session={board.sid}")  # type: ignore[attr-defined]
    visible(page, "review")
    page.wait_for_selector("#imus-card:not([hidden])")  # type: ignore[attr-defined]
    rows = page.eval_on_selector_all(  # type: ignore[attr-defined]
        "#imus-table tr[data-imu]", "els => els.map(e => e.innerText)"
    )
    labels = [imu["label"] for imu in snap["imus"]]  # the board's own numbering
    assert len(rows) == 2 and [r.split("\t")[0] for r in rows] == labels, (rows, labels)
    for row, imu in zip(rows, snap["imus"], strict=True):
        # each IMU's own sensor id and its own accel bias (3 significant digits)
        assert str(imu["sensor"]["accel_id"]) in row, (row, imu["sensor"])
        b_x = float(row.split("\t")[4].split(" · ")[0])
        assert b_x == pytest.approx(imu["accelerometer"]["bias"][0], rel=6e-3, abs=1e-6), row
    (agreement,) = review["agreement"]
    agree = page.inner_text("#agreement-table")  # type: ignore[attr-defined]
    limit = agreement["limit"]
    assert agreement["label"] == f"{labels[1]} agrees with {labels[0]} (after calibration)"
    assert agreement["label"] in agree and f"≤ {limit:g} m/s²" in agree, agree
    assert ("PASS" if agreement["value"] <= limit else "FAIL") in agree, agree
    assert re.search(r"\d m/s²", agree), agree
    checks = page.inner_text("#checks-table")  # type: ignore[attr-defined]
    every = review["checks"] + [c for c in review["agreement"] if c not in review["checks"]]
    passed = sum(bool(c["pass"]) for c in every)
    assert f"{passed} of {len(every)} checks pass" in checks, checks
    offset_max = review["profile"]["limits"]["accel_offset_max"]
    assert f"{labels[1]}: Accelerometer offset, largest axis" in checks, checks
    assert f"≤ {offset_max:g} m/s²" in checks, checks
    # the confirm dialog offers to write without the reboot (then unverified)
    assert review["reboot_required"] is True
    page.click("#write-button")  # type: ignore[attr-defined]
    page.wait_for_selector("#confirm-dialog[open]")  # type: ignore[attr-defined]
    assert page.is_visible("#confirm-noreboot-field")  # type: ignore[attr-defined]
    page.shots("imus")  # type: ignore[attr-defined]
    page.click("#confirm-no")  # type: ignore[attr-defined]
    assert station.api("GET", f"/api/sessions/{board.sid}").json()["state"] == "review"


# ------------------------------------------------------------ above the fold

FOLD = """() => {
  const out = {};
  for (const id of ['prompt-text', 'cv-hold', 'poses-done', 'eta', 'finish-button']) {
    const r = document.getElementById(id).getBoundingClientRect();
    out[id] = {bottom: r.bottom, right: r.right, height: r.height, width: r.width};
  }
  out.vh = innerHeight; out.vw = innerWidth;
  out.scrollTop = document.querySelector('main').scrollTop;
  out.pics = document.getElementById('cv-now').getBoundingClientRect().width;
  return out;
}"""


@pytest.mark.slow
def test_prompt_ring_and_progress_above_the_fold(page: object, station: object) -> None:
    sid = start_from_page(page, station, "sim:?speed=5&seed=5", "DUT-FOLD-1")
    visible(page, "collect", timeout=60_000)
    widths = {}
    for w, h in ((1024, 768), (1280, 800), (1920, 1080)):
        page.set_viewport_size({"width": w, "height": h})  # type: ignore[attr-defined]
        page.wait_for_timeout(300)  # type: ignore[attr-defined]
        m = page.evaluate(FOLD)  # type: ignore[attr-defined]
        assert m["scrollTop"] == 0
        for key in ("prompt-text", "cv-hold", "poses-done", "eta", "finish-button"):
            assert m[key]["bottom"] <= h and m[key]["right"] <= w, (w, h, key, m)
        assert m["cv-hold"]["height"] > 100, m
        widths[w] = m["pics"]
        page.shots(f"fold-{w}x{h}")  # type: ignore[attr-defined]
    # large screens use the space: the pictures grow with the window
    assert widths[1920] > widths[1024] * 1.3, widths
    station.api("POST", f"/api/sessions/{sid}/cancel")


def test_warmup_that_keeps_restarting_says_why(page: object, station: object) -> None:
    # a real session whose simulated operator starts posing 3 device-s in: the 30 s
    # warm-up restarts at every move, and after a few restarts the station says why
    r = station.api(
        "POST",
        "/api/sessions",
        json={"device": "sim:?speed=50&seed=6&warmup=3", "warmup_s": 30, "serial": "DUT-WU-1"},
    )
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    page.goto(f"{station.url}/#session={sid}")  # type: ignore[attr-defined]
    visible(page, "warmup")
    page.wait_for_selector("#warmup-notice:not([hidden])", timeout=60_000)  # type: ignore[attr-defined]
    text = page.inner_text("#warmup-notice")  # type: ignore[attr-defined]
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    station.api("POST", f"/api/sessions/{sid}/cancel")
    assert snap["state"] == "warmup", snap["state"]
    notice = snap["prompt"]["notice"]
    from station.sessions.phases.warmup import WARMUP_STUCK_RESTARTS

    assert notice["reason"] == "warmup_restarts", notice
    assert notice["restarts"] >= WARMUP_STUCK_RESTARTS, notice
    assert text.startswith("The warm-up keeps restarting"), text
    # the count the page shows is one the station reached (it may have restarted again)
    n = int(re.search(r"restarted (\d+) times", text).group(1))
    assert WARMUP_STUCK_RESTARTS <= n <= notice["restarts"], (text, notice)
    assert "Likely cause" in text, text


def test_write_progress_over_all_imus_and_unverified_done(
    page: object, station: object, board: Board
) -> None:
    # the same two-IMU session, written from the page without the reboot its IDs need.
    # The board's ~1 % misalignment, which ArduPilot does not store, leaves the written
    # values' residual above the profile's limit: the page writes a failed review only
    # once the operator ticks "Write anyway", which names the failed checks
    snap = station.api("GET", f"/api/sessions/{board.sid}").json()
    assert snap["state"] == "review", snap["state"]
    page.goto(f"{station.url}/#session={board.sid}")  # type: ignore[attr-defined]
    visible(page, "review")
    page.wait_for_selector("#write-button:not([disabled])", timeout=30_000)  # type: ignore[attr-defined]
    page.click("#write-button")  # type: ignore[attr-defined]
    page.wait_for_selector("#confirm-dialog[open]")  # type: ignore[attr-defined]
    failed = [c for c in snap["review"]["checks"] if not c["pass"]]
    force_field = page.locator("#confirm-force-field")  # type: ignore[attr-defined]
    if failed:
        assert force_field.is_visible()
        assert page.is_disabled("#confirm-yes")  # type: ignore[attr-defined]
        named = page.inner_text("#confirm-force-checks")  # type: ignore[attr-defined]
        assert all((c.get("label") or c["name"]) in named for c in failed), named
        page.check("#confirm-force")  # type: ignore[attr-defined]
        assert not page.is_disabled("#confirm-yes")  # type: ignore[attr-defined]
    else:
        assert not force_field.is_visible()
    assert snap["review"].get("reboot_required"), snap["review"]
    page.check("#confirm-noreboot")  # type: ignore[attr-defined]
    page.click("#confirm-yes")  # type: ignore[attr-defined]
    page.wait_for_function(  # type: ignore[attr-defined]
        "document.querySelector('#write-verdict').textContent === 'Written, not verified'",
        timeout=90_000,
    )
    visible(page, "write")
    snap = station.api("GET", f"/api/sessions/{board.sid}").json()
    assert snap["state"] == "done", snap["state"]
    write, verify = snap["write"], snap["verify"]
    labels = [imu["label"] for imu in snap["imus"]]
    # one count over every parameter of both IMUs
    names = {w["name"] for w in write["writes"]}
    assert any(n.startswith("INS_ACC2") for n in names) and any(
        n.startswith("INS_ACCOFFS") for n in names
    ), names
    ok = sum(bool(w["ok"]) for w in write["writes"])
    total = max(int(write.get("total") or 0), len(write["writes"]))
    assert page.inner_text("#writes-count") == f"{ok} of {total} written and read back OK"  # type: ignore[attr-defined]
    assert ok == total
    assert verify["unverified"] and not verify.get("reboot")
    box = page.inner_text("#verify-box")  # type: ignore[attr-defined]
    assert "not verified" in box and verify["unverified"] in box, box
    assert all(label in box for label in labels), box  # each IMU's check after writing
    for c in verify.get("device_checks") or []:
        assert c["name"] in box, (c, box)
    page.shots("written-unverified")  # type: ignore[attr-defined]


def _wait_state(st: Any, sid: str, state: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    snap: dict = {}
    while time.monotonic() < deadline:
        snap = st.api("GET", f"/api/sessions/{sid}").json()
        if snap["state"] == state:
            return snap
        assert snap["state"] not in ("failed", "cancelled"), snap["error"]
        time.sleep(0.3)
    raise AssertionError(
        f"session {sid} is {snap.get('state')}, not {state}: {snap.get('progress')}"
    )


@pytest.mark.slow
def test_write_with_the_reboot_says_it_came_back_and_the_device_checks(
    page: object, station: Any
) -> None:
    # a second two-IMU board, written with the reboot its sensor IDs need: the write view
    # says how long the reboot took and lists the vehicle's own pre-arm checks per IMU
    v = _two_imu_board(seed=12)
    sid = None
    try:
        sid = _start_board_session(station, v, "DUT-IMUS-2")
        page.goto(f"{station.url}/#session={sid}")  # type: ignore[attr-defined]
        visible(page, "review", timeout=180_000)
        snap = _wait_state(station, sid, "review", 120)
        # through the API with force when a check fails (see the test above)
        r = station.api(
            "POST",
            f"/api/sessions/{sid}/write",
            json={"confirm": True, "force": not snap["review"]["pass"], "reboot": True},
        )
        assert r.status_code == 202, r.text
        page.wait_for_selector("#verify-reboot", timeout=120_000)  # type: ignore[attr-defined]
        page.wait_for_function(  # type: ignore[attr-defined]
            "document.querySelector('#write-verdict').textContent.startsWith('Done')",
            timeout=60_000,
        )
        snap = station.api("GET", f"/api/sessions/{sid}").json()
        verify, write = snap["verify"], snap["write"]
        assert snap["state"] == "done" and verify["reboot"]["ok"], verify
        ok = sum(bool(w["ok"]) for w in write["writes"])
        total = max(int(write.get("total") or 0), len(write["writes"]))
        assert page.inner_text("#writes-count") == f"{ok} of {total} written and read back OK"  # type: ignore[attr-defined]
        box = page.inner_text("#verify-box")  # type: ignore[attr-defined]
        assert "Reboot: came back" in box, box
        if verify["reboot"].get("wall_s") is not None:  # how long, as the station measured
            assert re.search(r"Reboot: came back in [\d.]+ s", box), box
        assert verify["device_checks"], verify
        for c in verify["device_checks"]:
            assert c["name"] in box, (c, box)
        for imu in snap["imus"]:
            assert imu["label"] in box, box
        want = "Done: calibration written and verified" if verify["ok"] else "Written, but"
        assert page.inner_text("#write-verdict").startswith(want), verify  # type: ignore[attr-defined]
        page.shots("written-rebooted")  # type: ignore[attr-defined]
        # every card of the done view inside the window (the verification card, with its
        # long check lines and the history table, once ran past the right edge)
        right = page.evaluate(  # type: ignore[attr-defined]
            "Math.max(...[...document.querySelectorAll('#view-write .card')]"
            ".map((e) => e.getBoundingClientRect().right))"
        )
        width = page.evaluate("document.documentElement.clientWidth")  # type: ignore[attr-defined]
        assert right <= width + 0.5, (right, width)
    finally:
        if sid:
            station.api("POST", f"/api/sessions/{sid}/cancel")
        v.stop()


def test_interrupted_session_too_short_to_fit_says_why(
    page: object, interrupted: Interrupted
) -> None:
    st, sid = interrupted.station, interrupted.short_sid
    page.goto(f"{st.url}/#session={sid}")  # type: ignore[attr-defined]
    banner(page, "station restarted")
    with page.expect_response(lambda r: r.url.endswith(f"/api/sessions/{sid}/fit")) as fit:  # type: ignore[attr-defined]
        page.click("#banner-fit")  # type: ignore[attr-defined]
    assert fit.value.status >= 400, fit.value.status
    error = fit.value.json()["error"]
    assert error["code"] == "too_few_poses", error
    # the reason is on screen, in the station's words (how many poses the fit needs)
    assert re.search(r"needs at least \d+", error["message"]), error
    page.wait_for_function(  # type: ignore[attr-defined]
        "(m) => document.querySelector('#banner-hint').textContent.includes(m)",
        arg=error["message"],
    )
    # the offer stays: discarding is still possible, nothing was lost
    assert page.is_visible("#banner-discard")  # type: ignore[attr-defined]
    assert st.api("GET", f"/api/sessions/{sid}").json()["state"] == "failed"
