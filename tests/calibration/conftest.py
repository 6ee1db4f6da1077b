"""Fixtures of the calibration engine's tests: the real Xsens recording (read with
numpy; the fast reader is not under test here). Helpers are in cal_helpers.py."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="session")
def xsens(xsens_files) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    acc = np.loadtxt(xsens_files[0])
    gyr = np.loadtxt(xsens_files[1])
    return acc[:, 0], acc[:, 1:], gyr[:, 1:]
