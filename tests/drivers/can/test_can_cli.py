"""`station simulate can` runs a node; --monitor reads it back with the station's driver."""

from __future__ import annotations

import pytest

from station.cli import main


@pytest.mark.parametrize("protocol", ["dronecan", "dbc"])
def test_simulate_can_with_monitor(protocol, channel, capsys):
    rc = main(
        [
            "simulate",
            "can",
            "--channel",
            channel,
            "--protocol",
            protocol,
            "--rate",
            "100",
            "--duration",
            "1.6",
            "--monitor",
            "--status-hz",
            "5",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    assert f"simulated {protocol} IMU on virtual:{channel}" in out
    assert "monitor: " in out and "samples=" in out
    assert "gaps=0" in out


def test_simulate_can_rejects_a_bad_node_id(capsys):
    assert main(["simulate", "can", "--node", "200", "--duration", "0"]) == 2
    assert "not a DroneCAN node id" in capsys.readouterr().err
