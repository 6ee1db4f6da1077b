"""The temperature of the samples the live detector decides, however long the batches.

The detector decides each sample of a batch (its trailing window reaches at most
``window`` samples back), so the temperature of a decided sample is found in the batch
itself plus a short tail of the batch before. A loaded station reads batches of
thousands of samples: looking them up in a fixed-length tail instead clamped most of a
batch to one temperature (CI once saw a 12 °C ramp binned as 8 °C).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RecentTemperature:
    """``keep`` samples of the last batch's tail (device s, °C) kept between batches."""

    keep: int = 64
    t: np.ndarray = field(default_factory=lambda: np.empty(0))
    temp: np.ndarray = field(default_factory=lambda: np.empty(0))

    def extend(self, t: np.ndarray, temp: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Append one batch (``t`` (n,) s, ``temp`` (n,) °C or None); returns the finite
        (t, temp) of the kept tail plus the whole batch, for :meth:`at` and history."""
        t = np.asarray(t, float)
        temp_b = np.full(t.shape, np.nan) if temp is None else np.asarray(temp, float)
        all_t = np.concatenate([self.t, t])
        all_temp = np.concatenate([self.temp, temp_b])
        self.t, self.temp = all_t[-self.keep :], all_temp[-self.keep :]
        ok = np.isfinite(all_temp)
        return all_t[ok], all_temp[ok]

    @staticmethod
    def at(t_query: np.ndarray, known: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Temperatures (°C) at ``t_query`` (m,) from :meth:`extend`'s result; NaN when
        no temperature is known."""
        kt, ktemp = known
        if not kt.size:
            return np.full(np.shape(t_query), np.nan)
        return np.interp(t_query, kt, ktemp)
