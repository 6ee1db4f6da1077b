"""The MAVLink parameter protocol of the driver (drivers/mavlink/driver.py):
PARAM_REQUEST_READ / _LIST, PARAM_SET with its echo read back, and the value cache
the link thread fills from every PARAM_VALUE (drivers/mavlink/params.py encodes)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import all as dialect

from drivers.errors import DeviceTimeout, UnknownParameter, WriteMismatch, WriteRefused
from drivers.mavlink import params as P
from drivers.mavlink.firmware import ROTATION_PARAMS

MAV = dialect
ENCODING: dict[str, P.Encoding] = {"ardupilot": "ccast", "px4": "bytewise", "mavlink": "ccast"}
ECHO_GRACE_S = 0.25  # s to wait for the echo of a new value after another PARAM_VALUE


@dataclass
class _Param:
    value: float
    type: int
    index: int


class ParamProtocolMixin:
    """get / list / set / save parameters over MAVLink."""

    def _read_many(self, names: list[str]) -> dict[str, float | None]:
        """Read several parameters at once: every request sent, then the missing ones
        again (``retries`` rounds of ``param_timeout``). None: the vehicle has no such
        parameter (it kept sending but never answered). Raises DeviceTimeout when the
        link itself is silent."""
        sysid, compid = self._target
        wanted = [n for n in dict.fromkeys(names) if len(n) <= 16]
        if self._listed is not None:
            wanted = [n for n in wanted if n in self._listed]
        got: dict[str, float | None] = dict.fromkeys(names)
        missing = set(wanted)
        t0 = time.monotonic()
        with self._waiting(
            lambda m: m._type == "PARAM_VALUE" and P.param_name(m.param_id) in missing
        ) as w:
            for _ in range(self.retries):
                for name in sorted(missing):
                    self._send(
                        MAV.MAVLink_param_request_read_message(sysid, compid, name.encode(), -1)
                    )
                deadline = time.monotonic() + self.param_timeout
                while missing and time.monotonic() < deadline:
                    msg = w.get(deadline - time.monotonic())
                    if msg is not None:
                        missing.discard(P.param_name(msg.param_id))
                if not missing:
                    break
        self._raise_link_error()
        if missing and not self._alive_since(t0):
            raise DeviceTimeout(
                f"no answer from the vehicle for {', '.join(sorted(missing))}",
                hint="the link seems silent: check the connection",
            )
        with self._param_lock:
            for name in wanted:
                if name not in missing and name in self._params:
                    got[name] = self._params[name].value
        return got

    def _encoding(self) -> P.Encoding:
        if self._param_encoding is not None:
            return self._param_encoding
        return ENCODING.get(self.profile or self._autopilot, "ccast")

    def _on_param_value(self, m: Any) -> None:
        name = P.param_name(m.param_id)
        ptype = int(m.param_type)
        value = P.decode_value(P.value_bytes(m), ptype, self._encoding())
        with self._param_lock:
            old = self._params.get(name)
            index = int(m.param_index)
            if index >= 0xFFFF and old is not None:
                index = old.index
            self._params[name] = _Param(value, ptype, index)
            if m.param_count and m.param_count < 0xFFFF:
                self._param_count = int(m.param_count)

    def _alive_since(self, t0: float) -> bool:
        return self._last_rx > t0

    def get_param(self, name: str) -> float:
        return self._read_param(name).value

    def _read_param(self, name: str) -> _Param:
        if len(name) > 16:
            raise UnknownParameter(name, f"{name!r} is longer than MAVLink's 16-character names")
        if self._listed is not None and name not in self._listed:
            raise UnknownParameter(name, f"the vehicle has no parameter {name!r} (not in its list)")
        sysid, compid = self._target
        t0 = time.monotonic()
        with self._waiting(
            lambda m: m._type == "PARAM_VALUE" and P.param_name(m.param_id) == name
        ) as w:
            for _ in range(self.retries):
                self._send(MAV.MAVLink_param_request_read_message(sysid, compid, name.encode(), -1))
                if w.get(self.param_timeout) is not None:
                    with self._param_lock:
                        return self._params[name]
        self._raise_link_error()
        if self._alive_since(t0):
            raise UnknownParameter(
                name,
                f"the vehicle has no parameter {name!r} (no answer to {self.retries} requests "
                "while it kept sending)",
                hint="check the name and the firmware; some parameters appear only once a feature is enabled",
            )
        raise DeviceTimeout(
            f"no answer from the vehicle for {name} after {self.retries} tries",
            hint="the link seems silent: check the connection",
        )

    def list_params(self) -> dict[str, float]:
        """All parameters (PARAM_REQUEST_LIST, then missing indices re-requested one by one)."""
        sysid, compid = self._target
        got: dict[int, str] = {}
        with self._waiting(lambda m: m._type == "PARAM_VALUE") as w:
            self._send(MAV.MAVLink_param_request_list_message(sysid, compid))
            count: int | None = None
            for round_ in range(self.retries + 1):
                while True:
                    msg = w.get(self.param_timeout)
                    if msg is None:
                        break
                    if msg.param_count and msg.param_count < 0xFFFF:
                        count = int(msg.param_count)
                    if msg.param_index < 0xFFFF:
                        got[int(msg.param_index)] = P.param_name(msg.param_id)
                    if count is not None and len(got) >= count:
                        break
                if count is None:
                    self._raise_link_error()
                    raise DeviceTimeout("the vehicle did not answer PARAM_REQUEST_LIST")
                missing = [i for i in range(count) if i not in got]
                if not missing:
                    break
                if round_ == self.retries:
                    raise DeviceTimeout(
                        f"{len(missing)} of {count} parameters never arrived "
                        f"(after {self.retries} re-requests)",
                        hint="the link may be overloaded: lower the stream rate and retry",
                    )
                for i in missing:
                    self._send(MAV.MAVLink_param_request_read_message(sysid, compid, b"", i))
        names = set(got.values())
        self._listed = names
        with self._param_lock:
            return {n: self._params[n].value for n in sorted(names) if n in self._params}

    def set_param(self, name: str, value: float) -> float:
        entry = self._params.get(name) or self._read_param(name)
        ptype, old = entry.type, entry.value
        try:
            wire = P.encode_value(value, ptype, self._encoding())
        except ValueError as exc:
            raise WriteRefused(
                name, value, f"station: {exc}", hint="not sent to the vehicle"
            ) from None
        expected = float(round(value)) if ptype in P.INT_TYPES else float(np.float32(value))
        sysid, compid = self._target
        status_mark = self._status_seq
        echo = None
        with self._waiting(
            lambda m: m._type == "PARAM_VALUE" and P.param_name(m.param_id) == name
        ) as w:
            for _ in range(self.retries):
                self._send(MAV.MAVLink_param_set_message(sysid, compid, name.encode(), wire, ptype))
                echo = w.get(self.param_timeout)
                if echo is None:
                    continue
                # a PARAM_VALUE of this name may be a late answer to an earlier read (a
                # refresh after a reconnect): give the echo of the new value a moment
                deadline = time.monotonic() + ECHO_GRACE_S
                while not self._echo_is(echo, expected, ptype):
                    later = w.get(deadline - time.monotonic())
                    if later is None:
                        break
                    echo = later
                break
        if echo is None:
            self._raise_link_error()
            with self._param_lock:
                self._params.pop(name, None)  # its value on the vehicle is unknown now
            raise DeviceTimeout(
                f"no echo for {name}={value!r} after {self.retries} tries",
                hint="the vehicle may or may not hold the new value: read it back before going on",
            )
        got = P.decode_value(P.value_bytes(echo), int(echo.param_type), self._encoding())
        if any(
            name in c.param_names() or name in (getattr(c, "acc_id", ""),)
            for c in self._convs.values()
        ):
            # whatever the vehicle now holds is what it applies to its stream
            self._refresh_correction_from_cache()
        elif name in ROTATION_PARAMS or name.startswith("CUST_ROT"):
            self._load_correction()  # the board rotation the vehicle applies changed
        elif self._is_thermal_param(name):
            # the vehicle applies its new thermal compensation from now on
            names = self._thermal_flag_names()
            with self._param_lock:
                flags = {n: (self._params[n].value if n in self._params else None) for n in names}
            self._load_thermal(flags, cached=True)
        if P.same_value(got, expected, ptype):
            return got
        if P.same_value(got, old, ptype):
            reason = self._status_since(status_mark, wait=0.3)
            raise WriteRefused(
                name,
                value,
                reason or "the vehicle kept the old value",
                hint="the vehicle is unchanged",
            )
        raise WriteMismatch(name, expected, got)

    def _echo_is(self, msg: Any, expected: float, ptype: int) -> bool:
        value = P.decode_value(P.value_bytes(msg), int(msg.param_type), self._encoding())
        return P.same_value(value, expected, ptype)

    def save_params(self) -> None:
        """ArduPilot and PX4 both store a parameter when it is set; PX4 is also asked
        to write its storage now (MAV_CMD_PREFLIGHT_STORAGE) so a power cut right
        after the write cannot lose it."""
        if self.profile != "px4":
            return
        result = self._command(
            MAV.MAV_CMD_PREFLIGHT_STORAGE, 1, 0, timeout=max(self.param_timeout, 2.0)
        )
        if result is None:
            raise DeviceTimeout("the vehicle did not acknowledge MAV_CMD_PREFLIGHT_STORAGE")
        if result != MAV.MAV_RESULT_ACCEPTED:
            raise WriteRefused("(parameter storage)", 1.0, f"MAV_RESULT {result}")
