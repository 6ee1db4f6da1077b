"""CAN IMU nodes (simulated, python-can virtual bus), end to end over HTTP: a DroneCAN
node and the DBC-described custom IMU (configs/can/imu.dbc + imu.toml)."""

from __future__ import annotations

import secrets

import numpy as np
import pytest
from e2e_helpers import calibrate_over_http

from drivers.can.convention import CanImuConvention
from drivers.simulated.can_node import SimulatedCanNode
from drivers.simulated.device import OperatorConfig, SimulatedDevice

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


@pytest.fixture
def node(request):
    protocol = getattr(request, "param", "dronecan")
    device = SimulatedDevice(
        seed=21,
        rate_hz=100.0,
        speed=25.0,
        operator=OperatorConfig(warmup_s=25.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0)),
    )
    channel = f"e2e-{secrets.token_hex(4)}"  # a bus of its own: parallel runs do not meet
    n = SimulatedCanNode(device, channel=channel, node_id=42, seed=21, protocol=protocol)
    n.start()
    yield n
    n.stop()


@pytest.mark.parametrize("node", ["dronecan", "dbc"], indirect=True)
def test_calibrate_can_node_over_http(api, node):
    node.device.hold_still(60.0)  # the operator holds it still while the station connects
    device = f"can:virtual:{node.channel}?protocol={node.protocol}&node=42"
    snap, result = calibrate_over_http(api, device, poses=14, warmup_s=20)
    if node.protocol == "dronecan":
        assert snap["device"]["kind"] == "dronecan"
    assert result["target"]["accel_model"] == "full"  # the node holds the full model
    # the node now holds the sensor's true correction: M = T·K, offset = −bias
    conv = CanImuConvention()
    held = conv.correction({k: p.value for k, p in node.params.items() if k in conv.param_names()})
    truth = node.device.intrinsics
    rec_std = np.array(result["accelerometer"]["std"]["scale"]).max()
    np.testing.assert_allclose(held.accel_matrix, truth.acc_matrix, atol=max(6 * rec_std, 5e-4))
    np.testing.assert_allclose(held.accel_offset, -truth.acc_bias, atol=5e-3)
    np.testing.assert_allclose(held.gyro_offset, -truth.gyro_bias, atol=2e-3)
    np.testing.assert_allclose(held.gyro_matrix, truth.gyro_matrix, atol=1e-2)
    assert node.saves >= 1  # saved after the writes (DroneCAN: ExecuteOpcode SAVE)
