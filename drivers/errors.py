"""Typed driver errors. A disconnect is not a parse error is not a refused write.

Every error carries a plain-language ``message`` and, where it helps, a ``hint``
telling the operator what to do next.
"""

from __future__ import annotations


class DriverError(Exception):
    """Base of every driver error."""

    code = "driver_error"

    def __init__(self, message: str, *, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return self.message if not self.hint else f"{self.message} ({self.hint})"


class DeviceNotFound(DriverError):
    """The device string names nothing that can be opened (no port, no peer)."""

    code = "device_not_found"


class DeviceDisconnected(DriverError):
    """The connection was lost (unplugged, peer closed, port vanished)."""

    code = "device_disconnected"


class DeviceTimeout(DriverError):
    """The device did not answer in time."""

    code = "device_timeout"


class MalformedInput(DriverError):
    """Bytes that do not parse. Counted by streams, raised only where fatal."""

    code = "malformed_input"


class UnknownParameter(DriverError):
    """The device does not hold a parameter of that name."""

    code = "unknown_parameter"

    def __init__(self, name: str, message: str | None = None, *, hint: str | None = None) -> None:
        super().__init__(message or f"the device has no parameter {name!r}", hint=hint)
        self.name = name


class WriteRefused(DriverError):
    """The device refused a parameter write; ``reason`` is the device's own words if any."""

    code = "write_refused"

    def __init__(
        self,
        name: str,
        value: float,
        reason: str | None = None,
        *,
        hint: str | None = None,
    ) -> None:
        text = f"the device refused {name}={value!r}"
        if reason:
            text += f": {reason}"
        super().__init__(text, hint=hint)
        self.name = name
        self.value = value
        self.reason = reason


class WriteMismatch(DriverError):
    """The value read back after a write differs from the value written."""

    code = "write_mismatch"

    def __init__(self, name: str, written: float, read_back: float) -> None:
        super().__init__(
            f"{name}: wrote {written!r} but the device holds {read_back!r}",
            hint="the device may clamp or round this parameter; check its valid range",
        )
        self.name = name
        self.written = written
        self.read_back = read_back


class UnsupportedOperation(DriverError):
    """The transport or device cannot do this (e.g. params on a read-only CSV stream)."""

    code = "unsupported"
