"""station.numeric: numpy's median / quantile / unique without importing numpy.ma
(start-up time of `station calibrate`), with numpy's results."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from station.numeric import median, quantile, unique_sorted_ints


@pytest.mark.parametrize("n", [1, 2, 3, 10, 11, 1000])
def test_median_and_quantile_match_numpy(n):
    rng = np.random.default_rng(n)
    x = rng.normal(size=n)
    assert median(x) == np.median(x)
    for q in (0.0, 0.005, 0.3, 0.5, 0.9, 0.995, 1.0):
        assert quantile(x, q) == pytest.approx(np.quantile(x, q), rel=1e-12, abs=1e-15)
    y = rng.normal(size=(n, 3))
    assert np.allclose(median(y, axis=0), np.median(y, axis=0), rtol=1e-12)
    assert np.allclose(
        quantile(y, [0.005, 0.995], axis=0), np.percentile(y, [0.5, 99.5], axis=0), rtol=1e-12
    )


def test_median_of_nan_is_nan_and_unique_matches():
    assert np.isnan(median([1.0, np.nan, 2.0]))
    y = np.ones((5, 2))
    y[1, 1] = np.nan
    m = median(y, axis=0)
    assert m[0] == 1.0 and np.isnan(m[1])
    i = np.random.default_rng(0).integers(0, 7, 40)
    assert np.array_equal(unique_sorted_ints(i), np.unique(i))


def test_calibrate_imports_neither_numpy_ma_nor_pyarrow(tmp_path):
    """A whole imu_tk-pair calibration (the Xsens case) in a fresh process."""
    from drivers.simulated.physics import RecordingConfig, simulate_recording
    from station.recordings import write_imutk_pair

    rec = simulate_recording(RecordingConfig(seed=1, poses=14, init_still_s=10.0))
    acc, gyr = tmp_path / "acc.mat", tmp_path / "gyro.mat"
    write_imutk_pair(acc, gyr, rec.t, rec.accel, rec.gyro)
    code = (
        "import sys\nfrom station.cli import main\n"
        f"rc = main(['calibrate', {str(acc)!r}, {str(gyr)!r}, '-o', {str(tmp_path / 'r.json')!r},"
        " '--init-s', '10', '--quiet', '--accept-flags'])\n"
        "print(rc, 'numpy.ma' in sys.modules, 'pyarrow' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["0", "False", "False"], out.stdout
