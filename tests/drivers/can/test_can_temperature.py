"""Temperature in the CAN streams: the DBC IMU's TEMP signal (optional in the mapping) and
the DroneCAN node's uavcan.equipment.device.Temperature held for the RawIMU samples after
it; the simulated nodes follow a thermal profile (``thermal=``) or a constant 25 °C."""

from __future__ import annotations

import time
from pathlib import Path

import dronecan
import numpy as np
import pytest
from dronecan import uavcan

from drivers.base import SampleBatch
from drivers.can import wire
from drivers.can.dbc import DbcMapping
from drivers.simulated.can_node import DEFAULT_MAP, SimulatedCanNode

# generous: the machine may be loaded (the answers and NodeStatus come late)
FAST = "protocol=dronecan&node=42&timeout=1.0&offline=3&discover=3"
RAMP = {"thermal": "ramp", "thermal_from": "20", "thermal_to": "60", "thermal_rate": "60",
        "thermal_soak": "0"}  # fmt: skip  # 1 °C per device second


def collect(driver, seconds: float) -> SampleBatch:
    batches, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        b = driver.read(timeout=0.05)
        if b is not None:
            batches.append(b)
    return SampleBatch.concat(batches)


def test_temperature_codec_matches_dronecan_both_ways() -> None:
    msg = uavcan.equipment.device.Temperature(device_id=513, temperature=310.25, error_flags=2)
    theirs = dronecan.transport.Transfer(payload=msg).payload
    ours = wire.encode_temperature(513, 310.25 - wire.KELVIN, 2)
    assert bytes(theirs) == ours
    device_id, temp_c, flags = wire.decode_temperature(bytes(theirs))
    assert (device_id, flags) == (513, 2)
    assert temp_c == pytest.approx(37.1, abs=0.01)
    assert wire.decode_temperature(ours[:4]) is None  # too short
    nan = wire.encode_temperature(1, float("nan"))
    assert wire.decode_temperature(nan) is None


def test_marks_are_not_decoded_as_samples() -> None:
    payload = wire.encode_raw_imu(np.array([1, 2]), np.full(2, 0.01), np.zeros((2, 3)),
                                  np.ones((2, 3)))  # fmt: skip
    items = [(0, payload[0]), (wire.MARK, b"x" * 8), (1, payload[1]), (2, b"short")]
    arrays, rejected = wire.decode_raw_imu(items)
    assert rejected == 1 and arrays.index.tolist() == [0, 2]


def test_dronecan_temperature_is_held_for_the_samples_after_it(make_node, open_can):
    node = make_node(node_id=42, speed=1.0, temp_hz=20.0, thermal=RAMP)
    d = open_can(FAST)
    d.start()
    b = collect(d, 1.5)
    assert len(b) > 100 and b.temp is not None
    assert node.temps_sent > 5
    assert "device_id 42" in d.info.details["temperature"]
    good = np.isfinite(b.temp)
    assert good.mean() > 0.9  # NaN only before the first Temperature
    # the node's temperature at each sample, to float16 (0.25 K) and one hold: 50 ms, or a
    # batch of up to 64 samples (0.32 s at 1 °C/s) when the loaded node falls behind
    truth = node.thermal.profile.true_temperature(b.t)
    assert np.abs(b.temp[good] - truth[good]).max() < 0.25 + 1.0 * 0.32 + 0.1
    assert np.ptp(b.temp[good]) > 0.8  # it really follows the ramp
    # held: constant between Temperature messages (steps, not per sample)
    steps = np.count_nonzero(np.diff(b.temp[good]))
    assert steps <= node.temps_sent


def test_dronecan_without_temperature_messages_has_none(make_node, open_can):
    make_node(node_id=42, temp_hz=0.0)
    d = open_can(FAST)
    d.start()
    b = collect(d, 0.6)
    assert len(b) > 50 and b.temp is None
    assert "temperature" not in d.info.details


def test_dronecan_constant_board_temperature(make_node, open_can):
    make_node(node_id=42)
    d = open_can(FAST)
    d.start()
    b = collect(d, 0.8)
    good = b.temp[np.isfinite(b.temp)]
    assert good.size > 50
    np.testing.assert_allclose(good, 25.0, atol=0.25)


def test_dbc_temperature_follows_the_profile(make_node, open_can, channel):
    node = make_node("dbc", thermal=RAMP)
    d = open_can(f"protocol=dbc&map={DEFAULT_MAP}&timeout=1.0&offline=3")
    d.start()
    b = collect(d, 1.5)
    assert len(b) > 100 and b.temp is not None
    truth = node.thermal.profile.true_temperature(b.t + node._ts_offset_us * 1e-6)
    # TEMP is 0.01 °C per bit; the node averages over its decimation (none here)
    assert np.abs(b.temp - truth).max() < 0.06
    assert np.ptp(b.temp) > 0.8


def test_dbc_mapping_without_temperature_streams_none(make_node, open_can, tmp_path: Path):
    lines = DEFAULT_MAP.read_text().splitlines(keepends=True)
    text = "".join(ln for ln in lines if not ln.startswith('temperature = "TEMP"'))
    text = text.replace('dbc = "imu.dbc"', f'dbc = "{DEFAULT_MAP.parent / "imu.dbc"}"')
    mapping = tmp_path / "imu-notemp.toml"
    mapping.write_text(text)
    assert DbcMapping.load(mapping).temperature is None
    make_node("dbc")
    d = open_can(f"protocol=dbc&map={mapping}&timeout=1.0&offline=3")
    d.start()
    b = collect(d, 0.6)
    assert len(b) > 50 and b.temp is None


def test_in_process_node_takes_thermal_options(open_can):
    query = FAST.replace("node=42", "node=43") + "&simulate=1&rate=100&thermal=selfheat"
    query += "&thermal_from=10&thermal_to=50&thermal_tau=1&temp_hz=50"
    try:
        d = open_can(query)
        node = d.simulated_node
        assert node.thermal is not None and node.thermal.profile.kind == "selfheat"
        d.start()
        b = collect(d, 1.5)
        good = b.temp[np.isfinite(b.temp)]
        assert good.size > 50 and good.max() > 20.0
    finally:
        SimulatedCanNode.stop_shared()
