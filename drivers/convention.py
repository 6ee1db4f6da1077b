"""How a device stores its IMU calibration, as the driver knows it.

Every convention maps between the station's correction of *uncorrected* SI
samples (DESIGN section 3: ``a_body = M_a @ (a_raw - o_a)``, ``w_body = M_g @
(w_raw - o_g)``) and the device's parameters. Drivers use :meth:`correction`
to un-apply what the device applies to its streamed output; the station uses
:meth:`to_params` to turn a fit into parameter writes.

A convention for a new firmware is a small subclass (see ``drivers/mavlink``
for ArduPilot and PX4, ``drivers/sim.py`` for the station's own firmware).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

#: which part of the sensor model a device can hold, per sensor
ModelPart = Literal["full", "scale_bias", "bias", "none"]


@dataclass(frozen=True)
class Correction:
    """A correction in the station's convention: body = matrix @ (raw - offset).

    Shapes: matrices (3, 3), offsets (3,). Units: SI (m/s², rad/s).
    """

    accel_matrix: np.ndarray = field(default_factory=lambda: np.eye(3))
    accel_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_matrix: np.ndarray = field(default_factory=lambda: np.eye(3))
    gyro_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def apply(self, accel: np.ndarray, gyro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) uncorrected → (n, 3) corrected."""
        return (accel - self.accel_offset) @ self.accel_matrix.T, (
            gyro - self.gyro_offset
        ) @ self.gyro_matrix.T

    def unapply(self, accel: np.ndarray, gyro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) corrected (what the device streams) → (n, 3) uncorrected."""
        acc = np.linalg.solve(self.accel_matrix, accel.T).T + self.accel_offset
        gyr = np.linalg.solve(self.gyro_matrix, gyro.T).T + self.gyro_offset
        return acc, gyr


class CalibrationConvention(ABC):
    """One firmware's calibration parameters."""

    #: short name, e.g. "ardupilot", "px4", "dronecan", "station"
    name: str = ""
    #: what the device can hold of the model
    accel_model: ModelPart = "full"
    gyro_model: ModelPart = "full"
    #: a reboot is needed before the new values take effect
    reboot_required: bool = False

    @abstractmethod
    def param_names(self) -> list[str]:
        """The parameters :meth:`to_params` writes, in write order."""

    @abstractmethod
    def correction(self, params: dict[str, float]) -> Correction:
        """The correction the device applies with these parameter values."""

    @abstractmethod
    def to_params(self, correction: Correction) -> dict[str, float]:
        """Parameter values that make the device apply ``correction``.

        The parts the device cannot hold (see ``accel_model``/``gyro_model``)
        are ignored here: fit the restricted model first.
        """

    def limits(self) -> dict[str, tuple[float, float]]:
        """Valid range per parameter; a value outside is refused before writing."""
        return {}

    def extra_writes(self, current: dict[str, float]) -> dict[str, float]:
        """Writes the firmware needs beside the calibration (e.g. ArduPilot's INS_ACC_ID)."""
        return {}
