"""Held parameters on the page (issue 11): a face plan (cube6) cannot determine the
gyroscope's scale, so the fit holds it at nominal. The review shows "held" in its 1σ
column (never "± 0"), and the product's limit on that 1σ reads "held" (not measured)
and fails. A real ``station serve`` and a simulated hand at a fast device clock."""

from __future__ import annotations

import pytest
from test_operator_page import visible

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_review_shows_held_parameters_as_held(page: object, station: object) -> None:
    r = station.api(
        "POST",
        "/api/sessions",
        json={
            "device": "sim:?operator=human&speed=50&seed=5",
            "plan": "cube6",
            "warmup_s": 5,
            "serial": "DUT-HELD-1",
        },
    )
    assert r.status_code in (200, 201), r.text
    sid = r.json()["id"]
    page.goto(f"{station.url}/#session={sid}")  # type: ignore[attr-defined]
    visible(page, "review", timeout=150_000)
    page.wait_for_selector("#params-table tr[data-param]")  # type: ignore[attr-defined]
    result = station.api("GET", f"/api/sessions/{sid}/result").json()
    marks = result["gyroscope"]["held"]
    assert marks.get("scale"), marks  # the face plan's turns leave a gyro scale unmeasured
    for group, names in marks.items():
        for name, mark in names.items():
            row = f'#params-table tr[data-param="gyroscope.{group}.{name}"]'
            cells = page.query_selector_all(f"{row} td")  # type: ignore[attr-defined]
            assert cells[2].inner_text() == "held", (name, cells[2].inner_text())
            assert page.get_attribute(row, "data-held") == mark["by"]  # type: ignore[attr-defined]
            assert mark["why"] in (cells[2].get_attribute("title") or "")
    # a fitted parameter keeps its ± σ
    b_x = page.query_selector_all('#params-table tr[data-param="gyroscope.bias.b_x"] td')  # type: ignore[attr-defined]
    assert b_x[2].inner_text().startswith("± ")
    assert "± 0" not in page.inner_text("#params-table").replace("± 0.", "")  # type: ignore[attr-defined]
    # the product (sim-imu) limits the gyro scale's 1σ: held, not measured, FAIL
    held_scale = sorted(marks["scale"])[0]
    row = page.query_selector(  # type: ignore[attr-defined]
        f'#checks-table tr[data-check="1σ of gyroscope scale {held_scale}"]'
    )
    assert row is not None, page.inner_text("#checks-table")  # type: ignore[attr-defined]
    cells = row.query_selector_all("td")
    assert cells[1].inner_text() == "held" and cells[-1].inner_text() == "FAIL"
    assert "cannot be met" in (cells[1].get_attribute("title") or "")
    page.shots("held")  # type: ignore[attr-defined]
    # the failed review is written from the page only once the operator ticks "Write
    # anyway", which names the failed checks; then it is written and verified
    snap = station.api("GET", f"/api/sessions/{sid}").json()
    assert snap["review"]["pass"] is False
    page.click("#write-button")  # type: ignore[attr-defined]
    page.wait_for_selector("#confirm-dialog[open]")  # type: ignore[attr-defined]
    assert page.is_visible("#confirm-force-field")  # type: ignore[attr-defined]
    assert page.is_disabled("#confirm-yes")  # type: ignore[attr-defined]
    named = page.inner_text("#confirm-force-checks")  # type: ignore[attr-defined]
    failed = [c.get("label") or c["name"] for c in snap["review"]["checks"] if not c["pass"]]
    assert failed and all(name in named for name in failed), (failed, named)
    page.check("#confirm-force")  # type: ignore[attr-defined]
    assert not page.is_disabled("#confirm-yes")  # type: ignore[attr-defined]
    page.click("#confirm-yes")  # type: ignore[attr-defined]
    page.wait_for_function(  # type: ignore[attr-defined]
        "document.querySelector('#write-verdict').textContent"
        " === 'Done: calibration written and verified'",
        timeout=90_000,
    )
    end = station.api("GET", f"/api/sessions/{sid}").json()
    assert end["state"] == "done", end["error"]
    assert end["write"]["writes"] and all(w["ok"] for w in end["write"]["writes"])
