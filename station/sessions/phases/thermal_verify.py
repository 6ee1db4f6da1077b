"""Thermal verify: the device's corrected output at two temperatures inside the fitted range.

After the write (and the reboot ArduPilot's INS_TCALn_ENABLE needs, with every value
read back), the device streams its corrected output; the operator (or the chamber)
brings it to two temperatures within the range every IMU's fit covered, the nearer
first, and keeps it still at the same pose. At each, ``verify_s`` (at least two fit
blocks) of still samples per IMU are taken;
:func:`~station.calibration.thermal.verify_two_temperatures` then checks that the
corrected readings agree between the two temperatures within k × (noise of the two
means + the fit's band of the change) + a floor. The outcome and states are those of
the multi-position session: ``done`` (verified) or ``failed`` with ``verify_failed``.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.errors import DriverError
from station.calibration.thermal import StillSegment, verify_two_temperatures
from station.sessions import detector as live
from station.sessions.failures import Failure
from station.sessions.phases.verify import conclude, reboot_where_needed
from station.sessions.recent_temperature import RecentTemperature

if TYPE_CHECKING:
    from station.sessions.session import Session
    from station.sessions.stream import SensorStream

#: the two temperatures sit this far inside the common fitted range (share of the span)
INSET = 0.2
#: the same pose at both temperatures: mean gravity directions within this angle
SAME_POSE_DEG = 10.0


@dataclass
class _Hold:
    """One stream's still stretch at one verification temperature."""

    det: live.LiveDetector
    parts: list[tuple[np.ndarray, ...]] = field(default_factory=list)
    t0: float | None = None
    t1: float | None = None
    recent: RecentTemperature = field(default_factory=RecentTemperature)
    done: StillSegment | None = None

    def reset(self) -> None:
        self.parts, self.t0, self.t1 = [], None, None


def targets(s: Session) -> list[float]:
    """The two verification temperatures (°C), the one nearer the temperature now first."""
    fits = [st.thermal_fit for st in s.streams if st.thermal_fit is not None]
    lo = max(f.t_min for f in fits)
    hi = min(f.t_max for f in fits)
    span = hi - lo
    pair = [lo + INSET * span, hi - INSET * span]
    now = (s.progress.get("thermal") or {}).get("temp_c")
    if now is not None and abs(now - pair[1]) < abs(now - pair[0]):
        pair.reverse()
    return [round(t, 2) for t in pair]


def run(s: Session) -> None:
    driver = s.driver
    assert driver is not None
    tp = s.plan.thermal
    s.set_state("verifying", "written")
    result: dict[str, Any] = {"ok": False, "kind": "thermal", "imus": [], "message": ""}
    reboot_where_needed(s, result, "INS_TCALn_ENABLE")
    temps = targets(s)
    result["temps_target"] = temps
    hold_s = max(s.cfg.verify_s, 2.0 * tp.bin_s)
    tol = min(tp.pose_tolerance_c, 0.25 * abs(temps[1] - temps[0]))
    driver.set_corrected_output(True)
    segments: list[dict[int, StillSegment]] = []
    try:
        s.link.pump(record=False)  # type: ignore[union-attr]  # what was queued before the switch
        for k, target in enumerate(temps):
            segments.append(_hold_at(s, target, tol, hold_s, k))
    finally:
        with contextlib.suppress(DriverError):
            driver.set_corrected_output(False)
    messages: list[str] = []
    ok = True
    for st in s.streams:
        low, high = segments[0][st.instance], segments[1][st.instance]
        res = _check(st, low, high)
        st.verify = res
        ok &= bool(res["ok"])
        if not res["ok"]:
            messages.append(f"{st.label}: {res['message']}")
    result["imus"] = [
        {"instance": st.instance, "label": st.label, **(st.verify or {})} for st in s.streams
    ]
    reboot = result.get("reboot")
    if reboot is not None and not reboot.get("ok", False):
        ok = False
        messages.append(str(reboot.get("message")))
    first = s.streams[0].verify or {}
    result.update(
        {
            "ok": bool(ok and "unverified" not in result),
            "temps": first.get("temps"),
            "sensors": first.get("sensors"),
            "message": "; ".join(messages)
            or "the corrected output agrees at "
            + " and ".join(f"{t:.1f} °C" for t in first.get("temps") or []),
        }
    )
    if "unverified" in result:
        result["message"] = result["unverified"] + "; " + result["message"]
    conclude(
        s,
        result,
        ok,
        failed=f"the thermal calibration did not verify: {result['message']}",
        hint="the parameters stay written; check that the device was still at the same pose "
        "at both temperatures, then calibrate again",
        done="Done: the thermal calibration is written and verified",
    )


def _hold_at(
    s: Session, target: float, tol: float, hold_s: float, k: int
) -> dict[int, StillSegment]:
    """Wait for ``target`` ± ``tol`` °C and a still stretch of ``hold_s`` on every stream."""
    tp = s.plan.thermal
    now = (s.progress.get("thermal") or {}).get("temp_c")
    dist = abs(target - now) if now is not None else 0.0
    wait_s = max(s.cfg.verify_timeout_s, 2.0 * dist / tp.ramp_c_per_min * 60.0 + 600.0)
    # no pose target: the device must not move between the two temperatures
    s.set_prompt(
        f"Verifying ({k + 1} of 2): bring the device to {target:g} °C and keep it still "
        f"for {hold_s:g} s at the same pose",
        None,
        temperature_c=target,
        verify=True,
    )
    holds = {st.instance: _Hold(live.LiveDetector(st.window)) for st in s.streams}
    deadline: float | None = None
    wall_limit = time.monotonic() + s.cfg.verify_timeout_s
    while any(h.done is None for h in holds.values()):
        got = s.link.pump(record=False)  # type: ignore[union-attr]
        if got is None:
            continue
        s.update_live(got)
        for inst, batch in got.items():
            stream = s.link.streams[inst]  # type: ignore[union-attr]
            h = holds[inst]
            if deadline is None and batch.corrected is not False:
                # from the first corrected sample: queued uncorrected ones are not the
                # operator's time (phases/verify.py says why)
                deadline = float(batch.t[0]) + wait_s
            if deadline is None:
                if time.monotonic() > wall_limit:
                    raise Failure(
                        "verify_failed",
                        "the device still sent uncorrected samples "
                        f"{s.cfg.verify_timeout_s:g} s after the switch to its corrected output",
                        "the parameters stay written; reboot the device and verify by hand",
                    )
                continue
            if h.done is None:  # the samples up to the deadline count (a long batch)
                _advance(stream, h, batch, target, tol, hold_s, deadline)
            if h.done is None and float(batch.t[-1]) > deadline:
                raise Failure(
                    "verify_failed",
                    f"the device did not reach {target:g} °C ± {tol:.2g} while still within "
                    f"{wait_s / 60:.0f} min (device clock)",
                    "the parameters stay written; set the chamber and verify by hand",
                )
        with s.lock:
            s.progress["verify"] = {
                "target_c": target,
                "step": k + 1,
                "held_s": round(min((h.t1 or 0) - (h.t0 or 0) for h in holds.values()), 2),
            }
    return {inst: h.done for inst, h in holds.items()}  # type: ignore[misc]


def _advance(
    stream: SensorStream,
    h: _Hold,
    batch: Any,
    target: float,
    tol: float,
    hold_s: float,
    deadline: float = math.inf,
) -> None:
    """Extend the stretch still at the temperature; done at ``hold_s``. A lagging station
    reads many device seconds in one batch: every good run in it counts (the temperature
    may pass through the window inside one batch), up to ``deadline``."""
    if batch.corrected is False:
        return  # uncorrected samples still queued from before the switch
    known = h.recent.extend(batch.t, batch.temp)
    dec = h.det.push(batch.t, batch.accel, batch.gyro)
    if not len(dec) or not known[0].size:
        return
    tdec = h.recent.at(dec.t, known)
    good = (dec.variance < stream.threshold) & (np.abs(tdec - target) <= tol) & (dec.t <= deadline)
    edges = np.flatnonzero(np.diff(good.view(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [good.size]]).astype(int)
    for lo, hi in itertools.pairwise(bounds):
        if lo == hi:
            continue
        if not good[lo]:  # moved, or not at the temperature: start the stretch again
            h.reset()
            continue
        sl = slice(lo, hi)
        h.parts.append((dec.t[sl], dec.accel[sl], dec.gyro[sl], tdec[sl]))
        h.t0 = float(dec.t[lo]) if h.t0 is None else h.t0
        h.t1 = float(dec.t[hi - 1])
        if h.t1 - h.t0 >= hold_s:
            t, a, g, tt = (np.concatenate([p[i] for p in h.parts]) for i in range(4))
            h.done = StillSegment(t, a, g, tt, pose=0)
            return


def _check(stream: SensorStream, low: StillSegment, high: StillSegment) -> dict[str, Any]:
    da = low.accel.mean(axis=0)
    db = high.accel.mean(axis=0)
    cos = float(np.dot(da, db) / max(np.linalg.norm(da) * np.linalg.norm(db), 1e-12))
    angle = math.degrees(math.acos(min(1.0, max(-1.0, cos))))
    if angle > SAME_POSE_DEG:
        return {
            "ok": False,
            "temps": [float(np.mean(low.temp)), float(np.mean(high.temp))],
            "pose_angle_deg": round(angle, 2),
            "message": f"the device was {angle:.0f}° apart between the two temperatures "
            "(it must stay at the same pose)",
        }
    res = verify_two_temperatures(low, high, fit=stream.thermal_fit, corrected=True)
    res["pose_angle_deg"] = round(angle, 3)
    res["samples"] = [int(low.t.shape[0]), int(high.t.shape[0])]
    res["t"] = [[float(low.t[0]), float(low.t[-1])], [float(high.t[0]), float(high.t[-1])]]
    if res["ok"]:
        res["message"] = "corrected output agrees at both temperatures"
    else:
        bad = [n for n, v in res["sensors"].items() if not v["ok"]]
        res["message"] = "corrected output changes with temperature: " + ", ".join(bad)
    return res
