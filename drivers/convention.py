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
from typing import ClassVar, Literal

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


SensorName = Literal["accel", "gyro"]


class MatrixOffsetConvention(CalibrationConvention):
    """The full model held as a 3×3 matrix (row-major) and an offset per sensor,
    exactly the station's correction: 24 parameters. Subclasses name them.

    Defaults are the identity (M = I, o = 0); a parameter the device does not
    report is taken at its default.
    """

    accel_model: ModelPart = "full"
    gyro_model: ModelPart = "full"

    DIAGONAL_RANGE: ClassVar[tuple[float, float]] = (0.5, 1.5)
    OFF_DIAGONAL_LIMIT: ClassVar[float] = 0.2
    OFFSET_LIMIT: ClassVar[dict[str, float]] = {"accel": 5.0, "gyro": 1.0}  # m/s², rad/s
    #: parameter order within a sensor: offsets then matrix, or matrix then offsets
    OFFSETS_FIRST: ClassVar[bool] = False

    @abstractmethod
    def matrix_names(self, sensor: SensorName) -> list[str]:
        """The 9 names of M's entries, row-major."""

    @abstractmethod
    def offset_names(self, sensor: SensorName) -> list[str]:
        """The 3 names of the offset, x y z."""

    def _names(self, sensor: SensorName) -> list[str]:
        m, o = self.matrix_names(sensor), self.offset_names(sensor)
        return o + m if self.OFFSETS_FIRST else m + o

    def param_names(self) -> list[str]:
        return self._names("accel") + self._names("gyro")

    def defaults(self) -> dict[str, float]:
        return self.to_params(Correction())

    def correction(self, params: dict[str, float]) -> Correction:
        p = {**self.defaults(), **params}

        def part(sensor: SensorName) -> tuple[np.ndarray, np.ndarray]:
            m = np.array([p[n] for n in self.matrix_names(sensor)], float).reshape(3, 3)
            return m, np.array([p[n] for n in self.offset_names(sensor)], float)

        (am, ao), (gm, go) = part("accel"), part("gyro")
        return Correction(am, ao, gm, go)

    def to_params(self, correction: Correction) -> dict[str, float]:
        values: dict[str, float] = {}
        for sensor, m, o in (
            ("accel", correction.accel_matrix, correction.accel_offset),
            ("gyro", correction.gyro_matrix, correction.gyro_offset),
        ):
            values.update(
                zip(self.matrix_names(sensor), np.asarray(m, float).ravel().tolist(), strict=True)
            )
            values.update(
                zip(self.offset_names(sensor), np.asarray(o, float).tolist(), strict=True)
            )
        return {name: float(values[name]) for name in self.param_names()}

    def limits(self) -> dict[str, tuple[float, float]]:
        off_diag = (-self.OFF_DIAGONAL_LIMIT, self.OFF_DIAGONAL_LIMIT)
        out: dict[str, tuple[float, float]] = {}
        for sensor in ("accel", "gyro"):
            for k, name in enumerate(self.matrix_names(sensor)):
                out[name] = self.DIAGONAL_RANGE if k in (0, 4, 8) else off_diag
            lim = self.OFFSET_LIMIT[sensor]
            out.update(dict.fromkeys(self.offset_names(sensor), (-lim, lim)))
        return out
