"""Write: every IMU's parameters with read-back, all or nothing (DESIGN section 9).

If any write of any IMU fails (refused, mismatched read-back, timeout), every
parameter already written — of every IMU — is put back, newest first, and the
session fails with the reason and the list of what was restored.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from drivers.errors import (
    DeviceDisconnected,
    DriverError,
    UnknownParameter,
    WriteMismatch,
    WriteRefused,
)
from station.sessions.failures import Failure
from station.targets import read_back_matches

if TYPE_CHECKING:
    from collections.abc import Callable

    from station.sessions.session import Session


def run(
    s: Session, order: Callable[[list[tuple[Any, Any]]], list[tuple[Any, Any]]] | None = None
) -> None:
    """``order``: rearranges the (stream, change) list before writing (the thermal write
    puts every ENABLE last); None: stream by stream, in each plan's order."""
    driver = s.driver
    assert driver is not None
    plans = [(st, st.write_plan) for st in s.streams]
    s.set_state("writing", "confirmed")
    s.set_prompt("Writing the parameters to the device: do not disconnect it", None)
    bad = [c for _, p in plans for c in p.out_of_range]
    if bad:
        names = ", ".join(f"{c.name}={c.new:g}" for c in bad)
        raise Failure(
            "out_of_range",
            f"the fit gives values the device cannot hold: {names}",
            "nothing was written; check the sensor and the fixture, then calibrate again",
        )
    changes = [(st, c) for st, p in plans for c in p.changes]
    if order is not None:
        changes = order(changes)
    writes: list[dict[str, Any]] = []
    with s.lock:
        s.write_result = {
            "ok": False,
            "writes": writes,
            "total": len(changes),
            "rolled_back": False,
            "reason": None,
            "rollback": [],  # filled by _rollback: a reloaded page can still list them
        }
    written: list[Any] = []
    failure: tuple[str, str, str | None] | None = None
    for stream, change in changes:
        s.check_cancel()
        read_back: float | None = None
        try:
            read_back = float(driver.set_param(change.name, change.new))
            ok = read_back_matches(change.new, read_back)
        except WriteMismatch as exc:
            read_back, ok = float(exc.read_back), False
        except (WriteRefused, UnknownParameter) as exc:
            _log_write(s, writes, stream, change, None, False)
            failure = (exc.code, exc.message, exc.hint)
            break
        except DeviceDisconnected:
            raise
        except DriverError as exc:  # timeout: the value may or may not have landed
            written.append(change)
            _log_write(s, writes, stream, change, None, False)
            failure = (exc.code, exc.message, exc.hint)
            break
        written.append(change)
        _log_write(s, writes, stream, change, read_back, ok)
        if not ok:
            failure = (
                "write_mismatch",
                f"{change.name}: wrote {change.new!r} but the device holds {read_back!r}",
                "the device may clamp or round this parameter; check its valid range",
            )
            break
        s.link.pump(record=False)  # type: ignore[union-attr]  # keep draining the stream
    if failure is None:
        try:
            driver.save_params()
            s.store_call("record_param_write", s.id, "(save)", None, None, None, True, kind="save")
        except DeviceDisconnected:
            raise
        except DriverError as exc:
            s.store_call("record_param_write", s.id, "(save)", None, None, None, False, kind="save")
            failure = (exc.code, f"saving the parameters failed: {exc.message}", exc.hint)
    if failure is not None:
        rolled = _rollback(s, written)
        with s.lock:
            s.write_result.update(  # type: ignore[union-attr]
                {"ok": False, "rolled_back": rolled, "reason": failure[1], "code": failure[0]}
            )
        hint = (
            "the parameters already written were restored to their old values"
            if rolled
            else "restoring the old values failed too: check the device's parameters by hand"
        )
        if len(s.streams) > 1 and written:
            hint += f" (all IMUs: {len(written)} parameter(s) put back)"
        raise Failure(
            failure[0], f"writing failed: {failure[1]}", f"{hint}. {failure[2] or ''}".strip()
        )
    with s.lock:
        s.write_result["ok"] = True  # type: ignore[index]


def _log_write(
    s: Session,
    writes: list[dict[str, Any]],
    stream: Any,
    change: Any,
    read_back: float | None,
    ok: bool,
) -> None:
    entry = {
        "name": change.name,
        "old": change.old,
        "new": change.new,
        "read_back": read_back,
        "ok": bool(ok),
        "imu": stream.instance,
    }
    with s.lock:
        writes.append(entry)
        total = (s.write_result or {}).get("total", len(writes))
    s.events.publish("write", {**entry, "done": len(writes), "total": total}, s.t_device)
    s.store_call(
        "record_param_write",
        s.id,
        change.name,
        change.old,
        change.new,
        read_back,
        bool(ok),
        kind="write",
    )


def _rollback(s: Session, written: list[Any]) -> bool:
    """Restore the old values of ``written`` (newest first); True if all came back."""
    driver = s.driver
    assert driver is not None
    all_ok = True
    for change in reversed(written):
        if change.old is None:
            continue
        read_back: float | None = None
        message: str | None = None
        try:
            read_back = float(driver.set_param(change.name, change.old))
            ok = read_back_matches(change.old, read_back)
            if not ok:
                message = f"{change.name}: wrote {change.old!r} but the device holds {read_back!r}"
        except WriteMismatch as exc:
            read_back, ok, message = float(exc.read_back), False, exc.message
        except DriverError as exc:
            ok, message = False, exc.message
        all_ok &= ok
        entry = {"name": change.name, "value": change.old, "ok": bool(ok), "message": message}
        with s.lock:
            if s.write_result is not None:
                s.write_result.setdefault("rollback", []).append(dict(entry))
        s.events.publish("rollback", entry, s.t_device)
        s.store_call(
            "record_param_write",
            s.id,
            change.name,
            change.new,
            change.old,
            read_back,
            ok,
            kind="rollback",
        )
    if written:
        try:
            driver.save_params()
        except DriverError:
            all_ok = False
    return all_ok
