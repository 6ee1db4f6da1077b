"""A page reloaded after a failed write still lists the parameters the station put
back: the list comes from the snapshot (``write.rollback``), the events are gone."""

from __future__ import annotations

import pytest
from test_operator_page import SPEED, banner, finish_now, fits_screen, start_from_page, visible

pytestmark = pytest.mark.browser


def _fail_a_write(page: object, station: object, fault: str, serial: str) -> str:
    sid = start_from_page(page, station, f"sim:?speed={SPEED}&seed=3&{fault}", serial)
    visible(page, "collect")
    page.wait_for_function(  # type: ignore[attr-defined]
        "Number(document.querySelector('#poses-done').textContent) >= 12", timeout=30_000
    )
    finish_now(page)
    page.wait_for_selector("#write-button:not([disabled])", timeout=60_000)  # type: ignore[attr-defined]
    page.click("#write-button")  # type: ignore[attr-defined]
    page.wait_for_selector("#confirm-dialog[open]")  # type: ignore[attr-defined]
    page.click("#confirm-yes")  # type: ignore[attr-defined]
    page.wait_for_selector("#steps li.failed", timeout=30_000)  # type: ignore[attr-defined]
    return sid


def _listed(page: object) -> dict[str, str]:
    items = page.query_selector_all("#rollback-note li[data-rollback]")  # type: ignore[attr-defined]
    return {li.get_attribute("data-rollback"): li.inner_text() for li in items}


@pytest.mark.parametrize(
    ("fault", "title", "broken"),
    [
        ("refuse=ACC_OFF_Y", "refused", None),
        # the firmware keeps a wrong value for ACC_M22: its restore fails too
        ("mismatch=ACC_M22", "did not keep", "ACC_M22"),
    ],
    ids=["refused", "unrestorable"],
)
def test_rollback_list_survives_a_reload(
    page: object, station: object, fault: str, title: str, broken: str | None
) -> None:
    sid = _fail_a_write(page, station, fault, "DUT-RELOAD-" + fault.split("=")[0])
    banner(page, title)
    snap = station.api("GET", f"/api/sessions/{sid}").json()  # type: ignore[attr-defined]
    assert snap["state"] == "failed"
    rollback = snap["write"]["rollback"]
    assert rollback, snap["write"]
    page.wait_for_selector("#rollback-note li[data-rollback]")  # type: ignore[attr-defined]

    page.reload()  # type: ignore[attr-defined]
    visible(page, "write")
    banner(page, title)
    page.wait_for_selector("#rollback-note:not([hidden]) li[data-rollback]")  # type: ignore[attr-defined]
    # nothing but the snapshot told this page about the rollback
    assert page.evaluate("window.stationPage.state.rollbackEvents.length") == 0  # type: ignore[attr-defined]
    listed = _listed(page)
    assert list(listed) == [r["name"] for r in rollback]
    note = page.inner_text("#rollback-note")  # type: ignore[attr-defined]
    assert "old values back" in note
    restored = [r for r in rollback if r["ok"]]
    assert f"on {len(restored)} parameter" in note, note
    for r in restored:
        assert listed[r["name"]] == f"{r['name']} = {r['value']:g}", listed
    if broken is None:
        assert all(r["ok"] for r in rollback)
        assert "Could NOT" not in note and "ACC_OFF_Y" not in listed  # never written
        assert "as it was before this write" in note
    else:
        bad = next(r for r in rollback if r["name"] == broken)
        assert not bad["ok"] and bad["message"]
        assert "NOT restored" in listed[broken] and bad["message"] in listed[broken]
        assert f"Could NOT restore: {broken}" in note
        assert "as it was before this write" not in note
    assert fits_screen(page), "the write step with its rollback list must fit 1280×800"
    page.shots("after-reload")  # type: ignore[attr-defined]
