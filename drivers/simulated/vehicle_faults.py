"""Faults the simulated vehicle can be given at run time (drivers/simulated/mavlink_vehicle.py):
unplug, hang and resume, a reboot in place, a replaced sensor. Faults set up front
(refused, clamped or dropped params, a short list reply) are VehicleConfig options."""

from __future__ import annotations


class VehicleFaultsMixin:
    """Unplug, hang, resume, reboot in place, replace a sensor."""

    def replace_sensor(self, i: int) -> None:
        """A new accelerometer/gyro for IMU ``i`` (another id): detected at the next boot."""
        self._replaced.add(i)

    def unplug(self) -> None:
        """Drop the current client now (it sees the connection close). UDP has no
        connection: the vehicle falls silent (sends nothing, ignores what arrives)
        until :meth:`resume`."""
        if self.transport == "udp":
            self._silent.set()
        self._unplug_now.set()

    def hang(self) -> None:
        """Fall silent without closing anything (a hung firmware, a half-open TCP
        connection): sends nothing, ignores what arrives, until :meth:`resume`."""
        self._silent.set()

    def resume(self) -> None:
        """Speak again after :meth:`hang` (or a UDP :meth:`unplug`): same address,
        streams as before."""
        self._silent.clear()

    @property
    def silent(self) -> bool:
        return self._silent.is_set()

    def reboot(self) -> None:
        """Restart the firmware in place (the link stays up): its clock starts again
        from 0, saved params are loaded, ArduPilot with INS_GYR_CAL=1 re-learns its gyro
        offsets. A reboot *command* also drops the link (see drivers/simulated/mavlink_vehicle.py)."""
        self._boot()

    @property
    def down(self) -> bool:
        """Rebooting: the link is down."""
        return self._down_until is not None
