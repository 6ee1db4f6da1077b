"""A whole calibration session on the simulated DroneCAN node (in-process, simulate=1)."""

from __future__ import annotations

import numpy as np
import pytest

sessions = pytest.importorskip("station.sessions")

pytestmark = pytest.mark.timeout(120)


@pytest.mark.slow
def test_session_writes_verifies_and_saves_on_the_dronecan_node(tmp_path, channel):
    from drivers.simulated.can_node import _SHARED, SimulatedCanNode
    from station.settings import Settings
    from station.storage import Store

    settings = Settings(data_dir=tmp_path, station_id="can-test")
    store = Store(settings.resolved_database_url)
    manager = sessions.SessionManager(settings, store, {})
    device = f"can:virtual:{channel}?protocol=dronecan&node=42&simulate=1&speed=50&seed=3&rate=50"
    try:
        s = manager.create(sessions.CreateSession(device=device, poses=16, warmup_s=20))
        assert s.wait_for(("review",), 90), s.snapshot()
        snap = s.snapshot()
        assert snap["review"]["pass"], snap["review"]["checks"]
        assert snap["stats"]["lost_samples"] == 0 and snap["stats"]["malformed"] == 0
        manager.write(s.id, confirm=True)
        assert s.wait_for(("done",), 60), s.snapshot()
        assert s.snapshot()["verify"]["ok"]
        node = next(n for key, n in _SHARED.items() if key[0] == f"virtual:{channel}")
        held = {k: p.value for k, p in node.params.items()}
        acc_m = np.array([[held[f"imu.acc.m_{r}{c}"] for c in "xyz"] for r in "xyz"])
        intr = node.device.intrinsics
        assert np.abs(acc_m - intr.acc_matrix).max() < 5e-4
        assert np.allclose([held[f"imu.acc.off_{a}"] for a in "xyz"], -intr.acc_bias, atol=3e-3)
        assert node.saves == 1 and node.reboot_values()["imu.acc.m_xx"] == held["imu.acc.m_xx"]
    finally:
        manager.close(timeout=10)
        store.close()
        SimulatedCanNode.stop_shared()
