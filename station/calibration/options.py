"""What to fit (:class:`FitOptions`) and the engine's fixed choices: the gyro bias
models and the fewest static intervals it fits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from station.calibration.errors import InvalidInputError
from station.calibration.static_detection import DetectorConfig

#: FitOptions.gyro_bias values (see FitOptions)
GYRO_BIAS_OPTIONS = ("pooled", "interpolated", "auto")
#: fewest static intervals (the initial still period included) the engine fits: 9 give
#: the 9 accelerometer parameters and 8 motions for the 12 gyro ones; below
#: quality.RECOMMENDED_POSES the fit says so (few_poses) and its std is honest
MIN_INTERVALS = 9


def _default_detector() -> DetectorConfig:
    return DetectorConfig(min_intervals=MIN_INTERVALS)


@dataclass(frozen=True)
class FitOptions:
    """What to fit.

    accel_model: ``full`` | ``scale_bias`` (misalignment fixed at 0).
    gyro_model: ``full`` | ``scale_bias`` | ``bias`` (T = I, K = nominal scale of
    the detected unit; only the bias from the still period).
    refine_gyro_bias: fit the gyro bias jointly, with the still-period estimate as a prior.
    robust: drop (and report) poses and motions whose residual is an outlier.
    gyro_bias: how the gyro bias behaves over the session.
      ``pooled`` (default): one constant bias, measured by every still pose together.
      ``interpolated``: the bias may drift; during each motion it is linear in
      time between the biases at the still poses before and after it (each
      pose's bias measured by its mean gyro, its noise known from the pose's
      length, and tied to its neighbours by a random walk whose size the poses
      show), so the drift does not leak into misalignment and scale. The
      record's gyroscope ``bias`` (and ``offset``, ``std.bias``) is then the
      bias of the initial still period (the first static interval); every
      pose's is in ``gyroscope.bias_series``. See gyro_fit's module docstring.
      ``auto``: ``pooled``, refitted as ``interpolated`` when the pooled fit
      raises the ``gyro_bias_drift`` flag (identical to ``pooled`` otherwise).
    gyro_nominal_scale: the raw gyro unit's nominal scale when the caller knows it
      (e.g. 1.0: the station's drivers hand rad/s, drivers/units.py). The ``bias``
      model holds the scale there, and motions that cannot determine the scale
      (face poses turned by 180° barely turn about some axes) fall back to the
      ``bias`` model at it instead of the ``gyro_unobservable`` error; None: the
      unit is told from the fitted scales (counts have no nominal).
    """

    accel_model: str = "full"
    gyro_model: str = "full"
    refine_gyro_bias: bool = True
    robust: bool = True
    outlier_sigma: float = 5.0
    detector: DetectorConfig = field(default_factory=_default_detector)
    gyro_bias: str = "pooled"
    gyro_nominal_scale: float | None = None

    def __post_init__(self) -> None:
        if self.gyro_nominal_scale is not None and not (
            math.isfinite(self.gyro_nominal_scale) and self.gyro_nominal_scale > 0
        ):
            raise InvalidInputError(
                f"gyro_nominal_scale must be a positive number, not {self.gyro_nominal_scale!r}"
            )
        if self.accel_model not in ("full", "scale_bias"):
            raise InvalidInputError(
                f"accel_model must be 'full' or 'scale_bias', not {self.accel_model!r}"
            )
        if self.gyro_model not in ("full", "scale_bias", "bias"):
            raise InvalidInputError(
                f"gyro_model must be 'full', 'scale_bias' or 'bias', not {self.gyro_model!r}"
            )
        if self.gyro_bias not in GYRO_BIAS_OPTIONS:
            raise InvalidInputError(
                f"gyro_bias must be 'pooled', 'interpolated' or 'auto', not {self.gyro_bias!r}"
            )
