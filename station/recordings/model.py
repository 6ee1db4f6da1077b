"""The in-memory recording every reader returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Recording:
    """A validated recording, ready for the engine.

    Attributes:
        t: shape (n,), float64 seconds on the device clock, strictly increasing
            (re-timed and bridged where the validation said so).
        accel: shape (n, 3), float64, raw accelerometer units as recorded.
        gyro: shape (n, 3), float64, raw gyroscope units as recorded.
        temp: shape (n,), float64 °C, or None when the recording has no temperature.
        warnings: one-line, plain-language notes on what was fixed on the way in.
        source: the file(s) it came from, for messages and the record.
        format: ``csv``, ``imutk`` or ``imurec``.
        metadata: the session recording's header metadata (empty for text files).
        report: what the validation did (``dropped_invalid_rows``, ``bridged_samples``,
            ``retimed``, ...), JSON-serialisable.
    """

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temp: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)
    source: str = ""
    format: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    report: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.t[-1] - self.t[0]) if len(self) > 1 else 0.0

    @property
    def rate_hz(self) -> float:
        """Mean sample rate, Hz (0 for fewer than two samples)."""
        return (len(self) - 1) / self.duration_s if self.duration_s > 0 else 0.0
