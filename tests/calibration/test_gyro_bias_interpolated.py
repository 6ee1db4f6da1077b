"""The interpolated gyro bias model: ``FitOptions(gyro_bias="interpolated")`` and
``station calibrate --gyro-bias``.

Drifting sessions are the simulator's sessions plus a random walk added to the
raw gyro here (``_drifting``), so the true bias at every sample is known: the
bias parameter b of ``w_body = M (w_raw + b)`` becomes ``b − d(t)`` when d(t) is
added to the raw rate.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cal_helpers import XSENS_GRAVITY, sim, truth_gyro
from scipy.spatial.transform import Rotation

from station.calibration import FitOptions, calibrate, gyro_fit
from station.calibration.engine import GYRO_BIAS_OPTIONS
from station.calibration.errors import InvalidInputError
from station.cli import main
from station.cli.calibrate import GYRO_BIAS_CHOICES
from station.recordings import write_csv

WALK = 1e-4  # rad/s/√s (raw = rad/s here): the gyro_bias_drift flag fires


def _drifting(seed: int, walk: float = WALK):
    """A simulated session (seeds 100+: not shared with other tests' caches) and the
    raw gyro with a random-walk bias d (n, 3) added; returns (rec, gyro, d)."""
    rec = sim(100 + seed)
    rng = np.random.default_rng(1000 + seed)
    d = np.cumsum(rng.normal(0.0, walk / np.sqrt(rec.rate_hz), rec.gyro.shape), axis=0)
    return rec, rec.gyro + d, d


def _fit(rec, gyro, gyro_bias: str, **kw):
    opts = FitOptions(gyro_bias=gyro_bias, **kw)
    return calibrate(rec.t, rec.accel, gyro, gravity=rec.gravity, options=opts)


def _truth(rec, d, res) -> np.ndarray:
    """(12,) truth of what the interpolated fit reports: the bias of the initial still
    period (the first static interval) is b minus the walk's mean over it."""
    tg = truth_gyro(rec)
    i0, i1 = res.poses[0]["interval"]
    tg[9:12] = tg[9:12] - d[i0 : i1 + 1].mean(axis=0)
    return tg


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.asarray(x) ** 2)))


# ---------------------------------------------------------------- options
def test_default_is_pooled_and_the_record_says_so() -> None:
    assert FitOptions().gyro_bias == "pooled"
    rec = sim(0)
    res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
    gyro = res.to_record()["gyroscope"]
    assert gyro["bias_model"] == "pooled" and gyro["bias_model_requested"] == "pooled"
    assert "bias_series" not in gyro and res.gyro_bias_series is None


def test_bad_value_is_refused_with_a_clear_message() -> None:
    with pytest.raises(InvalidInputError) as exc:
        FitOptions(gyro_bias="linear")
    msg = str(exc.value)
    assert "'linear'" in msg and all(c in msg for c in ("pooled", "interpolated", "auto"))
    with pytest.raises(ValueError):
        gyro_fit.fit_gyro(*([None] * 6), bias_model="linear")


def test_cli_choices_are_the_engine_options() -> None:
    assert tuple(GYRO_BIAS_CHOICES) == tuple(GYRO_BIAS_OPTIONS)


# ------------------------------------------------------------- integration
def test_bias_jacobians_match_finite_differences() -> None:
    """∂(rotation vector)/∂(bias of the interval before / after) of each motion, and:
    equal biases everywhere integrate exactly like the constant bias."""
    rec = sim(0)
    res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
    si = res.intervals
    mo = gyro_fit.build_motions(rec.t, rec.gyro, si.starts, si.ends, np.ones(len(si), bool))
    theta = res.gyro_theta
    nb = len(mo.lengths) + 1
    same = gyro_fit.preintegrate(theta, mo, True, biases=np.tile(theta[9:12], (nb, 1)))
    plain = gyro_fit.preintegrate(theta, mo, True)
    np.testing.assert_allclose(same.rot, plain.rot, atol=1e-12)
    np.testing.assert_allclose(same.jac_src + same.jac_dst, plain.jac[:, :, 9:12], atol=1e-12)
    rng = np.random.default_rng(5)
    biases = theta[9:12] + rng.normal(0, 0.02, (nb, 3))
    pi = gyro_fit.preintegrate(theta, mo, True, biases=biases)
    r0 = Rotation.from_matrix(pi.rot).inv()
    h = 1e-6
    for j in (0, 1, nb // 2, nb - 1):  # a few intervals, every axis
        for a in range(3):
            bp, bm = biases.copy(), biases.copy()
            bp[j, a] += h
            bm[j, a] -= h
            rp = Rotation.from_matrix(gyro_fit.preintegrate(theta, mo, False, biases=bp).rot)
            rm = Rotation.from_matrix(gyro_fit.preintegrate(theta, mo, False, biases=bm).rot)
            fd = ((r0 * rp).as_rotvec() - (r0 * rm).as_rotvec()) / (2 * h)  # (M, 3)
            an = np.zeros_like(fd)
            if j < nb - 1:
                an[j] += pi.jac_src[j, :, a]  # motion j starts at interval j
            if j > 0:
                an[j - 1] += pi.jac_dst[j - 1, :, a]  # motion j − 1 ends there
            np.testing.assert_allclose(an, fd, atol=0.01 * np.abs(fd).max())


def test_interval_biases_drop_a_turning_pose_but_not_a_drift() -> None:
    rng = np.random.default_rng(0)
    k, n, noise = 12, 400.0, 0.002
    t = np.arange(k) * 6.0
    drift = np.outer(t, [2e-4, -1e-4, 5e-5])  # a steady drift: many σ over the session
    means = -(np.array([0.01, -0.02, 0.005]) - drift)
    means += rng.normal(0, noise / np.sqrt(n), (k, 3))
    means[5, 2] += 0.01  # a slow turn about the vertical during pose 5: 100 σ off
    one = np.zeros((3, 1))
    mo = gyro_fit.Motions(
        one, one, np.full(1, 0.01), np.ones(1, int), np.zeros(1, int), np.ones(1, int),
        static_sum=means * n, static_n=np.full(k, n), static_t=t,
    )  # fmt: skip
    ib = gyro_fit.interval_biases(mo, np.full(3, noise), outlier_sigma=5.0)
    assert np.flatnonzero(~ib.keep).tolist() == [5]
    np.testing.assert_allclose(ib.start[5], -means[[4, 6]].mean(axis=0), atol=1e-12)
    assert gyro_fit.interval_biases(mo, np.full(3, noise), outlier_sigma=np.inf).keep.all()


# ----------------------------------------------------------------- accuracy
def test_recovers_known_parameters_better_than_pooled_on_drifting_data() -> None:
    err = {"pooled": [], "interpolated": []}
    for seed in range(6):
        rec, gyro, d = _drifting(seed)
        for model in err:
            res = _fit(rec, gyro, model)
            e = res.gyro_theta - _truth(rec, d, res)
            err[model].append(e)
            if model == "interpolated":
                assert res.gyro_bias_model == "interpolated"
                assert np.all(np.abs(e) < 5 * res.gyro_std)
    p, i = np.array(err["pooled"]), np.array(err["interpolated"])
    for group in (slice(0, 6), slice(6, 9), slice(9, 12)):  # misalignment, scale, bias
        assert _rms(i[:, group]) < 0.6 * _rms(p[:, group])


def test_no_worse_than_pooled_without_drift() -> None:
    """Without drift the poses' biases move together (the random walk seen is ~0):
    the pooled fit's information, within a few %."""
    err = {"pooled": [], "interpolated": []}
    ratio = []
    for seed in range(8):
        rec = sim(100 + seed)
        fits = {m: _fit(rec, rec.gyro, m) for m in err}
        for m, res in fits.items():
            err[m].append(res.gyro_theta[:9] - truth_gyro(rec)[:9])
        ratio.append(fits["interpolated"].gyro_std[:9] / fits["pooled"].gyro_std[:9])
    ratio = np.array(ratio)
    assert ratio[:, 0:6].mean() < 1.04 and ratio[:, 6:9].mean() < 1.04
    p, i = np.array(err["pooled"]), np.array(err["interpolated"])
    assert _rms(i[:, 0:6]) < 1.1 * _rms(p[:, 0:6])
    assert _rms(i[:, 6:9]) < 1.1 * _rms(p[:, 6:9])


def test_uncertainty_is_honest_under_drift() -> None:
    """RMS of (estimate − truth)/std over 48 drifting sessions: misalignment, scale,
    the initial still period's bias and every pose's bias (~3 s)."""
    z, zs, walks = [], [], []
    for seed in range(48):
        rec, gyro, d = _drifting(seed)
        res = _fit(rec, gyro, "interpolated")
        z.append((res.gyro_theta - _truth(rec, d, res)) / res.gyro_std)
        ser = res.gyro_bias_series
        b = truth_gyro(rec)[9:12]
        for pose, est, sd in zip(ser["pose"], ser["bias"], ser["std"], strict=True):
            j0, j1 = res.poses[pose]["interval"]
            zs.append((est - (b - d[j0 : j1 + 1].mean(axis=0))) / sd)
        walks.append(np.median(ser["walk"]))
    z = np.array(z)
    for name, group in (("misalignment", z[:, 0:6]), ("scale", z[:, 6:9]), ("bias", z[:, 9:12])):
        assert 0.8 < _rms(group) < 1.25, (name, _rms(group))
    assert 0.8 < _rms(zs) < 1.25, _rms(zs)
    assert 0.6 * WALK < np.median(walks) < 1.5 * WALK  # the walk the poses show


def test_auto_is_pooled_without_drift_and_interpolates_with_it() -> None:
    rec = sim(100)
    auto = _fit(rec, rec.gyro, "auto")
    pooled = _fit(rec, rec.gyro, "pooled")
    assert auto.gyro_bias_model == "pooled"
    assert np.array_equal(auto.gyro_theta, pooled.gyro_theta)
    assert np.array_equal(auto.gyro_std, pooled.gyro_std)
    assert auto.details["quality"]["gyro_bias_auto_drift_chi2"] < 9
    rec, gyro, _ = _drifting(1, walk=3e-4)
    auto = _fit(rec, gyro, "auto")
    interp = _fit(rec, gyro, "interpolated")
    assert auto.gyro_bias_model == "interpolated"
    assert auto.details["quality"]["gyro_bias_auto_drift_chi2"] > 9
    np.testing.assert_array_equal(auto.gyro_theta, interp.gyro_theta)
    gyro_rec = auto.to_record()["gyroscope"]
    assert gyro_rec["bias_model"] == "interpolated" and gyro_rec["bias_model_requested"] == "auto"


@pytest.mark.parametrize("options", [{"gyro_model": "scale_bias"}, {"gyro_model": "bias"},
                                     {"refine_gyro_bias": False}, {"robust": False}])  # fmt: skip
def test_other_gyro_options_work_with_it(options) -> None:
    rec, gyro, d = _drifting(2)
    res = _fit(rec, gyro, "interpolated", **options)
    assert res.gyro_bias_model == "interpolated" and np.all(np.isfinite(res.gyro_std))
    assert len(res.gyro_bias_series["bias"]) == len(res.motions) + 1
    json.dumps(res.to_record(), allow_nan=False)
    if "gyro_model" not in options:  # the full model: the truth within its uncertainty
        err = np.abs(res.gyro_theta - _truth(rec, d, res))
        assert np.all(err < 5 * res.gyro_std)
    else:  # a reduced model misfits the motions; its bias stays near the truth
        err = np.abs(res.gyro_theta[9:12] - _truth(rec, d, res)[9:12])
        assert np.all(err < 2e-3)


# ------------------------------------------------------------------ record
def test_record_holds_the_bias_series() -> None:
    rec, gyro, _ = _drifting(3)
    res = _fit(rec, gyro, "interpolated")
    record = res.to_record()
    json.dumps(record, allow_nan=False)
    g = record["gyroscope"]
    ser = g["bias_series"]
    u = len(record["motions"]) + 1
    assert g["bias_model"] == "interpolated" and g["bias_model_requested"] == "interpolated"
    assert all(len(ser[k]) == u for k in ("pose", "t", "bias", "std", "measured", "used"))
    assert ser["pose"][0] == 0 and all(ser["used"])
    assert np.all(np.diff(ser["t"]) > 0)
    # DESIGN section 3's 3-vector is the initial still period's bias; offset = −bias
    np.testing.assert_array_equal(g["bias"], ser["bias"][0])
    np.testing.assert_array_equal(g["std"]["bias"], ser["std"][0])
    np.testing.assert_allclose(g["offset"], -np.asarray(g["bias"]))
    b = np.asarray(ser["bias"])
    np.testing.assert_allclose(g["bias_drift_range"], b.max(axis=0) - b.min(axis=0))
    assert len(g["bias_walk"]) == 3 and min(g["bias_walk"]) > 0
    # each measured value is the pose's −mean gyro
    for pose, meas in zip(ser["pose"], ser["measured"], strict=True):
        i0, i1 = record["poses"][pose]["interval"]
        np.testing.assert_allclose(meas, -gyro[i0 : i1 + 1].mean(axis=0), rtol=1e-9, atol=1e-12)
    assert record["quality"]["gyro_bias_model"] == "interpolated"
    assert any(
        f["code"] == "gyro_bias_drift" and "interpolated" in f["message"]
        for f in record["quality"]["flags"]
    )


def test_xsens_interpolated_fits_the_motions_better(xsens) -> None:
    t, a, g = xsens
    pooled = calibrate(t, a, g, gravity=XSENS_GRAVITY)
    interp = calibrate(t, a, g, gravity=XSENS_GRAVITY, options=FitOptions(gyro_bias="interpolated"))
    assert interp.gyro_residual_rms < 0.8 * pooled.gyro_residual_rms
    # imu_tk's ~4772 counts per rad/s; the scales move by less than 0.2 %
    np.testing.assert_allclose(1 / interp.gyro_theta[6:9], 4772, rtol=0.005)
    np.testing.assert_allclose(interp.gyro_theta[6:9], pooled.gyro_theta[6:9], rtol=0.002)


# --------------------------------------------------------------------- CLI
def test_cli_option_reaches_the_record(tmp_path, capsys) -> None:
    rec, gyro, _ = _drifting(4)
    path = tmp_path / "drift.csv"
    write_csv(path, rec.t, rec.accel, gyro)
    out = tmp_path / "out.json"
    argv = ["calibrate", str(path), "--gravity", str(rec.gravity), "-o", str(out)]
    assert main([*argv, "--gyro-bias", "interpolated"]) == 0
    summary = capsys.readouterr().out
    assert "Gyro bias interpolated between" in summary
    g = json.loads(out.read_text())["gyroscope"]
    assert g["bias_model"] == "interpolated" and len(g["bias_series"]["bias"]) > 10
    assert main([*argv, "-q"]) == 0  # the default
    g = json.loads(out.read_text())["gyroscope"]
    assert g["bias_model"] == "pooled" and "bias_series" not in g


def test_cli_bad_value_is_a_clear_error(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", str(tmp_path / "r.csv"), "--gyro-bias", "linear"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--gyro-bias: invalid choice: 'linear'" in err
    assert all(c in err for c in ("pooled", "interpolated", "auto"))


def test_cli_help_explains_the_option(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--gyro-bias {pooled,interpolated,auto}" in text
    assert "(default: pooled)" in text and "linear in time" in text
