"""The bench operator's page against a real ``station serve`` and the simulated device.

Each test drives the page as an operator would (keyboard first: a barcode
scanner types the serial and presses Enter) and asserts what the page shows
at each step against what the API says. Screenshots of every step are saved
to test-artifacts/screenshots/.
"""

from __future__ import annotations

import re

import httpx
import pytest

pytestmark = pytest.mark.browser

SPEED = 25  # device clock / wall clock: warm-up ~1.2 s, a pose ~0.3 s


def visible(page: object, view: str, timeout: float = 30_000) -> None:
    page.wait_for_selector(f"#view-{view}:not([hidden])", timeout=timeout)  # type: ignore[attr-defined]


def shown(page: object, view: str, timeout: float = 30_000) -> str:
    """The text of `view` when the page first showed it (however briefly)."""
    page.wait_for_function(  # type: ignore[attr-defined]
        "(v) => window.__viewsSeen.some((s) => s.view === v)", arg=view, timeout=timeout
    )
    return str(
        page.evaluate("(v) => window.__viewsSeen.find((s) => s.view === v).text", view)  # type: ignore[attr-defined]
    )


def canvas_ink(page: object, selector: str) -> int:
    """How many pixels of a canvas are drawn on (not transparent)."""
    return int(
        page.evaluate(  # type: ignore[attr-defined]
            """(sel) => {
                const c = document.querySelector(sel);
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0;
                for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++;
                return n;
            }""",
            selector,
        )
    )


def session_id(page: object) -> str:
    m = re.search(r"#session=([^&]+)", page.url)  # type: ignore[attr-defined]
    assert m, f"the page did not put the session in its URL: {page.url}"  # type: ignore[attr-defined]
    return m.group(1)


def start_from_page(page: object, station: object, device: str, serial: str) -> str:
    """Open the page, type the device string, scan the serial (type + Enter)."""
    page.goto(station.url + "/")  # type: ignore[attr-defined]
    page.wait_for_selector("#device-select option", state="attached")  # type: ignore[attr-defined]
    assert page.evaluate("document.activeElement.id") == "serial", (
        "the serial field must have focus"
    )  # type: ignore[attr-defined]
    page.fill("#device-text", device)  # type: ignore[attr-defined]
    page.focus("#serial")  # type: ignore[attr-defined]
    page.keyboard.type(serial)  # type: ignore[attr-defined]
    page.shots("start")  # type: ignore[attr-defined]
    page.keyboard.press("Enter")  # type: ignore[attr-defined]
    page.wait_for_function("location.hash.startsWith('#session=')")  # type: ignore[attr-defined]
    return session_id(page)


def banner(page: object, contains: str, timeout: float = 30_000) -> str:
    """Wait until the banner's title contains `contains` (case-insensitive), return it.

    Other banners may come and go first (a slow poll under load says "No answer
    from the station" for a moment); the failure message lists every one seen.
    """
    try:
        page.wait_for_function(  # type: ignore[attr-defined]
            """(want) => {
                const b = document.querySelector('#banner');
                const t = document.querySelector('#banner-title').textContent.toLowerCase();
                return !b.hidden && t.includes(want);
            }""",
            arg=contains.lower(),
            timeout=timeout,
        )
    except Exception as exc:
        seen = page.evaluate("window.__bannersSeen")  # type: ignore[attr-defined]
        raise AssertionError(f"no banner with {contains!r}; banners seen: {seen}") from exc
    return str(page.inner_text("#banner-title"))  # type: ignore[attr-defined]


def finish_now(page: object) -> None:
    """F, then confirm in the dialog that says what the fit will lack."""
    page.keyboard.press("f")  # type: ignore[attr-defined]
    page.wait_for_selector("#finish-dialog[open]")  # type: ignore[attr-defined]
    page.click("#finish-yes")  # type: ignore[attr-defined]


def poses_done(page: object) -> int:
    return int(page.inner_text("#poses-done"))  # type: ignore[attr-defined]


def test_whole_calibration_start_to_done(page: object, station: object) -> None:
    serial = "DUT-WEB-1"
    # a little slower than the others so that the 30 s warm-up lasts 1.5 s on screen
    sid = start_from_page(page, station, "sim:?speed=20&seed=1", serial)

    # identified before collecting, then the warm-up with its progress bar
    page.wait_for_selector("#device-chip:not([hidden])")
    page.wait_for_function("document.querySelector('#device-chip').textContent.includes('SIM-1')")
    seen = shown(page, "warmup")
    assert "Keep the device still" in seen
    assert re.search(r"\d+ %", seen)
    if page.is_visible("#view-warmup"):
        page.shots("warmup")

    # collecting: prompt, target, poses done / needed, live gravity, messages
    visible(page, "collect")
    first = page.evaluate("window.__viewsSeen.find((s) => s.view === 'collect')")
    assert "SIM-1" in first["device"], "the device must be identified before collecting"
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    needed = snap["progress"]["poses_needed"]
    assert page.inner_text("#poses-needed") == str(needed)
    page.wait_for_function("document.querySelector('#prompt-text').textContent.length > 5")
    page.wait_for_function("Number(document.querySelector('#poses-done').textContent) >= 2")
    assert re.fullmatch(r"\d+°", page.inner_text("#angle-to-go"))
    assert "m/s²" in page.inner_text("#accel-norm")
    assert page.inner_text("#still-state") in ("still", "moving")
    assert "accepted" in page.inner_text("#messages").lower()
    for cv in ("#cv-now", "#cv-target", "#cv-hold", "#cv-sphere"):
        assert canvas_ink(page, cv) > 2000, f"{cv} is blank"
    assert fits_screen(page), "the collecting step must fit 1280×800"
    page.shots("collecting")

    # a reload (or a second screen) picks the same session up again from the URL
    before = poses_done(page)
    page.reload()
    visible(page, "collect")
    page.wait_for_function(
        "(n) => Number(document.querySelector('#poses-done').textContent) >= n", arg=before
    )
    assert session_id(page) == sid

    # the fit starts by itself when the plan is met; review shows everything
    page.wait_for_selector("#write-button:not([disabled])", timeout=60_000)
    visible(page, "review")
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    result = station.api("GET", f"/api/sessions/{sid}/result").json()
    assert snap["state"] == "review"
    assert int(page.inner_text("#poses-done")) >= 1
    verdict = page.inner_text("#verdict")
    assert ("passed" in verdict) == bool(snap["review"]["pass"]), verdict
    # every parameter with its 1σ, as the record says
    rows = page.query_selector_all("#params-table tr[data-param]")
    assert len(rows) == 3 + 3 + 3 + 6 + 3 + 3
    for sensor, key, i, name in (
        ("accelerometer", "scale", 0, "s_x"),
        ("accelerometer", "bias", 2, "b_z"),
        ("gyroscope", "misalignment", 5, "g_yx"),
    ):
        cells = page.query_selector_all(f"#params-table tr[data-param='{sensor}.{key}.{name}'] td")
        value = float(cells[1].inner_text())
        want = result[sensor][key][i]
        # shown to the digit of its 1σ (σ's second significant digit): off by at most
        # half that digit, σ/20
        sd = ((result[sensor].get("std") or {}).get(key) or [None] * 9)[i]
        if sd:
            assert abs(value - want) <= sd / 20 + 1e-12, (value, want, sd)
        else:
            assert value == pytest.approx(want, rel=1e-5, abs=1e-9)
        assert cells[2].inner_text().startswith("± ")
    checks = page.query_selector_all("#checks-table tr[data-check]")
    assert len(checks) == len(snap["review"]["checks"])
    plan = page.query_selector_all("#writes-plan tr[data-write]")
    assert len(plan) == len(snap["review"]["params"]) > 0
    assert "full model" in page.inner_text("#models-table")
    for cv in ("#pl-accel", "#pl-gyro", "#pl-allan-a", "#pl-allan-g"):
        assert canvas_ink(page, cv) > 2000, f"{cv} is blank"
    assert fits_screen(page), "the review step must fit 1280×800"
    # no raw objects leak into the text (the profile was once shown as [object Object])
    assert "[object Object]" not in page.inner_text("body")
    page.shots("review")

    # write: an explicit confirm first (keyboard W), then writing, verifying, done
    page.keyboard.press("w")
    page.wait_for_selector("#confirm-dialog[open]")
    assert f"Write {len(plan)} parameter" in page.inner_text("#confirm-text")
    page.shots("confirm")
    page.click("#confirm-yes")
    page.wait_for_function(
        "document.querySelector('#write-verdict').textContent.startsWith('Done')", timeout=60_000
    )
    visible(page, "write")
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    assert snap["state"] == "done"
    writes = page.query_selector_all("#writes-table tr[data-write]")
    assert len(writes) == len(snap["write"]["writes"]) > 0
    assert all(w.query_selector_all("td")[-1].inner_text() == "OK" for w in writes)
    assert "Verified on the device" in page.inner_text("#verify-box")
    # this serial's history with its exports, and they download
    page.wait_for_selector("#history-done tr[data-calibration]")
    links = page.query_selector_all("#history-done a[data-format]")
    assert {a.get_attribute("data-format") for a in links} >= {"json", "ardupilot", "px4", "imutk"}
    for a in links[:4]:
        resp = station.api("GET", a.get_attribute("href"))
        assert resp.status_code == 200 and resp.content, a.get_attribute("href")
    assert page.query_selector("#steps li.current").inner_text() == "Done"
    page.shots("done")

    # the results stay viewable after the write
    page.click("#view-results-button")
    visible(page, "review")
    assert len(page.query_selector_all("#params-table tr[data-param]")) == 21


def test_disconnect_mid_session_is_shown_with_next_step(page: object, station: object) -> None:
    # a real session whose simulated cable goes 60 device-s in and stays away far longer
    # than the session's reconnect wait (2 s): it ends failed, device_disconnected
    device = "sim:?speed=25&seed=2&unplug_after=60&replug_s=600"
    r = station.api(
        "POST",
        "/api/sessions",
        json={"device": device, "warmup_s": 10, "reconnect_s": 2, "serial": "DUT-WEB-2"},
    )
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    page.goto(f"{station.url}/#session={sid}")
    assert banner(page, "Device disconnected", timeout=60_000) == "Device disconnected"
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    assert snap["state"] == "failed" and snap["error"]["code"] == "device_disconnected", snap
    assert page.inner_text("#banner-message").strip()
    assert page.inner_text("#banner-hint").strip()
    page.wait_for_selector("#steps li.failed")
    # nothing lost: the collection so far is still on screen, with its poses
    visible(page, "collect")
    assert len(snap["poses"]) >= 1, snap["progress"]
    assert poses_done(page) == snap["progress"]["poses_done"], snap["progress"]
    page.shots("disconnected")
    # next step: start again with the same serial and device filled in
    page.click("#banner-restart")
    visible(page, "start")
    assert page.input_value("#serial") == "DUT-WEB-2"
    assert "unplug_after=60" in page.input_value("#device-text")
    page.shots("start-again")


def test_refused_write_shows_rollback(page: object, station: object) -> None:
    sid = start_from_page(page, station, f"sim:?speed={SPEED}&seed=3&refuse=ACC_OFF_Y", "DUT-WEB-3")
    visible(page, "collect")
    # finish early from the keyboard once enough poses are in
    page.wait_for_function(
        "Number(document.querySelector('#poses-done').textContent) >= 12", timeout=30_000
    )
    finish_now(page)
    page.wait_for_selector("#write-button:not([disabled])", timeout=60_000)
    page.click("#write-button")
    page.wait_for_selector("#confirm-dialog[open]")
    page.click("#confirm-yes")
    banner(page, "refused")
    page.wait_for_selector("#steps li.failed")
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    assert snap["state"] == "failed"
    visible(page, "write")
    assert "ACC_OFF_Y" in page.inner_text("#banner-message")
    assert page.inner_text("#banner-hint").strip()
    page.wait_for_selector("#rollback-note:not([hidden])")
    assert "old values back" in page.inner_text("#rollback-note")
    page.wait_for_function(  # the verdict is redrawn after the state: wait for it
        "document.querySelector('#write-verdict').textContent.includes('Writing failed')",
        timeout=30_000,
    )
    page.shots("write-refused")
    # the results stay viewable
    page.click("#banner-results")
    visible(page, "review")
    assert len(page.query_selector_all("#params-table tr[data-param]")) == 21


def test_pose_held_too_briefly_is_explained(page: object, station: object) -> None:
    # the sim operator holds each pose ~2.5 device-s; the default plan wants 3 s
    start_from_page(page, station, f"sim:?speed={SPEED}&seed=7&hold=2.5", "DUT-WEB-7")
    visible(page, "collect")
    page.wait_for_function(
        "document.querySelector('#messages').textContent.includes('Moved after')",
        timeout=30_000,
    )
    text = page.inner_text("#messages")
    assert "hold each pose still for 3 s" in text, text
    assert page.inner_text("#poses-done") == "1"  # only the warm-up pose counts
    page.shots("moved-too-early")
    page.keyboard.press("Escape")
    page.wait_for_selector("#cancel-dialog[open]")
    page.click("#cancel-yes")
    banner(page, "cancelled")


def test_warmup_restarts_visibly_when_the_device_moves(page: object, station: object) -> None:
    # the sim operator starts posing 3 device-s in, long before the 30 s warm-up is over
    start_from_page(page, station, f"sim:?speed={SPEED}&seed=6&warmup=3", "DUT-WEB-6")
    visible(page, "warmup")
    page.wait_for_selector("#warmup-restart:not([hidden])")
    text = page.inner_text("#warmup-restart")
    assert "moved" in text.lower(), text
    assert re.search(r"\(restart \d+\)", text), text
    page.shots("warmup-restart")
    page.keyboard.press("Escape")
    page.wait_for_selector("#cancel-dialog[open]")
    page.click("#cancel-yes")
    banner(page, "cancelled")


def test_polling_fallback_and_failed_fit(page: object, station: object) -> None:
    # no event stream at all: the page must keep up by polling the snapshot
    page.route("**/events", lambda route: route.abort())
    sid = start_from_page(page, station, f"sim:?speed={SPEED}&seed=4", "DUT-WEB-4")
    page.wait_for_function("document.querySelector('#link-state').textContent === 'polling'")
    visible(page, "collect")
    page.wait_for_function("Number(document.querySelector('#poses-done').textContent) >= 2")
    assert "accepted" in page.inner_text("#messages").lower()
    page.shots("polling")
    # finishing below the fit's minimum: the station refuses (409 too_few_poses), the
    # page says why, and the session keeps collecting
    finish_now(page)
    banner(page, "not enough poses")
    assert "pose" in page.inner_text("#banner-message")
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    assert snap["state"] == "collecting"
    visible(page, "collect")
    page.shots("too-few-to-finish")
    page.keyboard.press("Escape")
    page.wait_for_selector("#cancel-dialog[open]")
    page.click("#cancel-yes")
    banner(page, "cancelled")


def test_station_gone_keeps_what_the_operator_saw(page: object, own_station: object) -> None:
    start_from_page(page, own_station, f"sim:?speed={SPEED}&seed=7", "DUT-WEB-7")
    visible(page, "collect")
    page.wait_for_function("Number(document.querySelector('#poses-done').textContent) >= 2")
    own_station.proc.kill()  # the station dies (power cut, crash)
    own_station.proc.wait(timeout=10)
    assert banner(page, "No answer from the station", 15_000) == "No answer from the station"
    assert "station serve" in page.inner_text("#banner-hint")
    page.wait_for_function("document.querySelector('#link-state').textContent === 'offline'")
    visible(page, "collect")  # what the operator saw stays on screen
    assert poses_done(page) >= 2
    page.shots("station-gone")


def test_token_is_asked_once_and_sent(page_without_token: object, station: object) -> None:
    page = page_without_token
    page.goto(station.url + "/")
    page.wait_for_selector("#device-select option", state="attached")
    page.fill("#device-text", f"sim:?speed={SPEED}&seed=5")
    page.fill("#serial", "DUT-WEB-5")
    page.press("#serial", "Enter")
    page.wait_for_selector("#token-dialog[open]")
    page.shots("token")
    page.fill("#token-input", station.token)
    page.press("#token-input", "Enter")
    # the session runs (under load the 1 s warm-up may be over before the page looks)
    page.wait_for_function("window.__viewsSeen.some((s) => ['warmup', 'collect'].includes(s.view))")
    sid = session_id(page)
    # cancel is mutating too: it goes through with the token given once
    page.keyboard.press("Escape")
    page.wait_for_selector("#cancel-dialog[open]")
    page.click("#cancel-yes")
    banner(page, "cancelled")
    assert not page.is_visible("#token-dialog")
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    assert snap["state"] == "cancelled", snap
    # without the token the station refuses changes: the page really sent it
    assert httpx.post(f"{station.url}/api/sessions/{sid}/cancel").status_code == 401


def fits_screen(page: object) -> bool:
    """Nothing of the current step is hidden below or beside a 1280×800 screen."""
    return bool(
        page.evaluate(  # type: ignore[attr-defined]
            """() => {
                const m = document.querySelector('main');
                return m.scrollHeight <= m.clientHeight + 2
                    && document.documentElement.scrollWidth <= window.innerWidth;
            }"""
        )
    )


def test_page_is_offline_fast_and_fits(page: object, station: object) -> None:
    requested: list[str] = []
    page.on("request", lambda req: requested.append(req.url))
    page.goto(station.url + "/")
    page.wait_for_load_state("networkidle")
    assert requested and all(u.startswith(station.url + "/") for u in requested), requested
    load_ms = page.evaluate("performance.getEntriesByType('navigation')[0].loadEventEnd")
    assert 0 < load_ms < 3000
    assert fits_screen(page)
    # the orientation maths: the drawn device turns measured gravity to world up
    worst = page.evaluate(
        """async () => {
            const v = await import('/js/vec.js');
            let worst = 0;
            const dirs = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0], [1e-12, 0, -1]];
            for (let i = 0; i < 200; i++) dirs.push([Math.random() - .5, Math.random() - .5, Math.random() - .5]);
            for (const g of dirs) {
                const r = v.bodyToWorld(g);
                const up = v.apply(r, v.unit(g));
                worst = Math.max(worst, Math.abs(up[0]), Math.abs(up[1]), Math.abs(up[2] - 1));
                for (let a = 0; a < 3; a++) for (let b = 0; b < 3; b++) {
                    const d = r[a][0] * r[b][0] + r[a][1] * r[b][1] + r[a][2] * r[b][2];
                    worst = Math.max(worst, Math.abs(d - (a === b ? 1 : 0)));
                }
            }
            return worst;
        }"""
    )
    assert worst < 1e-9
    # /api/devices answers are turned into choices whatever their exact shape
    choices = page.evaluate(
        """async () => {
            const s = await import('/js/views/start.js');
            return s.normaliseDevices({profiles: [{name: 'bench', device: 'sim:?seed=2'}],
                                       ports: [{device: '/dev/ttyUSB0', description: 'FTDI'}, 'sim:']});
        }"""
    )
    assert [c["value"] for c in choices] == ["bench", "serial:/dev/ttyUSB0", "sim:"]
