"""Verify: reboot where the written parameters need it, read every value back, check each
IMU's corrected output while still, and ask the device for its own verdict.

The session is ``done`` and verified only when every check passes; when the
operator chose not to reboot a device that needs it, it ends ``done`` with
``verify.ok`` false and ``verify.unverified`` saying why (outcome ``written``).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.errors import DriverError, UnsupportedOperation
from station.sessions import detector as live
from station.sessions.failures import Failure
from station.sessions.session import copy_json
from station.targets import read_back_matches, verify_checks

if TYPE_CHECKING:
    from station.sessions.session import Session
    from station.sessions.stream import SensorStream


def run(s: Session) -> None:
    driver = s.driver
    assert driver is not None
    s.set_state("verifying", "written")
    result: dict[str, Any] = {"ok": False, "imus": [], "message": ""}
    reboot_where_needed(s, result, "the new values")
    current = s.live_view.get("gravity")
    tgt = None if current is None else np.asarray(current, float)
    s.set_prompt(f"Verifying: keep the device still for {s.cfg.verify_s:g} s", tgt)
    driver.set_corrected_output(True)
    try:
        per_imu = _corrected_still(s)
    finally:
        with contextlib.suppress(DriverError):
            driver.set_corrected_output(False)
    for stream in s.streams:
        stream.verify = per_imu[stream.instance]
    result["imus"] = [
        {"instance": st.instance, "label": st.label, **(st.verify or {})} for st in s.streams
    ]
    checks = []
    with contextlib.suppress(DriverError):
        checks = list(driver.device_checks())
    result["device_checks"] = checks
    ok = all((st.verify or {}).get("ok") for st in s.streams)
    ok = ok and all(c.get("pass") for c in checks)
    reboot = result.get("reboot")
    ok = ok and (reboot is None or reboot.get("ok", False))
    first = s.streams[0].verify or {}
    messages = [str(first.get("message", ""))]
    if len(s.streams) > 1:
        messages = [f"{st.label}: {(st.verify or {}).get('message', '')}" for st in s.streams]
    messages += [f"{c.get('name')}: {c.get('message')}" for c in checks if not c.get("pass")]
    if reboot is not None and not reboot.get("ok", False):
        messages.append(str(reboot.get("message")))
    result.update(
        {
            "ok": bool(ok and "unverified" not in result),
            "accel_norm_error": first.get("accel_norm_error"),
            "gyro_norm": first.get("gyro_norm"),
            "samples": first.get("samples"),
            "checks": first.get("checks"),
            "t": first.get("t"),
            "message": "; ".join(m for m in messages if m),
        }
    )
    if "unverified" in result:
        result["message"] = result["unverified"] + (
            "; " + result["message"] if result["message"] else ""
        )
    conclude(
        s,
        result,
        ok,
        failed=f"the new calibration did not verify: {result['message']}",
        hint="the parameters stay written; check the fixture and the pose, then calibrate again",
        done="Done: the device is calibrated",
    )


def reboot_where_needed(s: Session, result: dict[str, Any], what: str) -> None:
    """Reboot and read every value back when a written parameter needs it
    (``result["reboot"]``), or say why ``what`` stays unverified (``result["unverified"]``)
    when the operator chose not to reboot."""
    needs_reboot = any(
        st.write_plan is not None and st.write_plan.reboot_required for st in s.streams
    )
    if needs_reboot and s.cfg.reboot:
        result["reboot"] = _reboot_and_read_back(s)
    elif needs_reboot:
        result["unverified"] = (
            f"the device needs a reboot for {what} to take effect and the operator "
            "chose not to reboot: reboot it, then check it"
        )


def conclude(
    s: Session, result: dict[str, Any], ok: bool, *, failed: str, hint: str, done: str
) -> None:
    """Store and publish the verification; fail the session (``failed``, ``hint``) or
    prompt ``done`` (or "written, not verified" when a reboot was declined)."""
    with s.lock:
        s.verify = result
    s.events.publish("verify", copy_json(result), s.t_device)
    if not ok:
        raise Failure("verify_failed", failed, hint)
    s.set_prompt(
        done
        if "unverified" not in result
        else "Done: written, not verified (reboot the device to apply and check it)",
        None,
    )


def _reboot_and_read_back(s: Session) -> dict[str, Any]:
    """Reboot the device, reconnect, and read every written value back."""
    driver = s.driver
    assert driver is not None
    s.set_prompt("Rebooting the device so that the new values take effect: keep it still", None)
    t0 = time.monotonic()
    for stream in s.streams:
        stream.clock_may_restart = True
    try:
        driver.stop()
        driver.reboot()
        driver.set_corrected_output(False)
        driver.start(s.cfg.rate_hz)
    except UnsupportedOperation as exc:
        return {
            "ok": False,
            "message": f"the device needs a reboot the station cannot do: {exc.message}",
        }
    except DriverError as exc:
        written = [w["name"] for w in (s.write_result or {}).get("writes", []) if w.get("ok")]
        raise Failure(
            "reboot_failed",
            f"the device did not come back after the reboot: {exc.message}",
            "the parameters were written and saved before the reboot ("
            + ", ".join(written)
            + "); power-cycle the device and check them",
        ) from None
    for stream in s.streams:  # the clock restarts: new runs, new detectors
        stream.clock_may_restart = True
        stream.detector = live.LiveDetector(stream.window)
    import re

    overrides: list[dict[str, Any]] = []
    with contextlib.suppress(DriverError):
        overrides = [o for o in driver.firmware_overrides() if o.get("affects")]
    mismatches = []
    relearned = []
    for w in (s.write_result or {}).get("writes", []):
        try:
            value = float(driver.get_param(w["name"]))
        except DriverError as exc:
            mismatches.append(f"{w['name']}: unreadable after the reboot ({exc.message})")
            continue
        if not read_back_matches(w["new"], value):
            by = next((o for o in overrides if re.match(o["affects"], w["name"])), None)
            if by is not None:  # the firmware replaced it at boot, as the review said
                relearned.append(
                    {"name": w["name"], "value": value, "written": w["new"], "by": by["param"]}
                )
                continue
            mismatches.append(f"{w['name']}: {value!r} after the reboot, {w['new']!r} written")
    return {
        "ok": not mismatches,
        "relearned": relearned,
        "wall_s": round(time.monotonic() - t0, 3),
        "read_back": len((s.write_result or {}).get("writes", [])),
        "message": (
            "every written value read back after the reboot"
            + (
                f" ({len(relearned)} re-learned at boot by "
                + ", ".join(sorted({r["by"] for r in relearned}))
                + ", as the review said)"
                if relearned
                else ""
            )
        )
        if not mismatches
        else "values changed by the reboot: " + "; ".join(mismatches),
    }


def _corrected_still(s: Session) -> dict[int, dict[str, Any]]:
    """A still stretch of ``verify_s`` of each stream's corrected output, checked."""
    s.link.pump(record=False)  # type: ignore[union-attr]  # drop what was queued before the switch
    state: dict[int, dict[str, Any]] = {}
    # The device-clock deadline starts at the first corrected sample, not at the switch:
    # a station lagging behind a fast device still has many device seconds of uncorrected
    # samples queued, and they must not use up the time the operator has to hold still.
    # A device that never sends corrected output is caught by a wall-clock bound instead.
    wall_deadline = time.monotonic() + s.cfg.verify_timeout_s
    for st in s.streams:
        state[st.instance] = {
            "skip": math.inf,
            "deadline": math.inf,
            "wall_deadline": wall_deadline,
            "det": live.LiveDetector(st.window),
            "a": [],
            "g": [],
            "t0": None,
            "t1": None,
        }
    results: dict[int, dict[str, Any]] = {}
    while len(results) < len(s.streams):
        got = s.link.pump(record=False)  # type: ignore[union-attr]
        if got is None:
            continue
        for inst, batch in got.items():
            if inst in results:
                continue
            stream = s.link.streams[inst]  # type: ignore[union-attr]
            res = _advance(s, stream, state[inst], batch)
            if res is not None:
                results[inst] = res
    return results


def _limits(s: Session, stream: SensorStream) -> dict[str, Any]:
    """The verification limits of one IMU: the profile's, widened by what the model the
    device stores cannot hold. A device holding offsets and per-axis scales only (no
    misalignment) outputs, at an orientation u still under gravity g,
    ``c = S (M⁻¹ g u + o_full − o_stored)``: its |c| differs from g by up to the largest
    ``| |c| − g |`` over the sphere, which is computed here from the full fit (the truth
    as well as the station knows it) and the values written (``stream.stored``: the
    projection of the full fit or the refit, station.stored_projection). The check then
    tests that the device applies what was written, at whatever orientation it is verified."""
    from station.calibration.coverage import fibonacci_sphere
    from station.targets import DEFAULT_VERIFY_ACCEL_NORM_MAX

    limits = dict(s.cfg.limits)
    base = float(limits.get("verify_accel_norm_max") or DEFAULT_VERIFY_ACCEL_NORM_MAX)
    full = (stream.record or {}).get("accelerometer") or {}
    stored = (stream.stored or {}).get("accelerometer") or {}
    try:
        m_full = np.asarray(full["matrix"], float).reshape(3, 3)
        o_full = np.asarray(full["offset"], float).reshape(3)
        m_st = np.asarray(stored["matrix"], float).reshape(3, 3)
        o_st = np.asarray(stored["offset"], float).reshape(3)
    except (KeyError, TypeError, ValueError):
        return limits
    g = s.cfg.gravity
    u = fibonacci_sphere(2000)
    raw = np.linalg.solve(m_full, (g * u).T).T + o_full  # (k, 3) raw reading at each u
    c = (raw - o_st) @ m_st.T
    worst = float(np.max(np.abs(np.linalg.norm(c, axis=1) - g)))
    limits["verify_accel_norm_max"] = base + worst
    limits["verify_model_limit_m_s2"] = worst
    return limits


def _advance(
    s: Session, stream: SensorStream, st: dict[str, Any], batch: Any
) -> dict[str, Any] | None:
    if batch.corrected is False:
        # uncorrected samples still queued (or in the reader's hands) from before the
        # switch: a loaded station can hold many device seconds of them
        if time.monotonic() > st["wall_deadline"]:
            return {
                "ok": False,
                "accel_norm_error": None,
                "gyro_norm": None,
                "message": "the device still sent uncorrected samples "
                f"{s.cfg.verify_timeout_s:g} s after the switch to its corrected output",
            }
        return None
    if not math.isfinite(st["deadline"]):
        st["deadline"] = float(batch.t[0]) + s.cfg.verify_timeout_s
        st["skip"] = float(batch.t[0]) + 0.25
    # a lagging station reads tens of device seconds in one batch: every still run in it
    # counts (not only the one at its end), and the samples up to the deadline count even
    # when the batch goes past it
    keep = (batch.t > st["skip"]) & (batch.t <= st["deadline"])
    if keep.any():
        dec = st["det"].push(batch.t[keep], batch.accel[keep], batch.gyro[keep])
        mask = dec.variance < stream.threshold
        cuts = np.flatnonzero(np.diff(mask.view(np.int8))) + 1
        bounds = np.concatenate([[0], cuts, [mask.size]]).astype(int)
        for lo, hi in itertools.pairwise(bounds):
            if lo == hi:
                continue
            if not mask[lo]:  # moving: the still run so far is over
                st["a"], st["g"], st["t0"] = [], [], None
                continue
            st["a"].append(dec.accel[lo:hi])
            st["g"].append(dec.gyro[lo:hi])
            st["t0"] = float(dec.t[lo]) if st["t0"] is None else st["t0"]
            st["t1"] = float(dec.t[hi - 1])
            if st["t1"] - st["t0"] >= s.cfg.verify_s:
                res = verify_checks(
                    np.concatenate(st["a"]),
                    np.concatenate(st["g"]),
                    s.cfg.gravity,
                    _limits(s, stream),
                )
                res["t"] = [round(st["t0"], 4), round(st["t1"], 4)]
                return res
    if float(batch.t[-1]) > st["deadline"]:
        return {
            "ok": False,
            "accel_norm_error": None,
            "gyro_norm": None,
            "message": f"the device did not hold still for {s.cfg.verify_s:g} s "
            f"within {s.cfg.verify_timeout_s:g} s",
        }
    return None
