"""``station calibrate`` end to end: the real xsens pair and simulated recordings with truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drivers.simulated.physics import accel_matrix, gyro_matrix
from station.cli import main

pytest.importorskip("station.calibration.engine", reason="calibration engine not built yet")

XSENS_GRAVITY = 9.81744


def _check_record_shape(rec: dict) -> None:
    """DESIGN section 3: field names, sizes and the matrix/offset convention."""
    assert rec["schema"] == "station.calibration/1" and rec["model"] == "tedaldi"
    for key in ("gravity", "samples", "rate_hz", "static_intervals"):
        assert key in rec
    for sensor, n_mis, build in (("accelerometer", 3, accel_matrix), ("gyroscope", 6, gyro_matrix)):
        s = rec[sensor]
        assert len(s["misalignment"]) == n_mis and len(s["scale"]) == 3 and len(s["bias"]) == 3
        for group in ("misalignment", "scale", "bias"):
            std = np.asarray(s["std"][group])
            assert std.shape == (len(s[group]),) and np.all(std >= 0) and np.all(np.isfinite(std))
        np.testing.assert_allclose(
            s["matrix"],
            build(np.array(s["misalignment"]), np.array(s["scale"])),
            rtol=1e-9,
            atol=1e-15,
        )
        np.testing.assert_allclose(s["offset"], -np.asarray(s["bias"]))
        assert s["residual_rms"] >= 0
    for key in ("detect", "accelerometer", "gyroscope", "total", "read"):
        assert rec["timings_s"][key] >= 0


def _calibrate(capsys, *argv):
    rc = main(["calibrate", *map(str, argv)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "Traceback" not in err
    return out, err


def test_xsens_pair(capsys, tmp_path, xsens_files):
    acc, gyro = xsens_files
    out_json = tmp_path / "xsens.json"
    out, _ = _calibrate(capsys, acc, gyro, "--gravity", XSENS_GRAVITY, "--output", out_json)
    rec = json.loads(out_json.read_text())
    _check_record_shape(rec)
    assert rec["samples"] == 51175 and rec["rate_hz"] == pytest.approx(100.0, rel=1e-3)
    assert rec["gravity"] == XSENS_GRAVITY
    assert rec["static_intervals"] >= 37
    # imu_tk's published result on this recording: ~413 counts per m/s², ~4772 per rad/s
    np.testing.assert_allclose(1 / np.array(rec["accelerometer"]["scale"]), 413, rtol=0.03)
    np.testing.assert_allclose(1 / np.array(rec["gyroscope"]["scale"]), 4772, rtol=0.03)
    assert rec["accelerometer"]["residual_rms"] < 0.01  # m/s²; imu_tk 0.0082
    assert rec["gyroscope"]["residual_rms"] < 0.02  # rad
    assert rec["input"]["format"] == "imutk" and rec["input"]["warnings"] == []
    assert f"Static intervals: {rec['static_intervals']}" in out
    assert "Accelerometer" in out and "±" in out and f"Record written to {out_json}" in out


def test_json_on_stdout_matches_file(capsys, tmp_path, xsens_files):
    acc, gyro = xsens_files
    out_json = tmp_path / "x.json"
    out, err = _calibrate(capsys, acc, gyro, "--gravity", XSENS_GRAVITY, "--json", "-o", out_json)
    printed = json.loads(out)
    assert printed == json.loads(out_json.read_text())
    assert err == ""  # short recording: no progress lines


def _simulate(capsys, tmp_path, *extra, name="sim.csv"):
    rec, truth = tmp_path / name, tmp_path / f"{name}.truth.json"
    argv = ["simulate", "recording", "--output", str(rec), "--truth", str(truth), *map(str, extra)]
    assert main(argv) == 0
    capsys.readouterr()
    return rec, json.loads(truth.read_text())


def _within_std(rec: dict, truth: dict, k: float = 5.0) -> None:
    """Every parameter within k standard deviations (plus a tiny floor) of the truth."""
    for sensor in ("accelerometer", "gyroscope"):
        for group in ("misalignment", "scale", "bias"):
            est = np.asarray(rec[sensor][group])
            std = np.asarray(rec[sensor]["std"][group])
            true = np.asarray(truth[sensor][group])
            floor = 1e-9 * np.maximum(np.abs(true), 1.0)
            z = np.abs(est - true) / (std + floor)
            assert np.all(z < k), f"{sensor} {group}: z = {z}, est {est}, truth {true}, std {std}"


@pytest.mark.parametrize(("seed", "units"), [(11, "si"), (12, "counts")])
def test_simulated_csv_recovers_truth(capsys, tmp_path, seed, units):
    path, truth = _simulate(capsys, tmp_path, "--seed", seed, "--units", units)
    out_json = tmp_path / "r.json"
    _calibrate(capsys, path, "--output", out_json, "--quiet")
    rec = json.loads(out_json.read_text())
    _check_record_shape(rec)
    assert rec["static_intervals"] == len(truth["poses"])
    _within_std(rec, truth)


def test_quantised_clock_and_dropped_samples_still_calibrate(capsys, tmp_path):
    path, truth = _simulate(
        capsys, tmp_path, "--seed", "13", "--rate", "200", "--clock-tick", "0.01"
    )
    out, _ = _calibrate(capsys, path, "--json")
    rec = json.loads(out)
    assert "re-timed from the sample index" in rec["input"]["warnings"][0]
    assert rec["rate_hz"] == pytest.approx(200.0, rel=1e-3)
    _within_std(rec, truth)
    path, truth = _simulate(capsys, tmp_path, "--seed", "14", "--drop", "5", name="d.csv")
    out, _ = _calibrate(capsys, path, "--json")
    rec = json.loads(out)
    assert rec["input"]["preprocessing"]["bridged_samples"] == 5
    assert "bridged 5 gap(s)" in rec["input"]["warnings"][0]
    _within_std(rec, truth)


def test_session_recording_and_imutk_pair_give_the_same_fit(capsys, tmp_path):
    imurec, truth = _simulate(
        capsys, tmp_path, "--seed", "15", "--format", "imurec", name="s.imurec"
    )
    acc, _ = _simulate(capsys, tmp_path, "--seed", "15", "--format", "imutk", name="p_acc.txt")
    out_a, _ = _calibrate(capsys, imurec, "--json")
    out_b, _ = _calibrate(capsys, acc, tmp_path / "p_gyro.txt", "--json")
    a, b = json.loads(out_a), json.loads(out_b)
    assert a["input"]["format"] == "imurec" and b["input"]["format"] == "imutk"
    for sensor in ("accelerometer", "gyroscope"):
        np.testing.assert_allclose(a[sensor]["matrix"], b[sensor]["matrix"], rtol=1e-9)
    _within_std(a, truth)


def test_progress_on_long_recordings_goes_to_stderr(capsys, tmp_path, monkeypatch):
    import station.cli.calibrate as cal

    monkeypatch.setattr(cal, "PROGRESS_MIN_SAMPLES", 0)  # every recording counts as long
    monkeypatch.setattr(cal, "PROGRESS_MIN_BYTES", 0)
    path, _ = _simulate(capsys, tmp_path, "--seed", "16", "--poses", "14")
    out, err = _calibrate(capsys, path, "--json", "--time-unit", "s")
    json.loads(out)  # stdout stays pure JSON
    stages = [line for line in err.splitlines() if line.startswith("station calibrate: ")]
    assert len(stages) >= 3 and len(stages) == len(err.splitlines())
    assert stages[0] == "station calibrate: read…"
    _, err = _calibrate(capsys, path, "--quiet")
    assert err == ""


def test_session_recording_metadata_gives_the_defaults(capsys, tmp_path, monkeypatch):
    """A session's .imurec carries its gravity and init period; options still win."""
    from station.recordings import RecordingWriter, load_recording

    csv, truth = _simulate(
        capsys, tmp_path, "--seed", "17", "--gravity", "9.8123", "--init-s", "20"
    )
    rec = load_recording(csv)
    path = tmp_path / "s.imurec"
    with RecordingWriter(path, {"gravity": 9.8123, "init_s": 20.0}) as w:
        w.append(rec.t, rec.accel, rec.gyro)
    monkeypatch.setenv("STATION_GRAVITY", "9.79")
    out, _ = _calibrate(capsys, path, "--json")
    record = json.loads(out)
    assert record["gravity"] == 9.8123 and record["input"]["metadata"]["init_s"] == 20.0
    _within_std(record, truth)
    out, _ = _calibrate(capsys, path, "--json", "--gravity", "9.80665")
    assert json.loads(out)["gravity"] == 9.80665
    out, _ = _calibrate(capsys, csv, "--json", "--init-s", "20")
    assert json.loads(out)["gravity"] == 9.79  # a CSV has no metadata: the station's setting
