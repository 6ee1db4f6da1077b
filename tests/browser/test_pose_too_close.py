"""A pose too close to an earlier one: the simulated operator goes back to the pose
before the one just accepted (``repeat=1``); the page says why it does not count,
over the hold ring and in the messages, and the poses-done count does not grow."""

from __future__ import annotations

import numpy as np
import pytest
from test_operator_page import banner, start_from_page, visible

pytestmark = pytest.mark.browser

# slower than the other tests: the refusal stays on screen ~1 s wall before the
# operator moves on (hold 10 device-s, refused after the plan's 3 s)
DEVICE = "sim:?speed=8&seed=8&hold=10&repeat=1"

#: what the page shows at the moment each refusal enters the message list (the
#: count and the notice are drawn in the same frame as the list)
RECORD_REFUSALS = """
window.__refusals = [];
document.addEventListener('DOMContentLoaded', () => {
  const list = document.querySelector('#messages');
  new MutationObserver(() => {
    const items = [...list.querySelectorAll('li')].map((li) => li.textContent);
    for (const text of items) {
      if (!text.includes('away from every earlier pose')) continue;
      if (window.__refusals.some((r) => r.text === text)) continue;
      const notice = document.querySelector('#pose-notice');
      const main = document.querySelector('main');
      window.__refusals.push({
        text,
        done: document.querySelector('#poses-done').textContent,
        accepted: items.filter((t) => / accepted \\(|counts as the first pose/.test(t)).length,
        notice: notice.hidden ? null : notice.innerText,
        fits: main.scrollHeight <= main.clientHeight + 2,
      });
    }
  }).observe(list, {childList: true});
});
"""


def test_pose_too_close_to_an_earlier_one_is_explained(page: object, station: object) -> None:
    page.add_init_script(RECORD_REFUSALS)  # type: ignore[attr-defined]
    sid = start_from_page(page, station, DEVICE, "DUT-WEB-CLOSE")
    visible(page, "collect")
    page.wait_for_function("window.__refusals.length > 0", timeout=40_000)  # type: ignore[attr-defined]
    first = page.evaluate("window.__refusals[0]")  # type: ignore[attr-defined]
    # the station's plain-language reason: which earlier pose, how far to turn
    assert first["text"].startswith("This pose is "), first
    assert "from pose 1" in first["text"] and "turn at least 20°" in first["text"], first
    # the refusal came right after pose 2 (the warm-up pose is pose 1) and did not count
    assert first["done"] == "2" and first["accepted"] == 2, first
    assert first["notice"] and first["notice"].startswith("Too close to an earlier pose"), first
    assert first["text"] in first["notice"], first
    assert first["fits"], "the collecting step with the notice must fit 1280×800"
    if page.is_visible("#pose-notice"):  # type: ignore[attr-defined]
        page.shots("too-close")  # type: ignore[attr-defined]

    # the operator moves on: the next pose counts, the notice goes
    page.wait_for_function(  # type: ignore[attr-defined]
        "Number(document.querySelector('#poses-done').textContent) >= 3", timeout=30_000
    )
    page.wait_for_selector("#pose-notice", state="hidden")  # type: ignore[attr-defined]
    assert "away from every earlier pose" in page.inner_text("#messages")  # type: ignore[attr-defined]
    refusals = page.evaluate("window.__refusals")  # type: ignore[attr-defined]
    assert len(refusals) == 1, f"repeat=1 makes one refusal: {refusals}"

    page.keyboard.press("Escape")  # type: ignore[attr-defined]
    page.wait_for_selector("#cancel-dialog[open]")  # type: ignore[attr-defined]
    page.click("#cancel-yes")  # type: ignore[attr-defined]
    banner(page, "cancelled")
    # what the station kept: no pose at the refused direction
    snap = station.api("GET", f"/api/sessions/{sid}").json()  # type: ignore[attr-defined]
    g = np.array([p["gravity"] for p in snap["poses"]])
    assert len(g) >= 3
    cos = g @ g.T
    np.fill_diagonal(cos, -1.0)
    assert float(cos.max()) < np.cos(np.radians(20.0)), "a pose 0° from another was kept"
