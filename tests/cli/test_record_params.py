"""``station record``, ``station params``, ``station devices`` and device profiles."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from station.cli import main
from station.profiles import ProfileError, load_profiles, resolve_device


@pytest.fixture
def peer():
    from drivers.simulated.serial_peer import SerialPeer

    made = []

    def make(fmt: str = "vectornav", **kw):
        p = SerialPeer(fmt, **kw)
        p.start()
        made.append(p)
        return p

    yield make
    for p in made:
        p.stop()


def test_record_sim_to_csv(tmp_path: Path, capsys) -> None:
    out = tmp_path / "rec.csv"
    rc = main(
        [
            "record",
            "sim:?seed=2&speed=20&rate=200",
            "--duration",
            "0.6",
            "-o",
            str(out),
            "--json",
            "-q",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    from station.recordings import load_recording

    rec = load_recording(out)
    n = summary["samples"]
    assert n == rec.t.shape[0]
    assert 1200 < n < 3000  # 0.6 s wall × 20 × 200 Hz ≈ 2400
    assert np.allclose(np.diff(rec.t), 1 / 200)
    assert summary["gaps"] == 0 and summary["dropped_samples"] == 0
    assert summary["unique_id"] == "SIM-2"
    assert "uncorrected" in out.read_text()[:400]


def test_record_serial_to_imurec(tmp_path: Path, peer, capsys) -> None:
    p = peer("vectornav", rate_hz=400, speed=2)
    out = tmp_path / "rec.imurec"
    rc = main(["record", f"serial:{p.path}?format=vectornav", "-d", "0.5", "-o", str(out), "-q"])
    assert rc == 0
    assert "gaps 0, lost 0" in capsys.readouterr().out
    from station.recordings import load_recording

    rec = load_recording(out)
    assert rec.t.shape[0] > 200 and np.allclose(np.diff(rec.t), 1 / 400)


def test_record_unplug_keeps_samples_and_fails(tmp_path: Path, peer, capsys) -> None:
    # 6 s (wall) before the unplug: the serial reader process is up by then, even on a
    # loaded machine (it starts a process of its own; 3 s was once not enough)
    p = peer("csv", rate_hz=200, speed=4, unplug_after=24.0)
    out = tmp_path / "rec.csv"
    rc = main(["record", f"serial:{p.path}?format=csv", "-d", "12", "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "disconnected" in err
    rows = [ln for ln in out.read_text().splitlines() if ln and ln[0].isdigit()]
    assert len(rows) > 50  # what arrived before the unplug is on disk


def test_params_over_serial(peer, capsys) -> None:
    p = peer("csv", rate_hz=200, refuse=["ACC_OFF_Z"])
    dev = f"serial:{p.path}?format=csv&param_timeout=0.2"
    assert main(["params", dev, "set", "ACC_OFF_X=0.25", "GYR_M22=1.01", "--save"]) == 0
    out = capsys.readouterr().out
    assert "ACC_OFF_X: 0 -> 0.25 (read back)" in out and "saved" in out
    assert p.firmware.saved["GYR_M22"] == pytest.approx(1.01)
    assert main(["params", dev, "get", "ACC_OFF_X", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["values"]["ACC_OFF_X"] == pytest.approx(0.25)
    assert main(["params", dev, "list"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 24
    assert main(["params", dev, "set", "ACC_OFF_Y=0.1", "ACC_OFF_Z=0.1", "--save"]) == 2
    captured = capsys.readouterr()
    assert "refused ACC_OFF_Z" in captured.err and "1 of 2 writes" in captured.err
    assert p.firmware.saves == 1  # the failed command saved nothing
    assert main(["params", dev, "get", "NOPE"]) == 2
    assert "no parameter 'NOPE'" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["set", "ACC_OFF_X"], ["set", "X=abc"], ["get"]])
def test_params_bad_arguments(args: list[str], capsys) -> None:
    assert main(["params", "sim:", *args]) == 2
    assert "error" in capsys.readouterr().err


def test_devices_lists_profiles_and_ports(capsys) -> None:
    assert main(["devices", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    names = {p["name"] for p in data["profiles"]}
    assert {"sim", "serial-vectornav", "serial-csv"} <= names
    assert any(d["device"] == "sim:" for d in data["ports"])
    assert main(["devices"]) == 0
    assert "serial-vectornav" in capsys.readouterr().out


def test_profiles_resolve(tmp_path: Path) -> None:
    (tmp_path / "bench.toml").write_text('device = "sim:?seed=9"\nrate_hz = 50\n[limits]\nx = 1\n')
    profiles = load_profiles(tmp_path)
    assert profiles["bench"].rate_hz == 50 and profiles["bench"].limits == {"x": 1.0}
    assert resolve_device("bench", tmp_path) == "sim:?seed=9"
    assert resolve_device("serial:/dev/ttyUSB0?format=csv", tmp_path).startswith("serial:")
    with pytest.raises(ProfileError, match="neither a device string"):
        resolve_device("nothing", tmp_path)
    (tmp_path / "broken.toml").write_text("device = \n")
    with pytest.raises(ProfileError, match="not valid TOML"):
        load_profiles(tmp_path)
    assert resolve_device("sim") == "sim:?seed=1&rate=400"  # the repository's profile


def test_simulate_serial_command_prints_a_working_device(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys
    import time

    from drivers.registry import open_driver

    link = tmp_path / "imu"
    proc = subprocess.Popen(
        [sys.executable, "-m", "station", "simulate", "serial", "--format", "vectornav",
         "--rate", "200", "--seed", "4", "--duration", "20", "--link", str(link)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        device = proc.stdout.readline().strip()
        assert device == f"serial:{link}?format=vectornav&baud=921600"
        drv = open_driver(device)
        info = drv.open()
        assert info.unique_id == "SERSIM-4"
        drv.start()
        deadline, n = time.monotonic() + 5, 0
        while n < 50 and time.monotonic() < deadline:
            b = drv.read(timeout=0.5)
            n += 0 if b is None else len(b)
        drv.stop()
        drv.close()
        assert n >= 50
    finally:
        proc.terminate()
        proc.wait(10)
    assert not os.path.lexists(link)  # the link is removed when the simulator stops
