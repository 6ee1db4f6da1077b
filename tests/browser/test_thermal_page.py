"""The operator page for a temperature calibration: the thermal card while the board warms
(temperature now, span, bins, still share), then the review's offset-over-temperature
plots drawn from the fit's plot arrays."""

from __future__ import annotations

import pytest
from test_operator_page import canvas_ink, session_id, visible

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# a board warming by itself 5 → 30 °C (tau 2 device min): the plan's 15 °C span, then
# the plateau ends the recording; speed 50 makes it seconds
DEVICE = (
    "sim:?thermal=selfheat&thermal_from=5&thermal_to=30&thermal_tau=120&speed=50&rate=50&scripted=0"
)


def test_thermal_progress_and_review_plots(page: object, station: object) -> None:
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))  # type: ignore[attr-defined]
    page.goto(station.url + "/")  # type: ignore[attr-defined]
    page.wait_for_selector("#plan-select option[value='thermal-selfheat']", state="attached")  # type: ignore[attr-defined]
    page.fill("#device-text", DEVICE)  # type: ignore[attr-defined]
    page.select_option("#plan-select", "thermal-selfheat")  # type: ignore[attr-defined]
    page.fill("#serial", "DUT-THERMAL")  # type: ignore[attr-defined]
    page.keyboard.press("Enter")  # type: ignore[attr-defined]
    page.wait_for_function("location.hash.startsWith('#session=')")  # type: ignore[attr-defined]
    sid = session_id(page)
    visible(page, "collect", timeout=60_000)
    page.wait_for_selector("#thermal-card:not([hidden])", timeout=30_000)  # type: ignore[attr-defined]
    page.wait_for_function(  # type: ignore[attr-defined]
        "document.querySelectorAll('#thermal-bins .bin.filled').length >= 3", timeout=60_000
    )
    temp = page.inner_text("#thermal-temp")  # type: ignore[attr-defined]
    assert temp.endswith("°C"), temp
    assert "of 15 °C" in page.inner_text("#thermal-span")  # type: ignore[attr-defined]
    assert "still" in page.inner_text("#thermal-still")  # type: ignore[attr-defined]
    page.shots("thermal-collect")  # type: ignore[attr-defined]
    visible(page, "review", timeout=120_000)
    try:
        page.wait_for_selector("#thermal-review:not([hidden]) canvas", timeout=30_000)  # type: ignore[attr-defined]
    except Exception as exc:
        raise AssertionError(f"no thermal plots; page errors: {errors}") from exc
    page.wait_for_function(  # type: ignore[attr-defined]
        "document.querySelectorAll('#thermal-plots canvas').length === 2"
    )
    assert canvas_ink(page, "#thermal-plots canvas") > 500
    assert "ArduPilot" in page.inner_text("#thermal-order")  # type: ignore[attr-defined]
    page.shots("thermal-review")  # type: ignore[attr-defined]
    assert not errors, errors
    station.api("POST", f"/api/sessions/{sid}/cancel")  # type: ignore[attr-defined]
