"""A whole calibration session over the serial transport: the simulated VectorNav on a
pty, the session manager, the fit, the parameter writes over the line protocol, verify."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.simulated.serial_peer import SerialPeer

pytestmark = pytest.mark.timeout(120)


@pytest.mark.slow
def test_session_over_serial_writes_the_truth(tmp_path: Path) -> None:
    pytest.importorskip("station.sessions")
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "sessions"))
    from session_helpers import run_to_review, wait_state

    from station.sessions import CreateSession, SessionManager
    from station.settings import Settings
    from station.storage import Store

    settings = Settings(data_dir=tmp_path, station_id="serial-test")
    store = Store(settings.resolved_database_url)
    # the simulated operator follows the station's prompts ($PPOSE), like a person at the bench
    # 50 Hz at 20x = 1000 lines/s: the port is read in its own process
    # (drivers/serial/reader.py), so neither the samples nor the parameter replies wait
    # for this interpreter (the simulated peer, the fit and the session threads share it)
    peer = SerialPeer("vectornav", rate_hz=50, speed=20, seed=3, scripted=False)
    manager = SessionManager(settings, store, {})
    try:
        path = peer.start()
        # the driver's own parameter timeout (0.5 s a try): what a device needs
        req = CreateSession(device=f"serial:{path}?format=vectornav", poses=24, warmup_s=30)
        s = run_to_review(manager, req, timeout=90)
        snap = s.snapshot()
        assert snap["review"]["pass"], snap["review"]["checks"]
        assert snap["stats"]["lost_samples"] == 0 and snap["stats"]["malformed"] == 0
        manager.write(s.id, confirm=True)
        assert wait_state(s, "done", timeout=60) == "done"
        assert s.snapshot()["verify"]["ok"]
        held = peer.firmware.saved  # written over the line protocol and saved
        acc_m = np.array([[held[f"ACC_M{i}{j}"] for j in (1, 2, 3)] for i in (1, 2, 3)])
        assert np.abs(acc_m - peer.device.intrinsics.acc_matrix).max() < 5e-4
        assert peer.firmware.saves == 1
    finally:
        manager.close(timeout=10)
        store.close()
        peer.stop()
