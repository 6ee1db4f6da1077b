"""What users' loggers write (issue 8): tab/semicolon/whitespace text, a preamble
before the header, no time column (--rate), epoch timestamps in ms/µs/ns, and an
imu_tk pair given in the wrong order."""

from __future__ import annotations

import numpy as np
import pytest
from rec_helpers import make_samples

from drivers.simulated.physics import RecordingConfig, simulate_recording
from station.recordings import ColumnError, MismatchedPair, load_recording, write_imutk_pair
from station.recordings.loader import epoch_seconds


def _write(path, names, cols, sep=",", preamble=""):
    lines = [sep.join(names)]
    lines += [sep.join(repr(float(v)) for v in row) for row in np.column_stack(cols)]
    path.write_text(preamble + "\n".join(lines) + "\n")


@pytest.mark.parametrize("sep", ["\t", ";", " ", "   "])
def test_tab_semicolon_and_whitespace_separated_text(tmp_path, samples, sep):
    t, accel, gyro, temp = samples
    path = tmp_path / "r.txt"
    _write(
        path, ["t", "ax", "ay", "az", "gx", "gy", "gz", "temp"], [t, *accel.T, *gyro.T, temp], sep
    )
    rec = load_recording(path)
    np.testing.assert_array_equal(rec.t, t)
    np.testing.assert_array_equal(rec.accel, accel)
    np.testing.assert_array_equal(rec.gyro, gyro)
    np.testing.assert_array_equal(rec.temp, temp)
    assert rec.warnings == []


def test_common_column_spellings(tmp_path, samples):
    t, accel, gyro, _ = samples
    names = ["time", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"]
    path = tmp_path / "r.csv"
    _write(path, names, [t, *accel.T, *gyro.T], "\t")
    rec = load_recording(path)
    np.testing.assert_array_equal(rec.accel, accel)
    np.testing.assert_array_equal(rec.gyro, gyro)


def test_no_time_column_needs_the_rate(tmp_path, samples):
    _, accel, gyro, _ = samples
    path = tmp_path / "nt.csv"
    _write(path, ["ax", "ay", "az", "gx", "gy", "gz"], [*accel.T, *gyro.T])
    with pytest.raises(ColumnError, match=r"no time column \(t\)") as exc:
        load_recording(path)
    assert "--rate HZ" in exc.value.hint
    rec = load_recording(path, rate_hz=200.0)
    np.testing.assert_allclose(rec.t, np.arange(len(accel)) / 200.0)
    assert rec.rate_hz == pytest.approx(200.0)
    assert any("no time column" in w and "200 Hz" in w for w in rec.warnings)


def test_a_preamble_before_the_header_is_skipped_and_its_rate_named(tmp_path, samples):
    _, accel, gyro, _ = samples
    path = tmp_path / "pre.csv"
    pre = "Fs,100\nLogging Type,0\nInitialization time,36.5\n"
    _write(path, ["ax", "ay", "az", "gx", "gy", "gz"], [*accel.T, *gyro.T], preamble=pre)
    with pytest.raises(ColumnError, match="its preamble states 100 Hz") as exc:
        load_recording(path)
    assert "--rate 100" in exc.value.hint
    rec = load_recording(path, rate_hz=100.0)
    np.testing.assert_array_equal(rec.accel, accel)
    assert any("skipped 3 line(s) before the header (Fs=100" in w for w in rec.warnings)
    assert rec.report["preamble"]["Fs"] == "100"


def test_rate_with_a_time_column_is_not_used_and_said(tmp_path, samples):
    t, accel, gyro, _ = samples
    path = tmp_path / "r.csv"
    _write(path, ["t", "ax", "ay", "az", "gx", "gy", "gz"], [t, *accel.T, *gyro.T])
    rec = load_recording(path, rate_hz=50.0)
    np.testing.assert_array_equal(rec.t, t)
    assert any("--rate 50 was not used" in w for w in rec.warnings)


@pytest.mark.parametrize(
    ("factor", "word"), [(1e3, "milliseconds"), (1e6, "microseconds"), (1e9, "nanoseconds")]
)
def test_epoch_timestamps_are_converted_with_a_warning(tmp_path, factor, word):
    t, accel, gyro, _ = make_samples(n=400, rate=200.0)
    epoch0 = 1_765_000_000.0  # 2025-12-06
    stamps = np.round((epoch0 + t) * factor)  # integer stamps, as loggers write them
    path = tmp_path / "e.csv"
    _write(path, ["t", "ax", "ay", "az", "gx", "gy", "gz"], [stamps, *accel.T, *gyro.T])
    rec = load_recording(path)
    np.testing.assert_allclose(rec.t, t - t[0], atol=1e-6)
    assert rec.rate_hz == pytest.approx(200.0, rel=1e-6)
    assert any(f"Unix epoch {word}" in w and "2025-12-06" in w for w in rec.warnings)
    assert rec.report["epoch_time"]["epoch_start_s"] == pytest.approx(epoch0, abs=1e-3)


def test_device_clock_milliseconds_are_not_mistaken_for_epoch():
    t = np.arange(100) * 10.0  # ms since boot: not an epoch, left to the validation
    out, notes, report = epoch_seconds(t, "x")
    assert out is t and notes == [] and report is None


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    rec = simulate_recording(RecordingConfig(seed=2, poses=12, units="counts"))
    d = tmp_path_factory.mktemp("pair")
    acc, gyr = d / "acc.txt", d / "gyro.txt"
    write_imutk_pair(acc, gyr, rec.t, rec.accel, rec.gyro)
    return acc, gyr, rec


def test_swapped_imutk_pair_is_refused_naming_both_files(pair):
    acc, gyr, rec = pair
    ok = load_recording((acc, gyr))
    np.testing.assert_array_equal(ok.accel, rec.accel)
    with pytest.raises(MismatchedPair, match="looks swapped") as exc:
        load_recording((gyr, acc))
    msg = str(exc.value)
    assert "gyro.txt (given first) like a gyroscope" in msg
    assert "acc.txt (given second, as the gyroscope) reads like an accelerometer" in msg
    assert exc.value.hint.endswith(f"station calibrate {acc} {gyr}")


def test_a_time_column_named_with_its_unit_is_converted(tmp_path, samples):
    t, accel, gyro, _ = samples
    path = tmp_path / "ms.csv"
    _write(path, ["timestamp_ms", "ax", "ay", "az", "gx", "gy", "gz"], [t * 1e3, *accel.T, *gyro.T])
    rec = load_recording(path)
    np.testing.assert_allclose(rec.t, t, rtol=0, atol=1e-12)
    assert any("timestamp_ms read as the time" in w for w in rec.warnings)


def test_csv_with_accel_and_gyro_columns_named_the_wrong_way_round(tmp_path, pair):
    _, _, rec = pair
    names = ["t", "ax", "ay", "az", "gx", "gy", "gz"]
    path = tmp_path / "swapped.csv"
    _write(path, names, [rec.t, *rec.gyro.T, *rec.accel.T])
    with pytest.raises(ColumnError, match="wrong way round") as exc:
        load_recording(path)
    assert "swap the names" in exc.value.hint
    _write(path, names, [rec.t, *rec.accel.T, *rec.gyro.T])
    assert len(load_recording(path)) == len(rec.t)


def test_no_swap_verdict_without_motion():
    from station.recordings.loader import gravity_likeness

    rng = np.random.default_rng(0)
    still = rng.normal(0.0, 1.0, (30000, 3))
    drifting = still + np.cumsum(rng.normal(0.0, 0.01, (30000, 3)), axis=0)
    assert gravity_likeness(still, 100.0) is None and gravity_likeness(drifting, 100.0) is None
