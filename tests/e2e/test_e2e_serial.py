"""A serial IMU running the station's firmware (simulated on a pseudo-terminal),
end to end over HTTP, for the CSV and VectorNav line formats."""

from __future__ import annotations

import numpy as np
import pytest
from e2e_helpers import calibrate_over_http

from drivers.convention import Correction
from drivers.sim import StationConvention
from drivers.simulated.serial_peer import SerialPeer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


@pytest.fixture
def peer(request):
    # 1000 lines/s: the port is read in its own process (drivers/serial/reader.py), so
    # the replies do not queue behind the samples in this busy interpreter
    p = SerialPeer(request.param, rate_hz=50.0, speed=20.0, seed=31, warmup_s=60.0)
    p.start()
    yield p
    p.stop()


@pytest.mark.parametrize("peer", ["csv", "vectornav"], indirect=True)
def test_calibrate_serial_device_over_http(api, peer):
    device = f"serial:{peer.path}?baud=921600&format={peer.fmt}&rate=50"
    snap, result = calibrate_over_http(api, device, poses=14, warmup_s=20)
    assert snap["stats"]["malformed"] == 0
    assert result["target"]["accel_model"] == "full"  # the station's firmware holds it all
    conv = StationConvention()
    held = conv.correction(peer.firmware.saved)  # saved: it survives a reboot
    intr = peer.device.intrinsics
    truth = Correction(intr.acc_matrix, -intr.acc_bias, intr.gyro_matrix, -intr.gyro_bias)
    np.testing.assert_allclose(held.accel_matrix, truth.accel_matrix, atol=1e-3)
    np.testing.assert_allclose(held.accel_offset, truth.accel_offset, atol=5e-3)
    np.testing.assert_allclose(held.gyro_offset, truth.gyro_offset, atol=2e-3)
    np.testing.assert_allclose(held.gyro_matrix, truth.gyro_matrix, atol=1e-2)
