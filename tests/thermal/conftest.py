"""Fixtures of the thermal tests: simulated chamber ramps with known truth (cached)."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only contend

import pytest

from drivers.simulated.thermal import (
    TemperatureProfile,
    ThermalSessionConfig,
    simulate_thermal_session,
)
from station.calibration.thermal import StillSegment, fit_thermal


def session(seed: int = 0, poses: int = 6, drift: float = 1.0, **kw):
    profile = kw.pop("profile", TemperatureProfile(start=0.0, end=50.0, rate=1.0, soak_s=60.0))
    cfg = ThermalSessionConfig(
        seed=seed, profile=profile, rate_hz=10.0, poses=poses, drift=drift, **kw
    )
    return simulate_thermal_session(cfg)


def segments(sim) -> list[StillSegment]:
    return [StillSegment(**d) for d in sim.segments]


@pytest.fixture(scope="session")
def faces():
    """A six-face chamber ramp 0 -> 50 °C, its segments and the station's fit."""
    sim = session(seed=3)
    segs = segments(sim)
    return sim, segs, fit_thermal(segs)


@pytest.fixture(scope="session")
def one_pose():
    """A one-pose ramp (what the firmware's own learning expects)."""
    sim = session(seed=4, poses=1)
    segs = segments(sim)
    return sim, segs, fit_thermal(segs)
