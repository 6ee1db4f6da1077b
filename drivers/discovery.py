"""Serial ports on this machine, and the simulated devices always available.

Used by ``station devices`` and ``GET /api/devices``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

#: devices that need no hardware (the embedded simulator)
SIMULATED_DEFAULTS = (
    ("sim:", "the embedded simulated IMU (station firmware)"),
    ("sim:?speed=10&rate=200", "the simulated IMU, device clock 10x faster than real time"),
)


@dataclass
class DiscoveredDevice:
    device: str  # a device string to open it with
    description: str
    kind: str  # "serial" | "sim"
    details: dict

    def as_dict(self) -> dict:
        return asdict(self)


def serial_ports() -> list[DiscoveredDevice]:
    """Ports pyserial sees (USB adapters, on-board UARTs), as ``serial:`` strings."""
    from serial.tools import list_ports

    out = []
    for p in sorted(list_ports.comports(), key=lambda p: p.device):
        details = {
            k: v
            for k, v in (
                ("vid", f"{p.vid:04x}" if p.vid is not None else None),
                ("pid", f"{p.pid:04x}" if p.pid is not None else None),
                ("serial_number", p.serial_number),
                ("manufacturer", p.manufacturer),
                ("product", p.product),
                ("hwid", p.hwid),
            )
            if v
        }
        out.append(
            DiscoveredDevice(f"serial:{p.device}", p.description or p.device, "serial", details)
        )
    return out


def discover(include_simulated: bool = True) -> list[DiscoveredDevice]:
    devices = serial_ports()
    if include_simulated:
        devices += [DiscoveredDevice(d, text, "sim", {}) for d, text in SIMULATED_DEFAULTS]
    return devices


def port_identity(port: str) -> str:
    """A stable identity for the device on ``port``: USB vid:pid:serial when the
    adapter has a serial number, else the port path."""
    import os

    # a stable name (/dev/serial/by-id/..., a symlink) names the node the adapter has now
    real = os.path.realpath(port)
    try:
        from serial.tools import list_ports

        for p in list_ports.comports():
            if p.device in (port, real) and p.serial_number:
                return f"usb-{p.vid or 0:04x}:{p.pid or 0:04x}:{p.serial_number}"
    except Exception:  # enumeration is best effort: fall back to the path
        pass
    return f"serial:{port}"
