"""Verification reads only the device's corrected output: samples still uncorrected
when the switch is asked for (queued, in the reader's hands, or a device that switches
late) are marked ``corrected=False`` by the driver and skipped. Under load, one such
batch of a few device seconds once failed a fixture slot's verification, and a backlog
longer than the verification's timeout (a station lagging behind a 100x sim) once used up
that timeout before the first corrected sample was read."""

from __future__ import annotations

import pytest

from drivers.device_string import parse_device_string
from drivers.sim import SimDriver
from station.sessions import CreateSession


class LateSwitchSim(SimDriver):
    """The sim, whose corrected output starts ``LAG_S`` device seconds after it is asked
    for (a device that takes a while to switch; the same as a long queued batch)."""

    LAG_S = 3.0

    def __init__(self, spec) -> None:
        self._switch_at: float | None = None
        self.switched_at: float | None = None  # the last switch's effect (device s)
        self.uncorrected_after_switch = 0
        super().__init__(spec)

    @property
    def _corrected(self) -> bool:
        if self._switch_at is None or self._device is None:
            return False
        late = self._device.device_time() < self._switch_at
        self.uncorrected_after_switch += int(late)
        return not late

    @_corrected.setter
    def _corrected(self, value: bool) -> None:
        if not value:
            self._switch_at = None
        elif self._device is not None:
            self._switch_at = self.switched_at = self._device.device_time() + self.LAG_S

    def set_corrected_output(self, corrected: bool) -> None:
        with self._lock:
            self._corrected = corrected


@pytest.mark.parametrize("lag_s", [3.0, 70.0], ids=["short", "longer-than-the-timeout"])
def test_verification_skips_what_the_driver_marks_uncorrected(make_manager, lag_s) -> None:
    opened: list[LateSwitchSim] = []

    def factory(text: str) -> LateSwitchSim:
        d = LateSwitchSim(parse_device_string(text))
        d.LAG_S = lag_s
        opened.append(d)
        return d

    m = make_manager(driver_factory=factory)
    s = m.create(CreateSession(device="sim:?speed=20&seed=4", poses=14, warmup_s=10))
    assert s.wait_for({"review"}, 120), s.snapshot()["error"]
    m.write(s.id, confirm=True, force=True)
    assert s.wait_for({"done", "failed"}, 120)
    snap = s.snapshot()
    assert snap["state"] == "done", snap["error"]
    assert snap["verify"]["ok"] is True
    assert opened[-1].uncorrected_after_switch > 0  # the late samples did come
    # the stretch verified starts after the switch took effect
    assert snap["verify"]["t"][0] >= opened[-1].switched_at - 0.05
