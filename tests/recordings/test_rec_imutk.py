"""imu_tk pairs: read, matched by timestamps, aligned with a warning or refused."""

from __future__ import annotations

import numpy as np
import pytest
from rec_helpers import make_samples

from station.recordings import ColumnError, MismatchedPair, load_recording, write_csv
from station.recordings.imutk import write_imutk_pair


def _pair(tmp_path, t_acc, acc, t_gyr, gyr):
    a, g = tmp_path / "acc.mat", tmp_path / "gyro.mat"
    a.write_text(
        "".join(
            f"   {ti:.7e}   {x:.7e}   {y:.7e}   {z:.7e}\n"
            for ti, (x, y, z) in zip(t_acc, acc, strict=True)
        )
    )
    g.write_text(
        "".join(
            f"{ti:.17g}\t{x:.17g} {y:.17g}  {z:.17g}\n"
            for ti, (x, y, z) in zip(t_gyr, gyr, strict=True)
        )
    )
    return a, g


def test_pair_read(tmp_path):
    t, accel, gyro, _ = make_samples(300)
    a, g = tmp_path / "a.txt", tmp_path / "g.txt"
    write_imutk_pair(a, g, t, accel, gyro)
    rec = load_recording((a, g))
    np.testing.assert_array_equal(rec.accel, accel)
    np.testing.assert_array_equal(rec.gyro, gyro)
    assert rec.temp is None and rec.format == "imutk" and rec.warnings == []


def test_pair_xsens_like_formatting(tmp_path):
    t, accel, gyro, _ = make_samples(200)
    a, g = _pair(tmp_path, t, np.rint(accel * 400 + 32768), t, np.rint(gyro * 4000 + 32768))
    rec = load_recording([str(a), str(g)])
    np.testing.assert_allclose(rec.accel, np.rint(accel * 400 + 32768))
    assert len(rec) == 200


def test_extra_samples_at_the_end_are_aligned_with_a_warning(tmp_path):
    t, accel, gyro, _ = make_samples(400)
    a, g = _pair(tmp_path, t, accel, t[:390], gyro[:390])
    rec = load_recording((a, g))
    assert len(rec) == 390
    np.testing.assert_allclose(rec.gyro, gyro[:390])
    np.testing.assert_allclose(rec.accel, accel[:390], rtol=1e-7)
    assert any("aligned 390 samples" in w for w in rec.warnings)


def test_shifted_start_is_aligned(tmp_path):
    t, accel, gyro, _ = make_samples(400)
    a, g = _pair(tmp_path, t[5:], accel[5:], t, gyro)
    rec = load_recording((a, g))
    assert len(rec) == 395
    np.testing.assert_allclose(rec.gyro, gyro[5:])


@pytest.mark.parametrize("case", ["different_recording", "half_length", "offset_half_step"])
def test_mismatched_pair_refused(tmp_path, case):
    t, accel, gyro, _ = make_samples(400)
    if case == "different_recording":
        a, g = _pair(tmp_path, t, accel, t + 100.0, gyro)
    elif case == "half_length":
        a, g = _pair(tmp_path, t, accel, t[:150], gyro[:150])
    else:
        a, g = _pair(tmp_path, t, accel, t + 0.005, gyro)
    with pytest.raises(MismatchedPair, match="do not match") as info:
        load_recording((a, g))
    assert "acc.mat has 400 samples" in str(info.value)


def test_bad_line_in_pair_names_file_and_line(tmp_path):
    t, accel, gyro, _ = make_samples(50)
    a, g = _pair(tmp_path, t, accel, t, gyro)
    lines = g.read_text().splitlines()
    lines[9] = " ".join(lines[9].split()[:3])
    g.write_text("\n".join(lines) + "\n")
    with pytest.raises(ColumnError, match=r"gyro.mat line 10 has 3 values, expected 4"):
        load_recording((a, g))


def test_csv_given_as_a_pair_and_half_pair_alone(tmp_path):
    t, accel, gyro, temp = make_samples(50)
    c = tmp_path / "r.csv"
    write_csv(c, t, accel, gyro, temp)
    a, g = _pair(tmp_path, t, accel, t, gyro)
    with pytest.raises(ColumnError, match="is a CSV file"):
        load_recording((c, g))
    with pytest.raises(ColumnError, match="one file of an imu_tk pair"):
        load_recording(a)


def test_torn_last_line_of_a_pair_file(tmp_path):
    t, accel, gyro, _ = make_samples(300)
    a, g = _pair(tmp_path, t, accel, t, gyro)
    g.write_text(g.read_text() + "3.0 1.5")  # the logger died mid-line
    rec = load_recording((a, g))
    assert len(rec) == 300 and "incomplete last line 301" in rec.warnings[0]
