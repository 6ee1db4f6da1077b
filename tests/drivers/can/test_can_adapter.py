"""The adapter that lets dronecan 1.0.27 run over python-can 4.6 (DESIGN section 5)."""

from __future__ import annotations

import time

import can
import dronecan
import pytest
from dronecan import uavcan

from drivers.can.dronecan_adapter import PythonCanAdapter


@pytest.fixture
def buses(channel):
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    yield a, b
    for bus in (a, b):
        bus.shutdown()


def test_python_can_4_has_no_flush_tx_buffer(buses):
    """The reason for fix 1: dronecan's own driver calls this after every frame."""
    with pytest.raises(NotImplementedError):
        buses[0].flush_tx_buffer()


def test_adapter_sends_without_flushing(buses):
    a, b = buses
    node = dronecan.node.Node(PythonCanAdapter(a), node_id=10)
    node.broadcast(uavcan.protocol.NodeStatus(uptime_sec=5))
    msg = b.recv(timeout=1.0)
    assert msg is not None and msg.is_extended_id
    assert (msg.arbitration_id >> 8) & 0xFFFF == 341 and msg.arbitration_id & 0x7F == 10


def test_receive_timeout_is_in_seconds(buses):
    """Fix 2: dronecan's driver passes ms to recv(), which takes s (0.05 would wait 50 s)."""
    adapter = PythonCanAdapter(buses[0])
    t0 = time.monotonic()
    assert adapter.receive(0.05) is None
    assert 0.04 <= time.monotonic() - t0 < 0.5


def test_service_round_trip_between_two_dronecan_nodes(buses):
    a, b = buses
    server = dronecan.node.Node(PythonCanAdapter(a), node_id=42)
    server.node_info.name = "unit.test"
    client = dronecan.node.Node(PythonCanAdapter(b), node_id=127)
    got = []
    client.request(uavcan.protocol.GetNodeInfo.Request(), 42, got.append, timeout=1.0)
    deadline = time.monotonic() + 2.0
    while not got and time.monotonic() < deadline:
        server.spin(0.005)
        client.spin(0.005)
    assert got and got[0] is not None
    assert got[0].response.name.decode() == "unit.test"


def test_bus_errors_propagate_instead_of_being_swallowed(buses):
    a, _ = buses
    adapter = PythonCanAdapter(a)
    a.shutdown()
    with pytest.raises(can.CanError):
        adapter.receive(0.01)


def test_non_extended_frames_are_skipped(buses):
    a, b = buses
    b.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
    b.send(can.Message(arbitration_id=0x1234567, data=b"\x02\xc0", is_extended_id=True))
    frame = PythonCanAdapter(a).receive(1.0)
    assert frame is not None and frame.id == 0x1234567 and bytes(frame.data) == b"\x02\xc0"


def test_socketcan_interfaces_are_found_by_net_device_type(tmp_path):
    from drivers.can.bus import socketcan_interfaces

    for name, kind in (("can0", "280"), ("eth0", "1"), ("vcan1", "280\n")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "type").write_text(kind)
    (tmp_path / "broken").mkdir()
    assert socketcan_interfaces(str(tmp_path)) == ["can0", "vcan1"]
    assert socketcan_interfaces(str(tmp_path / "missing")) == []
